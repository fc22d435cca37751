//! The NaveGo Canadian planetary rover set (tests/data/navego-canada): import, alignment
//! from the data, filter and smoother with the RTK track as position aiding.
use super::{aidnav, aidnav_err, aidnav_ok};
use aidnav_core::export::read_trajectory_csv;

use super::ROVER as DATA;

#[test]
fn the_mat_reader_gives_what_the_dataset_readme_states() {
    let imu = super::rover_imu("imu_planetary.mat");
    // README: 73 453 samples, ~200 Hz, 0 to 367.26 s.
    assert_eq!(imu.t.len(), 73_453);
    assert_eq!(imu.t[0], 0.0);
    assert!((imu.t[imu.t.len() - 1] - 367.26).abs() < 0.01);
    // At rest-like start the specific force is about -g along z (forward-right-down).
    assert!((imu.fb[0].z + 9.8).abs() < 0.5, "{:?}", imu.fb[0]);
    let g = super::rover_gnss("gnss_planetary.mat");
    // README: 7 238 samples at 20 Hz; lever arm (-0.156, 0.511, 0.004); stdm 5 m.
    assert_eq!(g.t.len(), 7_238);
    assert!((g.t[1] - g.t[0] - 0.05).abs() < 1e-9);
    assert_eq!((g.larm.x, g.larm.y, g.larm.z), (-0.156, 0.511, 0.004));
    assert_eq!(g.stdm, 5.0);
    let r = super::rover_gnss("gnss_planetary_r.mat");
    assert_eq!(r.t.len(), 7_238);
    // The noisy track is the reference plus about 5 m of noise.
    let d: f64 = (0..r.t.len())
        .map(|i| (g.llh[i][0] - r.llh[i][0]) * 6.37e6)
        .map(|x| x * x)
        .sum::<f64>()
        / r.t.len() as f64;
    assert!((d.sqrt() - 5.0).abs() < 1.0, "north noise {}", d.sqrt());
}

#[test]
fn a_mat_file_without_the_expected_fields_names_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let err = aidnav_err(&[
        "import",
        "navego",
        "--imu",
        &format!("{DATA}/gnss_planetary_r.mat"),
        "--gnss",
        &format!("{DATA}/gnss_planetary_r.mat"),
        "-o",
        dir.path().to_str().unwrap(),
    ]);
    assert!(
        err.contains("gnss_planetary_r.mat: field `fb` is missing"),
        "{err}"
    );
    assert!(!dir.path().join("dataset.mcap").exists());
}

/// The settings of every rover case, each measured from the data or given with its reason:
/// - `--axes=-y,x,z`: the rover travels along the IMU's -y axis, not its x axis (measured in
///   [`the_rover_travels_along_the_imu_minus_y_axis`]; the dataset's README had assumed
///   forward-right-down, and with it the constraint holds the wrong axis);
/// - `--gnss-time-offset-s 4`: the GNSS stamps are 4 s early against the IMU's (measured in
///   [`the_gnss_clock_is_4_s_early`]);
/// - the constraint with 0.1 m/s (sideslip and bounce of a slow rover on rough ground) and a
///   5 deg mounting-misalignment state (the travel direction is about 10 deg off -y);
///   the alignment uses the constraint too (`--align-nhc-sigma-mps 0.1`);
/// - the IMU model is the file's own (arw, vrw, gb_sta, ab_sta, gb_dyn, ab_dyn, *_corr),
///   untouched.
const SETTINGS: [&str; 9] = [
    "--axes=-y,x,z",
    "--gnss-time-offset-s",
    "4",
    "--nhc-sigma-mps",
    "0.1",
    "--nhc-mounting-sigma-deg",
    "5",
    "--align-nhc-sigma-mps",
    "0.1",
];

/// The antenna lever arm in the turned body axes (the file's larm (-0.156, 0.511, 0.004)
/// in the IMU's axes; body forward = IMU -y, right = IMU x).
const LARM_B: [f64; 3] = [-0.511, -0.156, 0.004];

/// Import (with `extra` flags) and estimate; the wall time of both [s].
fn run(dir: &std::path::Path, gnss: &str, extra: &[&str]) -> f64 {
    run_with(dir, gnss, extra, &[])
}

/// [`run`], with `estimator` lines added to the `[estimator]` table the import wrote (the
/// estimate then reads that file with -c instead of the dataset's stored copy).
fn run_with(dir: &std::path::Path, gnss: &str, extra: &[&str], estimator: &[&str]) -> f64 {
    let d = dir.to_str().unwrap();
    let imu = format!("{DATA}/imu_planetary.mat");
    let gnss = format!("{DATA}/{gnss}");
    let reference = format!("{DATA}/gnss_planetary_r.mat");
    let mut args = vec![
        "import",
        "navego",
        "--imu",
        &imu,
        "--gnss",
        &gnss,
        "--reference",
        &reference,
        "-o",
        d,
    ];
    args.extend(extra);
    let t0 = std::time::Instant::now();
    aidnav_ok(&args);
    let mut estimate = vec!["estimate".to_owned(), format!("{d}/dataset.mcap")];
    if !estimator.is_empty() {
        let text = std::fs::read_to_string(dir.join("estimator.toml")).unwrap();
        let table = format!("\n[estimator]\n{}\n", estimator.join("\n"));
        assert_eq!(text.matches("\n[estimator]\n").count(), 1);
        let edited = dir.join("estimator-edited.toml");
        std::fs::write(&edited, text.replace("\n[estimator]\n", &table)).unwrap();
        estimate.extend(["-c".to_owned(), edited.to_str().unwrap().to_owned()]);
    }
    estimate.extend(["-o".to_owned(), d.to_owned()]);
    aidnav_ok(&estimate);
    t0.elapsed().as_secs_f64()
}

/// Scores of one solution against the RTK reference, at the antenna.
struct Score {
    /// Horizontal and vertical RMS [m].
    h_rms: f64,
    v_rms: f64,
    /// Per outage (30 s every 90 s): its largest horizontal error [m].
    outage_max: Vec<f64>,
    /// Median |heading - course over ground| while faster than 0.2 m/s [deg].
    heading_course: f64,
    /// Median direction of the velocity in the body's horizontal plane [deg].
    travel_direction: f64,
}

impl Score {
    /// The figures as the README quotes them.
    fn describe(&self) -> String {
        let drift: Vec<f64> = self
            .outage_max
            .iter()
            .map(|x| (x * 10.0).round() / 10.0)
            .collect();
        format!(
            "h RMS {:.3} m, v RMS {:.3} m, per-outage largest drift {drift:?} (RMS {:.2} m), heading-course median {:.1} deg",
            self.h_rms,
            self.v_rms,
            self.outage_rms(),
            self.heading_course
        )
    }

    fn outage_rms(&self) -> f64 {
        (self.outage_max.iter().map(|x| x * x).sum::<f64>() / self.outage_max.len() as f64).sqrt()
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn wrap_deg(x: f64) -> f64 {
    (x + 180.0).rem_euclid(360.0) - 180.0
}

/// The estimate in `file` moved to the antenna (`larm_b` turned by its own attitude)
/// against truth.csv (the RTK track, 20 Hz; rows matched within 0.03 s).
fn score(dir: &std::path::Path, file: &str, larm_b: [f64; 3]) -> Score {
    let read = |p: std::path::PathBuf| {
        read_trajectory_csv(
            std::io::BufReader::new(std::fs::File::open(&p).unwrap()),
            "x",
        )
        .unwrap()
    };
    let truth = read(dir.join("truth.csv"));
    let est = read(dir.join(file));
    let (mut h, mut v, mut hc, mut dir_b) = (vec![], vec![], vec![], vec![]);
    let mut outages = std::collections::BTreeMap::<i64, f64>::new();
    let re = 6.371e6;
    for e in &est {
        let i = truth.partition_point(|t| t.t < e.t - 0.03);
        let Some(t) = truth.get(i).filter(|t| (t.t - e.t).abs() <= 0.03) else {
            continue;
        };
        let c = nalgebra::Rotation3::from_euler_angles(e.rph[0], e.rph[1], e.rph[2]);
        let arm = c * nalgebra::Vector3::from(larm_b);
        let dn = (e.lat - t.lat) * re + arm.x;
        let de = (e.lon - t.lon) * re * t.lat.cos() + arm.y;
        let dh = dn.hypot(de);
        h.push(dh);
        v.push(e.h - arm.z - t.h);
        if t.t.rem_euclid(90.0) >= 60.0 {
            let m = outages.entry((t.t / 90.0) as i64).or_insert(0.0);
            *m = m.max(dh);
        }
        if t.v_ned[0].hypot(t.v_ned[1]) > 0.2 {
            let course = t.v_ned[1].atan2(t.v_ned[0]);
            hc.push(wrap_deg((e.rph[2] - course).to_degrees()).abs());
            let vb = c.transpose() * nalgebra::Vector3::from(e.v_ned);
            dir_b.push(vb.y.atan2(vb.x).to_degrees());
        }
    }
    let rms = |x: &[f64]| (x.iter().map(|a| a * a).sum::<f64>() / x.len() as f64).sqrt();
    Score {
        h_rms: rms(&h),
        v_rms: rms(&v),
        outage_max: outages.into_values().collect(),
        heading_course: median(hc),
        travel_direction: median(dir_b),
    }
}

fn report(case: &str, wall: f64, f: &Score, s: &Score) {
    println!(
        "rover, {case}: filter {}; smoother {}; import + estimate {wall:.2} s",
        f.describe(),
        s.describe()
    );
}

/// The GNSS clock against the IMU's, from the data alone: the heading integrated from the
/// gyros (rate about the measured gravity direction) differs from the RTK course by a
/// constant (the initial heading plus the mounting) when both are on one clock; the
/// offset that makes that difference most constant (largest mean resultant length) is the
/// clock offset. Measured: 4.0 s (mean resultant length 0.976 against 0.929 at 0 s); an
/// exploratory cross-correlation of yaw rate and course rate (not kept) peaked at 4.2 s.
#[test]
fn the_gnss_clock_is_4_s_early() {
    let (imu, g) = super::rover();
    let mut psi = vec![0.0; imu.t.len()];
    for k in 1..imu.t.len() {
        let up = -imu.fb[k] / imu.fb[k].norm();
        psi[k] = psi[k - 1] + imu.wb[k].dot(&up) * (imu.t[k] - imu.t[k - 1]);
    }
    let resultant = |offset: f64| {
        let (mut c, mut s, mut n) = (0.0, 0.0, 0.0);
        for i in 0..g.t.len() {
            let t = g.t[i] + offset;
            if g.vel.as_ref().unwrap()[i][0].hypot(g.vel.as_ref().unwrap()[i][1]) < 0.2
                || !(0.0..=360.0).contains(&t)
            {
                continue;
            }
            let k = imu.t.partition_point(|x| *x < t);
            let d = g.vel.as_ref().unwrap()[i][1].atan2(g.vel.as_ref().unwrap()[i][0]) - psi[k];
            c += d.cos();
            s += d.sin();
            n += 1.0;
        }
        c.hypot(s) / n
    };
    let offsets: Vec<f64> = (-40..=80).map(|k| k as f64 * 0.1).collect();
    let best = offsets
        .iter()
        .copied()
        .max_by(|a, b| resultant(*a).total_cmp(&resultant(*b)))
        .unwrap();
    println!(
        "rover GNSS clock: best offset {best:.1} s (mean resultant length {:.3} against {:.3} at 0 s)",
        resultant(best),
        resultant(0.0)
    );
    assert!((3.0..=5.0).contains(&best), "offset {best} s");
    assert!(resultant(best) > 1.02 * resultant(0.0));
}

/// Which IMU axis the rover travels along: position-only aiding (no constraint, which would
/// impose an answer) with the file's axes, smoothed: the median direction of the velocity
/// in the IMU's horizontal plane. Measured: -80 deg (quartiles -90 and -69), the IMU's -y
/// axis, not its x axis (0 deg) as the dataset's description had it.
#[test]
fn the_rover_travels_along_the_imu_minus_y_axis() {
    let dir = tempfile::tempdir().unwrap();
    run(
        dir.path(),
        "gnss_planetary_r.mat",
        &["--gnss-time-offset-s", "4"],
    );
    let s = score(dir.path(), "smoothed.csv", [-0.156, 0.511, 0.004]);
    println!(
        "rover travel direction in the IMU's axes (position-only smoother): {:.1} deg",
        s.travel_direction
    );
    assert!(
        (-100.0..=-60.0).contains(&s.travel_direction),
        "{}",
        s.travel_direction
    );
}

/// The rover as KF-GINS text (the RTK track at 1 Hz, 1 m sigmas), imported with no
/// initial-state flags: the alignment's start and its sigmas against the track at that
/// epoch, and the filter's horizontal RMS against the track, beside the same filter
/// started from the track (its position and velocity at the alignment epoch, the IMU point
/// found with the alignment's attitude, sigmas 0.1 m and 0.02 m/s; the attitude stays the
/// alignment's: the track has none). The alignment's position must lie within 3 of its
/// sigmas of the track.
#[test]
fn the_rover_from_kf_gins_text_against_a_start_from_the_track() {
    let nav = tempfile::tempdir().unwrap();
    run(nav.path(), "gnss_planetary_r.mat", &SETTINGS);
    let truth = read_trajectory_csv(
        std::io::BufReader::new(std::fs::File::open(nav.path().join("truth.csv")).unwrap()),
        "truth.csv",
    )
    .unwrap();
    let import = |dir: &std::path::Path, extra: &[String]| {
        super::kf_gins::write_fixture(dir);
        let d = dir.to_str().unwrap().to_owned();
        let rest: Vec<&str> = SETTINGS
            .iter()
            .copied()
            .chain(extra.iter().map(String::as_str))
            .collect();
        aidnav_ok(&super::kf_gins::import_args(
            &d,
            "gnss.txt",
            &d,
            ["-0.511", "-0.156", "0.004"],
            &rest,
        ));
        std::fs::copy(nav.path().join("truth.csv"), dir.join("truth.csv")).unwrap();
        aidnav_ok(&[
            "estimate",
            &format!("{d}/dataset.mcap"),
            "-o",
            &d,
            "--no-smooth",
        ]);
        score(dir, "filter.csv", LARM_B)
    };
    let get = |dir: &std::path::Path, key: &str| -> f64 {
        let t = std::fs::read_to_string(dir.join("estimator.toml")).unwrap();
        let l = t
            .lines()
            .find(|l| l.starts_with(&format!("{key} ")))
            .unwrap();
        l.split('=')
            .nth(1)
            .unwrap()
            .trim()
            .trim_matches(['[', ']'])
            .parse()
            .unwrap_or(f64::NAN)
    };
    let a = tempfile::tempdir().unwrap();
    let own = import(a.path(), &[]);
    let t0 = get(a.path(), "start_s");
    let (lat, lon, h) = (
        get(a.path(), "lat_deg"),
        get(a.path(), "lon_deg"),
        get(a.path(), "h_m"),
    );
    let rph = [
        get(a.path(), "roll_deg"),
        get(a.path(), "pitch_deg"),
        get(a.path(), "heading_deg"),
    ];
    let (hs, vs) = (
        get(a.path(), "initial_horizontal_sigma_m"),
        get(a.path(), "initial_vertical_sigma_m"),
    );
    let i = truth.partition_point(|r| r.t < t0 - 0.03);
    let tr = &truth[i];
    // The track is the antenna's: the IMU is at the antenna minus C_nb larm.
    let c = nalgebra::Rotation3::from_euler_angles(
        rph[0].to_radians(),
        rph[1].to_radians(),
        rph[2].to_radians(),
    );
    let arm = c * nalgebra::Vector3::from(LARM_B);
    let re = 6.371e6;
    let imu_lat = tr.lat - arm.x / re;
    let imu_lon = tr.lon - arm.y / (re * tr.lat.cos());
    let imu_h = tr.h + arm.z;
    let dn = (lat.to_radians() - imu_lat) * re;
    let de = (lon.to_radians() - imu_lon) * re * imu_lat.cos();
    let dh = h - imu_h;
    let track = tempfile::tempdir().unwrap();
    let from_track = import(
        track.path(),
        &[
            "--initial-t-s".into(),
            format!("{t0}"),
            "--initial-llh-deg-m".into(),
            format!("{}", imu_lat.to_degrees()),
            format!("{}", imu_lon.to_degrees()),
            format!("{imu_h}"),
            "--initial-v-n-mps".into(),
            format!("{}", tr.v_ned[0]),
            format!("{}", tr.v_ned[1]),
            format!("{}", tr.v_ned[2]),
            "--initial-rph-deg".into(),
            format!("{}", rph[0]),
            format!("{}", rph[1]),
            format!("{}", rph[2]),
            "--initial-horizontal-sigma-m".into(),
            "0.1".into(),
            "--initial-vertical-sigma-m".into(),
            "0.1".into(),
            "--initial-velocity-sigma-mps".into(),
            "0.02".into(),
            "--initial-level-sigma-deg".into(),
            format!("{}", get(a.path(), "initial_level_sigma_deg")),
            "--initial-heading-sigma-deg".into(),
            format!("{}", get(a.path(), "initial_heading_sigma_deg")),
        ],
    );
    println!(
        "rover from KF-GINS text: alignment at {t0:.3} s, position error against the track north {dn:.3} m, east {de:.3} m, down {:.3} m (sigmas {hs:.3} / {vs:.3} m); filter horizontal RMS {:.3} m from its own alignment, {:.3} m started from the track",
        -dh, own.h_rms, from_track.h_rms
    );
    assert!(
        dn.hypot(de) < 3.0 * hs * std::f64::consts::SQRT_2,
        "{dn} {de} vs {hs}"
    );
    assert!(dh.abs() < 3.0 * vs, "{dh} vs {vs}");
}

/// The noisy GNSS file (5 m position noise, velocity with it), position and velocity at
/// 1 Hz with the file's own sigmas (stdm 5 m, stdv 0.05 m/s), scored against the RTK track
/// at the antenna. Bars (the issue's): smoother RMS at most a third of the fixes' own RMS
/// error against the track, filter at most half; heading within 10 deg of the course
/// (median) for both.
#[test]
fn noisy_gnss_at_1_hz() {
    let dir = tempfile::tempdir().unwrap();
    let mut extra = SETTINGS.to_vec();
    extra.push("--gnss-velocity");
    let wall = run(dir.path(), "gnss_planetary.mat", &extra);
    let (f, s) = (
        score(dir.path(), "filter.csv", LARM_B),
        score(dir.path(), "smoothed.csv", LARM_B),
    );
    // The fixes' own error: the noisy track against the reference at the 1 Hz samples.
    let (noisy, rtk) = (
        super::rover_gnss("gnss_planetary.mat"),
        super::rover_gnss("gnss_planetary_r.mat"),
    );
    let re = 6.371e6;
    let e2: Vec<f64> = (0..rtk.t.len())
        .step_by(20)
        .map(|i| {
            let dn = (noisy.llh[i][0] - rtk.llh[i][0]) * re;
            let de = (noisy.llh[i][1] - rtk.llh[i][1]) * re * rtk.llh[i][0].cos();
            dn * dn + de * de
        })
        .collect();
    let fix_rms = (e2.iter().sum::<f64>() / e2.len() as f64).sqrt();
    report("noisy GNSS 1 Hz (position + velocity)", wall, &f, &s);
    println!("rover, noisy GNSS: the fixes' own horizontal RMS {fix_rms:.3} m");
    assert!(
        s.h_rms <= fix_rms / 3.0,
        "smoother {} vs fixes {fix_rms}",
        s.h_rms
    );
    assert!(
        f.h_rms <= fix_rms / 2.0,
        "filter {} vs fixes {fix_rms}",
        f.h_rms
    );
    assert!(f.heading_course < 10.0 && s.heading_course < 10.0);
}

fn rtk_with_outages(estimator: &[&str]) -> (f64, Score, Score) {
    let dir = tempfile::tempdir().unwrap();
    let mut extra = SETTINGS.to_vec();
    extra.extend(["--outage-period-s", "90", "--outage-length-s", "30"]);
    let wall = run_with(dir.path(), "gnss_planetary_r.mat", &extra, estimator);
    (
        wall,
        score(dir.path(), "filter.csv", LARM_B),
        score(dir.path(), "smoothed.csv", LARM_B),
    )
}

/// The RTK track as 1 Hz fixes (the file's stdm, 1 m) with 30 s outages every 90 s, with the
/// constraint and the default settings (gate on). Metric: the RMS over the outages of each
/// outage's largest horizontal drift at the antenna. Bars: filter below 10 m (KF-GINS,
/// position only: 28.7 m), smoother below 2 m, heading within 10 deg of the course (median)
/// for filter and smoother. The three fixes after the last outage (NIS 92-113 against a gate
/// of 21.1) are rejected; the recovery runs the filter again from the first of them with the
/// gate open, so the smoother carries them back into the outage.
#[test]
fn rtk_outages_with_the_constraint() {
    let (f, s) = outage_case("", &[]);
    assert!(s.outage_rms() < f.outage_rms());
    assert!(s.outage_rms() < 2.0, "smoother {} m", s.outage_rms());
}

/// The outage case with `estimator` settings, reported as `case`, and the bars every form of
/// it meets: four outages scored, the filter below 10 m, the heading within 10 deg of the
/// course for filter and smoother.
fn outage_case(case: &str, estimator: &[&str]) -> (Score, Score) {
    let (wall, f, s) = rtk_with_outages(estimator);
    let case = format!("RTK 1 Hz, 30 s outages every 90 s, constraint{case}");
    report(&case, wall, &f, &s);
    assert_eq!(f.outage_max.len(), 4, "{:?}", f.outage_max);
    assert!(f.outage_rms() < 10.0, "filter {}", f.outage_rms());
    assert!(f.heading_course < 10.0 && s.heading_course < 10.0);
    (f, s)
}

/// The same outages with the recovery of before (`recovery_window_s = 0`: the covariance
/// inflated at the fourth fix after the last outage): the README's row of what the recovery
/// by replay mends. The smoother takes the inflation for process noise, so no fix after the
/// outage reaches back into it: measured 5.64 m, the last outage 11.0 m. Asserted: the bars
/// every form meets, and the smoother worse than with the recovery by replay's 2 m bar.
#[test]
fn rtk_outages_with_the_inflating_recovery() {
    let (_, s) = outage_case(", inflating recovery", &["recovery_window_s = 0.0"]);
    assert!(s.outage_rms() > 2.0, "smoother {} m", s.outage_rms());
}

/// Continuous 1 Hz RTK fixes with the constraint: the table's first row. The smoother is
/// better than the filter in the horizontal.
#[test]
fn continuous_rtk_with_the_constraint() {
    let dir = tempfile::tempdir().unwrap();
    let wall = run(dir.path(), "gnss_planetary_r.mat", &SETTINGS);
    let (f, s) = (
        score(dir.path(), "filter.csv", LARM_B),
        score(dir.path(), "smoothed.csv", LARM_B),
    );
    report("RTK 1 Hz continuous, constraint", wall, &f, &s);
    assert!(s.h_rms < f.h_rms, "{} vs {}", s.h_rms, f.h_rms);
    assert!(f.heading_course < 10.0 && s.heading_course < 10.0);
}

/// A NaveGo track without `vel` (only GNSS velocity aiding and a reference's truth velocity
/// need it): the rover's RTK track written again without it imports, as the GNSS file and as
/// the reference (whose truth velocity is then unknown, NaN), and `--gnss-velocity` with it is
/// refused naming the file and the field. The importer had refused every such file ("field
/// `vel` is missing or not numeric"). The same file with `vel` reads back as the original.
#[test]
fn a_track_without_velocity_imports_and_velocity_aiding_names_the_missing_field() {
    let dir = tempfile::tempdir().unwrap();
    let g = super::rover_gnss("gnss_planetary_r.mat");
    let n = g.t.len() as i32;
    let col = |k: usize| g.llh.iter().map(|r| r[k]).collect::<Vec<f64>>();
    let mut fields = vec![
        ("t", [n, 1], g.t.clone()),
        ("lat", [n, 1], col(0)),
        ("lon", [n, 1], col(1)),
        ("h", [n, 1], col(2)),
        ("larm", [3, 1], g.larm.as_slice().to_vec()),
        ("stdm", [1, 3], vec![g.stdm; 3]),
    ];
    let no_vel = dir.path().join("no-vel.mat");
    super::write_mat_struct(&no_vel, "gnss", &fields);
    let vel = g.vel.as_ref().unwrap();
    fields.push((
        "vel",
        [n, 3],
        (0..3).flat_map(|k| vel.iter().map(move |r| r[k])).collect(),
    ));
    let with_vel = dir.path().join("with-vel.mat");
    super::write_mat_struct(&with_vel, "gnss", &fields);
    let back = aidnav_core::import::navego::read_gnss(
        &aidnav_core::import::mat::read_mat(std::fs::File::open(&with_vel).unwrap()).unwrap(),
        "with-vel.mat",
    )
    .unwrap();
    assert_eq!((&back.t, &back.llh, &back.vel), (&g.t, &g.llh, &g.vel));
    let import = |gnss: &std::path::Path, reference: Option<&std::path::Path>, extra: &[&str]| {
        let out = dir.path().join("out");
        let mut args: Vec<&str> = Vec::new();
        if let Some(r) = reference {
            args.extend(["--reference", r.to_str().unwrap()]);
        }
        args.extend(extra);
        (import_rover_imu_with(gnss, &out, &args), out)
    };
    let (r, out) = import(&no_vel, Some(&no_vel), &[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let truth = std::fs::read_to_string(out.join("truth.csv")).unwrap();
    let row: Vec<&str> = truth.lines().nth(1).unwrap().split(',').collect();
    // t, lat, lon, h, then v n, e, d: unknown.
    assert!(row[4..7].iter().all(|v| *v == "NaN"), "{row:?}");
    // Estimated, reported and exported against it (the truth reader had refused the NaN
    // velocity: report and export exit 2, a review's find).
    let o = out.to_str().unwrap();
    aidnav_ok(&[
        "estimate",
        &format!("{o}/dataset.mcap"),
        "-o",
        o,
        "--no-smooth",
    ]);
    let r = aidnav(&["report", o]);
    let text = String::from_utf8_lossy(&r.stdout);
    assert!(
        text.contains("verdict: "),
        "{text}{}",
        String::from_utf8_lossy(&r.stderr)
    );
    aidnav_ok(&["export", o]);
    aidnav_ok(&["export", &format!("{o}/truth.csv"), "--format", "geojson"]);
    let (r, _) = import(&no_vel, None, &["--gnss-velocity"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("no-vel.mat: no field `vel` (the NED velocity): --gnss-velocity needs it"),
        "{err}"
    );
}

/// The NaveGo importer checks `vel` against the track as the CSV one does its columns: the
/// rover's RTK track written with its `vel` east-north-up is refused with `--gnss-velocity`,
/// naming the field and NaveGo's frame; as north-east-down it imports. `stdm` is set to 10 cm
/// (the RTK track's own error is a few cm), so that the slow rover moves the check's 10 m in
/// enough stretches (with the file's 1 m it is not checked, and the log says so).
#[test]
fn a_navego_velocity_in_the_wrong_frame_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let g = super::rover_gnss("gnss_planetary_r.mat");
    let n = g.t.len() as i32;
    let col = |k: usize| g.llh.iter().map(|r| r[k]).collect::<Vec<f64>>();
    let vel = g.vel.as_ref().unwrap();
    let write = |name: &str, order: [usize; 3], sign: [f64; 3], stdm: f64| {
        let path = dir.path().join(name);
        super::write_mat_struct(
            &path,
            "gnss",
            &[
                ("t", [n, 1], g.t.clone()),
                ("lat", [n, 1], col(0)),
                ("lon", [n, 1], col(1)),
                ("h", [n, 1], col(2)),
                ("larm", [3, 1], g.larm.as_slice().to_vec()),
                ("stdm", [1, 3], vec![stdm; 3]),
                ("stdv", [1, 3], vec![0.05; 3]),
                (
                    "vel",
                    [n, 3],
                    (0..3)
                        .flat_map(|k| vel.iter().map(move |r| sign[k] * r[order[k]]))
                        .collect(),
                ),
            ],
        );
        path
    };
    let import = |gnss: &std::path::Path| {
        import_rover_imu_with(gnss, &dir.path().join("out"), &["--gnss-velocity"])
    };
    let ned = write("ned.mat", [0, 1, 2], [1.0, 1.0, 1.0], 0.1);
    let r = import(&ned);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    let line = err
        .lines()
        .find(|l| l.contains("the GNSS velocity against the track"))
        .unwrap_or_else(|| panic!("not checked: {err}"));
    println!("{line}");
    let enu = write("enu.mat", [1, 0, 2], [1.0, 1.0, -1.0], 0.1);
    let r = import(&enu);
    let err = String::from_utf8_lossy(&r.stderr);
    println!("{err}");
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("enu.mat: the GNSS velocity (field `vel` of ")
            && err.contains("disagrees with the track of its own fixes")
            && err.contains("NaveGo's `vel` is north, east, down; was this file's written east, north, up?; refused"),
        "{err}"
    );
    // With the fixes' sigma at 2 cm the alignment's fit over the window, which leaves the
    // IMU's noise out, cannot follow them, and its converged fits all run backward: the
    // error says so (it had said "no starting heading converged").
    let tight = write("tight.mat", [0, 1, 2], [1.0, 1.0, 1.0], 0.02);
    let r = import(&tight);
    let err = String::from_utf8_lossy(&r.stderr);
    println!("{err}");
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("every fit that converged moves the vehicle backward")
            && err.contains("the fixes disagree with the IMU far more than their sigmas allow"),
        "{err}"
    );
}

/// `import navego` of the rover's IMU with the GNSS file `gnss` into `out`, with the rover
/// cases' [`SETTINGS`] and then `extra`.
fn import_rover_imu_with(
    gnss: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    let imu = format!("{DATA}/imu_planetary.mat");
    let mut args = vec![
        "import",
        "navego",
        "--imu",
        &imu,
        "--gnss",
        gnss.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    args.extend(SETTINGS);
    args.extend(extra);
    aidnav(&args)
}
