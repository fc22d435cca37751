//! The KF-GINS / i2Nav text formats: the rover set written in them (from the MAT files,
//! read here), imported, and estimated like the NaveGo import; bad lines are located.
use super::{aidnav, aidnav_ok};
use std::fmt::Write as _;

pub(super) fn write_fixture(dir: &std::path::Path) -> (usize, usize) {
    write_fixture_axes(dir, &nalgebra::Matrix3::identity())
}

/// The rover set in KF-GINS text, its IMU axes turned by `to_file` (forward-right-down
/// to the file's axes).
fn write_fixture_axes(dir: &std::path::Path, to_file: &nalgebra::Matrix3<f64>) -> (usize, usize) {
    let (imu, g) = super::rover();
    let mut s = String::from("# time dtheta_x dtheta_y dtheta_z dv_x dv_y dv_z\n");
    for k in 1..imu.t.len() {
        let dt = imu.t[k] - imu.t[k - 1];
        let (w, f) = (to_file * imu.wb[k] * dt, to_file * imu.fb[k] * dt);
        writeln!(
            s,
            "{:.9} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e}",
            imu.t[k], w.x, w.y, w.z, f.x, f.y, f.z
        )
        .unwrap();
    }
    std::fs::write(dir.join("imu.txt"), s).unwrap();
    let mut s = String::new();
    let mut n = 0;
    for (i, &t) in g.t.iter().enumerate().step_by(20) {
        let [lat, lon, h] = g.llh[i];
        writeln!(
            s,
            "{t:.6} {:.10} {:.10} {h:.4} 1.0 1.0 1.0",
            lat.to_degrees(),
            lon.to_degrees()
        )
        .unwrap();
        n += 1;
    }
    std::fs::write(dir.join("gnss.txt"), s).unwrap();
    (imu.t.len() - 1, n)
}

fn import(dir: &std::path::Path, gnss: &str) -> std::process::Output {
    import_with(dir, gnss, &[])
}

fn import_with(dir: &std::path::Path, gnss: &str, extra: &[&str]) -> std::process::Output {
    let d = dir.to_str().unwrap();
    aidnav(&import_args(
        d,
        gnss,
        d,
        ["-0.156", "0.511", "0.004"],
        extra,
    ))
}

/// `import kf-gins` of `dir/imu.txt` and `dir/gnss` into `out`, the antenna at `lever_b_m`,
/// then `extra` and the tests' IMU model flags.
pub(super) fn import_args(
    dir: &str,
    gnss: &str,
    out: &str,
    lever_b_m: [&str; 3],
    extra: &[&str],
) -> Vec<String> {
    let (imu, gnss) = (format!("{dir}/imu.txt"), format!("{dir}/{gnss}"));
    let mut args = vec![
        "import", "kf-gins", "--imu", &imu, "--gnss", &gnss, "-o", out,
    ];
    args.push("--lever-arm-b-m");
    args.extend(lever_b_m);
    super::with_model(&args, extra)
}

#[test]
fn the_rover_in_kf_gins_format_imports_and_estimates() {
    let dir = tempfile::tempdir().unwrap();
    let (n_imu, n_fix) = write_fixture(dir.path());
    let out = import(dir.path(), "gnss.txt");
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains(&format!("imported {} IMU samples", n_imu - 1)),
        "{text}"
    );
    // The first fix (t = 0) comes before the first IMU line (t = 0.005 s) and is left out.
    assert!(text.contains(&format!(", {} fixes (", n_fix - 1)), "{text}");
    // ... and said so.
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("gnss.txt: 1 of ") && err.contains("outside the IMU's time span"),
        "{err}"
    );
    // Spot check against the source: the first increment and fix as written above.
    let data = dir.path().join("dataset.mcap");
    let reader =
        aidnav_core::dataset::DatasetReader::new(std::fs::File::open(&data).unwrap()).unwrap();
    assert_eq!(
        reader.header().sensors[0].lever_arm_b,
        nalgebra::Vector3::new(-0.156, 0.511, 0.004)
    );
    let first_imu = super::first_imu(&data);
    let line2: Vec<f64> = std::fs::read_to_string(dir.path().join("imu.txt"))
        .unwrap()
        .lines()
        .nth(2)
        .unwrap()
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(first_imu.inc.dtheta_ib_b.get(0), line2[1]);
    assert_eq!(first_imu.inc.dv_ib_b.get(2), line2[6]);
    let text = aidnav_ok(&[
        "estimate",
        dir.path().join("dataset.mcap").to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
        "--no-smooth",
    ]);
    // Every fix after the alignment's epoch is used; the ones before it are counted.
    let (used, before) = super::fixes_used(&text);
    assert_eq!(used + before, n_fix - 1, "{text}");
    assert!(used > 200, "{text}");
}

/// The rover's IMU turned to forward-left-up (z up: +9.8 m/s^2 on z at rest): imported as
/// forward-right-down it is refused with what was found and the option to use; with
/// `--axes flu` the dataset, the alignment and the whole solution equal the
/// forward-right-down import (the written increments differ only in sign, so the bar is
/// the 0.1 deg and 1 cm; measured: equal to the last printed digit).
#[test]
fn a_z_up_imu_needs_its_axes_and_then_gives_the_same_solution() {
    let frd = tempfile::tempdir().unwrap();
    write_fixture(frd.path());
    let flu = tempfile::tempdir().unwrap();
    let to_flu = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
    write_fixture_axes(flu.path(), &to_flu);
    let out = import(flu.path(), "gnss.txt");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("imu.txt") && err.contains("upside down") && err.contains("--axes flu"),
        "{err}"
    );
    assert!(!flu.path().join("dataset.mcap").exists());
    for (dir, axes) in [(frd.path(), "frd"), (flu.path(), "flu")] {
        let out = import_with(dir, "gnss.txt", &["--axes", axes]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        aidnav_ok(&[
            "estimate",
            dir.join("dataset.mcap").to_str().unwrap(),
            "-o",
            dir.to_str().unwrap(),
            "--no-smooth",
        ]);
    }
    let initial = |d: &std::path::Path, key: &str| -> f64 {
        let t = std::fs::read_to_string(d.join("estimator.toml")).unwrap();
        let l = t.lines().find(|l| l.starts_with(key)).unwrap();
        l.split('=').nth(1).unwrap().trim().parse().unwrap()
    };
    for key in ["roll_deg", "pitch_deg", "heading_deg"] {
        let (a, b) = (initial(frd.path(), key), initial(flu.path(), key));
        assert!((a - b).abs() < 0.1, "{key}: {a} vs {b}");
    }
    let read = |d: &std::path::Path| {
        aidnav_core::export::read_trajectory_csv(
            std::io::BufReader::new(std::fs::File::open(d.join("filter.csv")).unwrap()),
            "filter.csv",
        )
        .unwrap()
    };
    let (a, b) = (read(frd.path()), read(flu.path()));
    assert_eq!(a.len(), b.len());
    let (mut dp, mut da) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(&b) {
        dp = dp
            .max(aidnav_core::export::horizontal_distance(x, y))
            .max((x.h - y.h).abs());
        for k in 0..3 {
            da = da.max((x.rph[k] - y.rph[k]).abs().to_degrees());
        }
    }
    println!(
        "z-up import against forward-right-down: largest differences {dp:.2e} m, {da:.2e} deg"
    );
    assert!(dp < 0.01 && da < 0.1, "{dp} m, {da} deg");
}

/// One IMU sample above 1000 g in a recorded file (a dv of 100 m/s in 5 ms, 2000 g): an
/// outlier in a stream, so the import keeps it, the estimator refuses and counts it and
/// bridges the gap, and the estimate completes.
#[test]
fn a_single_sample_over_1000_g_is_refused_counted_and_bridged() {
    let dir = tempfile::tempdir().unwrap();
    write_fixture(dir.path());
    let imu = std::fs::read_to_string(dir.path().join("imu.txt")).unwrap();
    let mut lines: Vec<String> = imu.lines().map(str::to_owned).collect();
    let mut f: Vec<String> = lines[30_000]
        .split_whitespace()
        .map(str::to_owned)
        .collect();
    f[4] = "100.0".into();
    lines[30_000] = f.join(" ");
    std::fs::write(dir.path().join("imu.txt"), lines.join("\n") + "\n").unwrap();
    let out = import(dir.path(), "gnss.txt");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = aidnav_ok(&[
        "estimate",
        dir.path().join("dataset.mcap").to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
    ]);
    assert!(text.contains("(1 refused as bad values"), "{text}");
    assert!(dir.path().join("smoothed.csv").exists());
}

/// GNSS times on another clock (1e4 s later than every IMU sample): refused, naming the
/// file and the spans, with the option that fixes it; with the offset the import works.
#[test]
fn a_gnss_file_outside_the_imu_span_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_fixture(dir.path());
    let gnss = std::fs::read_to_string(dir.path().join("gnss.txt")).unwrap();
    let shifted: String = gnss
        .lines()
        .map(|l| {
            let mut f: Vec<String> = l.split_whitespace().map(str::to_owned).collect();
            f[0] = format!("{:.6}", f[0].parse::<f64>().unwrap() + 1.0e4);
            f.join(" ") + "\n"
        })
        .collect();
    std::fs::write(dir.path().join("late.txt"), shifted).unwrap();
    let out = import(dir.path(), "late.txt");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("late.txt: none of its") && err.contains("--gnss-time-offset-s"),
        "{err}"
    );
    let out = import_with(dir.path(), "late.txt", &["--gnss-time-offset-s", "-1e4"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A simulated z-up IMU at rest (the car scenario's first 30 s, its increments turned to
/// forward-left-up and written as KF-GINS text with its fixes) imported with `--axes flu`:
/// roll and pitch near the truth's 0, within three of the alignment's level sigmas.
#[test]
fn a_simulated_z_up_imu_at_rest_is_level() {
    use aidnav_core::dataset::records::{MeasValue, Record};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    aidnav_ok(&["simulate", "car-gnss", "-o", d, "--duration-s", "60"]);
    let mut reader = aidnav_core::dataset::DatasetReader::new(
        std::fs::File::open(dir.path().join("dataset.mcap")).unwrap(),
    )
    .unwrap();
    let (mut imu, mut gnss) = (String::new(), String::new());
    while let Some(r) = reader.next_record() {
        let r = r.unwrap();
        match r {
            Record::Imu(s) => {
                let (w, v) = (s.inc.dtheta_ib_b.vector(), s.inc.dv_ib_b.vector());
                writeln!(
                    imu,
                    "{:.9} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e}",
                    s.t, w.x, -w.y, -w.z, v.x, -v.y, -v.z
                )
                .unwrap();
            }
            Record::Measurement(m) => {
                if let MeasValue::Position { n_e, h, .. } = m.value {
                    let (lat, lon) = aidnav_core::nvector::lat_lon_from_n(
                        &aidnav_core::frames::Vec3::from_vector(n_e),
                    );
                    writeln!(
                        gnss,
                        "{:.6} {:.10} {:.10} {h:.4} 1.5 1.5 3.0",
                        m.t,
                        lat.to_degrees(),
                        lon.to_degrees()
                    )
                    .unwrap();
                }
            }
            _ => {}
        }
    }
    std::fs::write(dir.path().join("imu.txt"), imu).unwrap();
    std::fs::write(dir.path().join("gnss.txt"), gnss).unwrap();
    let o = format!("{d}/import");
    aidnav_ok(&import_args(
        d,
        "gnss.txt",
        &o,
        ["0.5", "0", "-1.2"],
        &["--axes", "flu"],
    ));
    let t = std::fs::read_to_string(format!("{o}/estimator.toml")).unwrap();
    let get = |key: &str| -> f64 {
        let l = t.lines().find(|l| l.starts_with(key)).unwrap();
        l.split('=').nth(1).unwrap().trim().parse().unwrap()
    };
    let (roll, pitch, sigma) = (
        get("roll_deg"),
        get("pitch_deg"),
        get("initial_level_sigma_deg"),
    );
    println!(
        "simulated z-up IMU at rest, imported with --axes flu: roll {roll:.4} deg, pitch {pitch:.4} deg (level sigma {sigma:.4} deg)"
    );
    // Within three of the alignment's own level sigmas (the accelerometer biases of the
    // tactical IMU tilt the level by a few mrad), and far from the 180 deg of a wrong axis.
    assert!(
        roll.abs() < 3.0 * sigma && pitch.abs() < 3.0 * sigma && sigma < 0.5,
        "roll {roll}, pitch {pitch}, sigma {sigma}"
    );
}

#[test]
fn bad_lines_name_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    write_fixture(dir.path());
    let gnss = std::fs::read_to_string(dir.path().join("gnss.txt")).unwrap();
    let lines: Vec<&str> = gnss.lines().collect();
    // A truncated last line.
    std::fs::write(
        dir.path().join("cut.txt"),
        format!("{}\n{}\n{}", lines[0], lines[1], &lines[2][..12]),
    )
    .unwrap();
    let err = String::from_utf8(import(dir.path(), "cut.txt").stderr).unwrap();
    assert!(
        err.contains("cut.txt:3: ") && err.contains("truncated"),
        "{err}"
    );
    // Time going back.
    std::fs::write(
        dir.path().join("back.txt"),
        format!("{}\n{}\n{}\n", lines[0], lines[2], lines[1]),
    )
    .unwrap();
    let err = String::from_utf8(import(dir.path(), "back.txt").stderr).unwrap();
    assert!(
        err.contains("back.txt:3: ") && err.contains("does not increase"),
        "{err}"
    );
    // Rates given where increments are expected (the mixed-units mistake).
    let imu = std::fs::read_to_string(dir.path().join("imu.txt")).unwrap();
    let mut bad: Vec<String> = imu.lines().take(50).map(str::to_owned).collect();
    bad[10] = "0.05 5.0 0.0 0.0 0.0 0.0 -0.05".into();
    std::fs::write(dir.path().join("imu.txt"), bad.join("\n")).unwrap();
    let err = String::from_utf8(import(dir.path(), "gnss.txt").stderr).unwrap();
    assert!(err.contains("angle increment above pi"), "{err}");
}

/// The reference trajectory is `--reference` for KF-GINS as for NaveGo (one spelling across
/// the importers; it was `--truth` here), and the old spelling still works: both write the
/// `.nav` rows inside the IMU span as truth.csv.
#[test]
fn the_reference_flag_is_spelled_as_for_navego() {
    let dir = tempfile::tempdir().unwrap();
    write_fixture(dir.path());
    let (_, g) = super::rover();
    let mut nav = String::new();
    let mut n = 0;
    for (i, &t) in g.t.iter().enumerate().step_by(100) {
        let [lat, lon, h] = g.llh[i];
        let v = g.vel.as_ref().unwrap()[i];
        writeln!(
            nav,
            "2000 {t:.6} {:.10} {:.10} {h:.4} {} {} {} 0 0 0",
            lat.to_degrees(),
            lon.to_degrees(),
            v[0],
            v[1],
            v[2]
        )
        .unwrap();
        n += 1;
    }
    std::fs::write(dir.path().join("ref.nav"), nav).unwrap();
    let r = dir.path().join("ref.nav");
    for flag in ["--reference", "--truth"] {
        let out = import_with(dir.path(), "gnss.txt", &[flag, r.to_str().unwrap()]);
        assert!(
            out.status.success(),
            "{flag}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let truth = std::fs::read_to_string(dir.path().join("truth.csv")).unwrap();
        let rows = truth.lines().filter(|l| !l.starts_with('#')).count() - 1;
        println!("{flag}: {rows} truth rows of {n} in ref.nav");
        assert!(rows + 2 >= n && rows <= n, "{flag}: {rows} of {n}");
    }
}

/// Accelerometer unit and layout mistakes are refused at import, naming the file, what was
/// found and the likely mistake: the rover's velocity increments written in g, and written as
/// accelerations (m/s^2) where increments belong. Both imported with exit 0, and the estimate
/// left the Earth (a height of -2e5 m at 125 s).
#[test]
fn accelerometer_unit_mistakes_are_refused_at_import() {
    let dir = tempfile::tempdir().unwrap();
    write_fixture(dir.path());
    let good = std::fs::read_to_string(dir.path().join("imu.txt")).unwrap();
    let rewrite = |f: &dyn Fn(f64, f64) -> f64| {
        let mut out = String::new();
        let mut last: Option<f64> = None;
        for l in good.lines() {
            if l.starts_with('#') {
                out.push_str(l);
                out.push('\n');
                continue;
            }
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            let dt = last.map_or(0.005, |p| v[0] - p);
            last = Some(v[0]);
            let dv: Vec<f64> = v[4..7].iter().map(|&x| f(x, dt)).collect();
            writeln!(
                out,
                "{:.9} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e}",
                v[0], v[1], v[2], v[3], dv[0], dv[1], dv[2]
            )
            .unwrap();
        }
        std::fs::write(dir.path().join("imu.txt"), out).unwrap();
    };
    for (what, f, expect) in [
        (
            "in g",
            &(|x: f64, _dt: f64| x / 9.80665) as &dyn Fn(f64, f64) -> f64,
            "the accelerometers are likely in g, not m/s^2",
        ),
        (
            "accelerations",
            &(|x: f64, dt: f64| x / dt) as &dyn Fn(f64, f64) -> f64,
            "likely accelerations where velocity increments belong",
        ),
    ] {
        rewrite(f);
        let out = import(dir.path(), "gnss.txt");
        let err = String::from_utf8_lossy(&out.stderr);
        println!("increments {what}: {err}");
        assert_eq!(out.status.code(), Some(2), "{what}: {err}");
        assert!(
            err.contains("imu.txt") && err.contains("outside 0.2 g .. 5 g") && err.contains(expect),
            "{what}: {err}"
        );
        assert!(!dir.path().join("dataset.mcap").exists());
        // Into a directory of its own: refused, and no empty directory left holding only the
        // lock file (as there had been).
        let fresh = dir.path().join("fresh");
        let d = dir.path().to_str().unwrap();
        let args = import_args(
            d,
            "gnss.txt",
            fresh.to_str().unwrap(),
            ["-0.156", "0.511", "0.004"],
            &[],
        );
        assert_eq!(aidnav(&args).status.code(), Some(2), "{what}");
        assert!(!fresh.exists(), "{what}: the refused import left {fresh:?}");
    }
    // One 900 g sample in the first second (a knock): imported, not a unit mistake (the
    // check is on the per-axis median; with the mean, 5.5 g at 200 Hz: refused).
    // (the closure sees each line's three components in turn: the 10th line's z is call 30)
    let n = std::cell::Cell::new(0);
    rewrite(&|x: f64, dt: f64| {
        n.set(n.get() + 1);
        if n.get() == 30 {
            -900.0 * 9.80665 * dt
        } else {
            x
        }
    });
    let out = import(dir.path(), "gnss.txt");
    assert!(
        out.status.success(),
        "a knock: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A sensor warming up: its first 0.6 s written as zeros (gyro and accelerometer). The
    // check reads the first second of live samples (the zeros' median was "no gravity").
    let warm: Vec<String> = good
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let v: Vec<&str> = l.split_whitespace().collect();
            if (1..=120).contains(&i) && v.len() == 7 {
                format!("{} 0 0 0 0 0 0", v[0])
            } else {
                l.to_owned()
            }
        })
        .collect();
    std::fs::write(dir.path().join("imu.txt"), warm.join("\n") + "\n").unwrap();
    let out = import(dir.path(), "gnss.txt");
    assert!(
        out.status.success(),
        "a warm-up: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `--imu-model` takes an `[imu]` table, an IMU sensor specification file (the project's own
/// config/sensors/ layout, which it had refused: "unknown table or key `kind`") or a
/// ready-made specification's name; all three give the estimator the same model as the flags
/// with the specification's figures, a flag still overrides the file, and the simulator-only
/// keys of a specification (the truth's biases, the rate) are passed over. A specification of
/// another kind, a misspelt key and an unknown name are refused, naming the file.
#[test]
fn the_imu_model_comes_from_a_table_a_specification_file_or_its_name() {
    let dir = tempfile::tempdir().unwrap();
    write_fixture(dir.path());
    let d = dir.path().to_str().unwrap();
    let spec_file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/sensors/tactical-mems-imu.toml"
    );
    let spec = std::fs::read_to_string(spec_file).unwrap();
    // The same figures as an [imu] table (the spec's lines that are model keys).
    let table: String = std::iter::once("[imu]\n".to_owned())
        .chain(
            spec.lines()
                .filter(|l| {
                    l.contains("_sigma_")
                        || l.contains("_tau_s")
                        || l.contains("_arw_")
                        || l.contains("_vrw_")
                })
                .map(|l| format!("{l}\n")),
        )
        .collect();
    std::fs::write(dir.path().join("table.toml"), &table).unwrap();
    // A specification with the truth-only keys a simulation would take.
    let with_truth = format!("{spec}gyro_bias_deg_per_h = [1.0, -2.0, 0.5]\nloss_rate = 0.01\n");
    std::fs::write(dir.path().join("spec.toml"), &with_truth).unwrap();
    let flags: Vec<String> = spec
        .lines()
        .filter_map(|l| l.split_once(" = "))
        .filter(|(k, _)| !["kind", "description", "rate_hz"].contains(k))
        .flat_map(|(k, v)| [format!("--{}", k.replace('_', "-")), v.to_owned()])
        .collect();
    // The import's command line into `out` with the model flags `model`.
    let args_of = |out: &str, model: &[&str]| -> Vec<String> {
        let (imu, gnss) = (format!("{d}/imu.txt"), format!("{d}/gnss.txt"));
        let lever = ["--lever-arm-b-m", "-0.156", "0.511", "0.004"];
        [
            "import", "kf-gins", "--imu", &imu, "--gnss", &gnss, "-o", out,
        ]
        .iter()
        .chain(&lever)
        .chain(model)
        .map(|s| s.to_string())
        .collect()
    };
    let imu_of = |out: &str, model: &[&str]| -> String {
        let r = aidnav(&args_of(out, model));
        assert!(
            r.status.success(),
            "{model:?}: {}",
            String::from_utf8_lossy(&r.stderr)
        );
        let toml = std::fs::read_to_string(format!("{out}/estimator.toml")).unwrap();
        let start = toml.find("[imu]").expect("an [imu] table");
        let end = toml[start + 5..]
            .find("\n[")
            .map_or(toml.len(), |e| start + 5 + e);
        toml[start..end].to_owned()
    };
    let flag_refs: Vec<&str> = flags.iter().map(String::as_str).collect();
    let by_flags = imu_of(&format!("{d}/flags"), &flag_refs);
    println!("{by_flags}");
    assert!(by_flags.contains("gyro_gm_tau_s = 300"), "{by_flags}");
    let table_path = format!("{d}/table.toml");
    let spec_path = format!("{d}/spec.toml");
    for (name, model) in [
        ("table", vec!["--imu-model", &table_path]),
        ("specification file", vec!["--imu-model", spec_file]),
        (
            "specification with truth keys",
            vec!["--imu-model", &spec_path],
        ),
        ("ready-made name", vec!["--imu-model", "tactical-mems-imu"]),
    ] {
        let got = imu_of(&format!("{d}/{}", name.replace(' ', "-")), &model);
        assert_eq!(got, by_flags, "{name}");
    }
    // A flag over the specification.
    let over = imu_of(
        &format!("{d}/over"),
        &[
            "--imu-model",
            "tactical-mems-imu",
            "--gyro-gm-tau-s",
            "1000",
        ],
    );
    assert_eq!(
        over,
        by_flags.replace("gyro_gm_tau_s = 300", "gyro_gm_tau_s = 1000")
    );
    std::fs::write(
        dir.path().join("typo.toml"),
        spec.replace("gyro_gm_tau_s", "gyro_gm_tau"),
    )
    .unwrap();
    let typo_path = format!("{d}/typo.toml");
    for (model, want) in [
        (
            "dvl-600khz",
            "a sensor specification of kind `dvl`, not an IMU",
        ),
        (
            typo_path.as_str(),
            "typo.toml: gyro_gm_tau is not an IMU model key",
        ),
        (
            "tactical-imu",
            "reading tactical-imu (neither a file nor a ready-made IMU specification)",
        ),
    ] {
        let out = format!("{d}/refused");
        let err = super::aidnav_err(&args_of(&out, &["--imu-model", model]));
        assert!(err.contains(want), "{model}: {err}");
        assert!(!std::path::Path::new(&out).exists());
    }
}
