//! Alignment from data: simulated rests and motions whose exact state the simulator knows.
//! Each case checks the source the alignment chose and that its errors, at its own epoch,
//! match the sigmas it claims; the in-motion Monte Carlo checks that they match on average
//! (RMS of error / sigma near 1), and that a filter started from the alignment does as well
//! as one started from the truth.

use crate::common::{simulate, try_parse as parse};
use aidnav_core::align::{AlignError, AlignSettings, Alignment, HeadingSource, LevelSource, align};
use aidnav_core::dataset::records::Record;
use aidnav_core::filter::estimator::{Estimator, EstimatorOptions, Event};
use aidnav_core::filter::{Filter, FilterConfig, InitialSigmas, nav_error};
use aidnav_core::strapdown::NavState;
use nalgebra::Vector3;

/// A scenario at `lat` with a rest of `rest_s`, then (if `move_s > 0`) a forward acceleration
/// to 2 m/s and a 6 deg/s turn, on the given IMU, with 1 Hz GNSS fixes.
fn scenario(lat: f64, lon: f64, heading: f64, imu: &str, rest_s: f64, move_s: f64) -> String {
    let head = super::common::head(
        7,
        rest_s + move_s,
        [lat, lon, 20.0],
        [1.5, -2.5, heading],
        [0.0; 3],
    );
    let mut s = format!(
        r#"{head}[imu]
spec = "{imu}"
[[sensor]]
name = "gnss"
spec = "gnss"
[[segment]]
duration_s = {rest_s}
"#
    );
    if move_s > 0.0 {
        s.push_str(&format!(
            r#"
[[segment]]
duration_s = 4.0
vdot_eb_b_mps2 = [0.5, 0.0, 0.0]
[[segment]]
duration_s = {}
omega_lb_b_deg_s = [0.0, 0.0, 6.0]
"#,
            move_s - 4.0
        ));
    }
    s
}

/// The truth at `t` among the records.
fn truth_at(recs: &[Record], t: f64) -> NavState {
    recs.iter()
        .find_map(|r| match r {
            Record::Truth(x) if (x.t - t).abs() < 1e-9 => Some(x.nav_state()),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no truth at {t}"))
}

/// Settings for the IMU of the ready-made spec `name` (its figures, as a user would give them).
fn settings(name: &str) -> AlignSettings {
    let deg_h = |x: f64| x.to_radians() / 3600.0;
    let (gb, arw, ab, vrw) = match name {
        "nav-grade-imu" => (
            deg_h(0.003f64.hypot(0.002)),
            0.002,
            0.025f64.hypot(0.01),
            0.002,
        ),
        "tactical-mems-imu" => (deg_h(1.0f64.hypot(0.8)), 0.1, 0.5f64.hypot(0.1), 0.04),
        _ => unreachable!(),
    };
    AlignSettings {
        gyro_bias_sigma_rad_s: gb,
        gyro_arw_rad_per_sqrt_s: f64::to_radians(arw) / 60.0,
        accel_bias_sigma_mps2: ab * 9.806_65e-3,
        accel_vrw_mps_per_sqrt_s: vrw / 60.0,
        ..AlignSettings::default()
    }
}

/// The alignment's errors at its epoch, each divided by its sigma: position (3), velocity (3),
/// level (2), heading (1).
fn normalised_errors(a: &Alignment, truth: &NavState) -> ([f64; 3], [f64; 3], [f64; 2], f64) {
    let e = nav_error(&a.nav, truth);
    (
        [0, 1, 2].map(|k| e.dp[k] / a.pos_sigma_m[k]),
        [0, 1, 2].map(|k| e.dv[k] / a.vel_sigma_mps[k]),
        [0, 1].map(|k| e.psi[k] / a.att_sigma_rad[k]),
        e.psi.z / a.att_sigma_rad[2],
    )
}

fn within_3_sigma(a: &Alignment, truth: &NavState) {
    let (p, v, l, h) = normalised_errors(a, truth);
    println!(
        "  normalised errors: position {p:.2?}, velocity {v:.2?}, level {l:.2?}, heading {h:.2}"
    );
    for x in p.iter().chain(&v).chain(&l).chain(std::iter::once(&h)) {
        assert!(x.abs() <= 3.0, "an error of {x:.2} sigma: {}", a.describe());
    }
}

/// Simulate [`scenario`]`(lat_deg, lon_deg, heading_deg, imu, rest_s, moving_s)` and align
/// with that IMU's settings, which must succeed; the records and the alignment (printed).
fn aligned(
    lat_deg: f64,
    lon_deg: f64,
    heading_deg: f64,
    imu: &str,
    rest_s: f64,
    moving_s: f64,
) -> (Vec<Record>, aidnav_core::align::Alignment) {
    let sc = parse(&scenario(
        lat_deg,
        lon_deg,
        heading_deg,
        imu,
        rest_s,
        moving_s,
    ))
    .unwrap();
    let recs = simulate(&sc);
    let a = align(&recs, &Vector3::zeros(), &settings(imu)).unwrap_or_else(|e| panic!("{e}"));
    println!("{}", a.describe());
    (recs, a)
}

#[test]
fn navigation_grade_imu_gyrocompasses_at_60_deg_north() {
    let (recs, a) = aligned(60.0, 5.0, 37.0, "nav-grade-imu", 300.0, 0.0);
    assert!(matches!(
        a.heading_source,
        HeadingSource::Gyrocompass { .. }
    ));
    assert!(matches!(a.level, LevelSource::Rest { .. }));
    let truth = truth_at(&recs, a.t);
    within_3_sigma(&a, &truth);
    // Measured: 36.94 deg for 37.00, sigma 0.06 deg.
    assert!(a.heading_sigma_rad.to_degrees() < 0.1);
}

#[test]
fn tactical_imu_at_rest_cannot_gyrocompass_and_says_so() {
    let sc = parse(&scenario(60.0, 5.0, 37.0, "tactical-mems-imu", 60.0, 0.0)).unwrap();
    let recs = simulate(&sc);
    let err = align(&recs, &Vector3::zeros(), &settings("tactical-mems-imu")).unwrap_err();
    println!("{err}");
    assert!(matches!(err, AlignError::NoHeading(_)), "{err}");
    assert!(err.to_string().contains("gyrocompassing"), "{err}");
}

#[test]
fn tactical_imu_takes_the_heading_from_motion_after_a_rest() {
    let (recs, a) = aligned(60.0, 5.0, 37.0, "tactical-mems-imu", 20.0, 60.0);
    assert!(matches!(a.heading_source, HeadingSource::Fit { .. }));
    within_3_sigma(&a, &truth_at(&recs, a.t));
}

/// At the North Pole the horizontal Earth rate vanishes: no gyrocompassing, the heading from
/// motion; the errors are measured relative to the Earth (no north there).
#[test]
fn at_the_north_pole_gyrocompassing_is_refused_and_motion_gives_the_heading() {
    let (recs, a) = aligned(90.0, 0.0, 37.0, "nav-grade-imu", 20.0, 60.0);
    assert!(matches!(
        a.heading_source,
        HeadingSource::Fit {
            gyrocompass_sigma_rad: Some(_),
            ..
        }
    ));
    within_3_sigma(&a, &truth_at(&recs, a.t));
}

#[test]
fn specific_force_far_from_gravity_is_an_error() {
    let sc = parse(&scenario(10.0, 5.0, 0.0, "tactical-mems-imu", 10.0, 0.0)).unwrap();
    let mut recs = simulate(&sc);
    // Accelerometers in g instead of m/s^2.
    for r in &mut recs {
        if let Record::Imu(s) = r {
            s.inc.dv_ib_b = s.inc.dv_ib_b * (1.0 / 9.806_65);
        }
    }
    let err = align(&recs, &Vector3::zeros(), &AlignSettings::default()).unwrap_err();
    assert!(matches!(err, AlignError::NotGravity(_)), "{err}");
}

/// One in-motion start of the Monte Carlo: a land vehicle (no sideslip), tactical IMU, 1 Hz
/// GNSS (1.5 m, 3 m vertical) whose antenna is 1 m from the IMU; moving from t = 0, then
/// accelerating, turning or straight; 180 s.
fn in_motion(seed: u64, kind: usize) -> String {
    let heading = (seed as f64 * 47.0) % 360.0;
    let v = 6.0 + (seed % 5) as f64;
    let (vn, ve) = (
        v * heading.to_radians().cos(),
        v * heading.to_radians().sin(),
    );
    let first = match kind {
        0 => "[[segment]]\nduration_s = 15.0\nvdot_eb_b_mps2 = [0.6, 0.0, 0.0]\n",
        1 => "[[segment]]\nduration_s = 15.0\nomega_lb_b_deg_s = [0.0, 0.0, 4.0]\n",
        _ => "[[segment]]\nduration_s = 15.0\n",
    };
    format!(
        "seed = {seed}\nduration_s = 180.0\n[initial]\nlat_deg = {}\nlon_deg = 11.0\nh_m = 150.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = {heading}\nv_n_mps = [{vn}, {ve}, 0.0]\n\
         {first}[[segment]]\nduration_s = 40.0\nomega_lb_b_deg_s = [0.0, 0.0, -2.0]\n[[segment]]\nduration_s = 125.0\n\
         [imu]\nspec = \"tactical-mems-imu\"\n\
         [[sensor]]\nname = \"gnss\"\nspec = \"gnss\"\nlever_arm_b_m = [0.6, 0.0, -0.8]\n",
        30.0 + (seed % 40) as f64
    )
}

/// The filter from `start` (at the alignment epoch) over the records after it: horizontal RMS
/// error from 60 s to the end.
fn filter_rms(
    sc: &aidnav_core::sim::scenario::Scenario,
    recs: &[Record],
    start: NavState,
    init: InitialSigmas,
) -> f64 {
    let cfg = FilterConfig::matching(sc, init);
    let mut est = Estimator::with_options(
        Filter::new(start, cfg),
        EstimatorOptions {
            gate: true,
            output_rate_hz: 1.0,
            smoother_outputs: false,
            start_exclusive: true,
        },
    );
    let (mut sum, mut n) = (0.0, 0usize);
    let mut score = |evs: Vec<Event>| {
        for e in evs {
            if let Event::Row(s) = e
                && s.nav.t >= 60.0 - 1e-9
            {
                let err = nav_error(&s.nav, &truth_at(recs, s.nav.t));
                sum += err.dp.x.powi(2) + err.dp.y.powi(2);
                n += 1;
            }
        }
    };
    for r in recs {
        score(est.feed(r).unwrap());
        est.take_final().for_each(drop);
    }
    score(est.finish().unwrap());
    (sum / n as f64).sqrt()
}

/// 50 in-motion starts (accelerating, turning, straight): the alignment's claimed sigmas are
/// honest (RMS of error / sigma in [0.7, 1.3] for position, velocity, level and heading), the
/// heading sigma of a vehicle without sideslip below 2 deg, and the filter started from the
/// alignment is within 10 % of the one started from the truth (horizontal RMS from 60 s).
#[test]
fn in_motion_alignment_monte_carlo_is_honest() {
    let runs = 50;
    let mut s = settings("tactical-mems-imu");
    // The simulated vehicle has no sideslip: its lateral and vertical velocity in body axes
    // are zero; 1 cm/s states that as the vehicle figure.
    s.nhc_sigma_mps = Some(0.01);
    let (mut sp, mut sv, mut sl, mut sh) = (0.0, 0.0, 0.0, 0.0);
    let (mut rms_aligned, mut rms_truth) = (0.0, 0.0);
    let mut worst_heading_sigma: f64 = 0.0;
    for i in 0..runs {
        let seed = 500 + i as u64;
        let sc = parse(&in_motion(seed, i % 3)).unwrap();
        let recs = simulate(&sc);
        let a = align(&recs, &sc.sensors[0].info.lever_arm_b, &s)
            .unwrap_or_else(|e| panic!("run {i}: {e}"));
        let truth = truth_at(&recs, a.t);
        let (p, v, l, h) = normalised_errors(&a, &truth);
        sp += p.iter().map(|x| x * x).sum::<f64>();
        sv += v.iter().map(|x| x * x).sum::<f64>();
        sl += l.iter().map(|x| x * x).sum::<f64>();
        sh += h * h;
        worst_heading_sigma = worst_heading_sigma.max(a.heading_sigma_rad.to_degrees());
        let init = InitialSigmas {
            horizontal_m: a.pos_sigma_m[0].max(a.pos_sigma_m[1]),
            vertical_m: a.pos_sigma_m[2],
            velocity_mps: a.vel_sigma_mps.iter().copied().fold(0.0, f64::max),
            level_rad: a.level_sigma_rad,
            heading_rad: a.heading_sigma_rad,
        };
        let ra = filter_rms(&sc, &recs, a.nav, init);
        let rt = filter_rms(&sc, &recs, truth, init);
        if i < 6 {
            println!(
                "run {i} (kind {}): {}; filter RMS {ra:.3} m, from the truth {rt:.3} m",
                i % 3,
                a.describe()
            );
        }
        rms_aligned += ra / runs as f64;
        rms_truth += rt / runs as f64;
    }
    let r = |sum: f64, k: usize| (sum / (runs * k) as f64).sqrt();
    let (rp, rv, rl, rh) = (r(sp, 3), r(sv, 3), r(sl, 2), r(sh, 1));
    println!(
        "{runs} in-motion starts: RMS of error/sigma: position {rp:.3}, velocity {rv:.3}, level {rl:.3}, heading {rh:.3}; largest heading sigma {worst_heading_sigma:.3} deg; mean filter horizontal RMS from 60 s: {rms_aligned:.3} m from the alignment, {rms_truth:.3} m from the truth (ratio {:.3})",
        rms_aligned / rms_truth
    );
    for (name, x) in [
        ("position", rp),
        ("velocity", rv),
        ("level", rl),
        ("heading", rh),
    ] {
        assert!(
            (0.7..=1.3).contains(&x),
            "{name}: RMS of error/sigma {x:.3}"
        );
    }
    assert!(worst_heading_sigma < 2.0);
    assert!((rms_aligned / rms_truth - 1.0).abs() <= 0.1);
}
