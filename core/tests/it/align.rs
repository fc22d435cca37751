//! Alignment from data: simulated rests and motions whose exact attitude the simulator knows.
//! Each case checks the source the alignment chose and that its error lies within 3 sigma of
//! what it claims (and, where it matters, below an absolute bound).

use crate::simulator::{parse, simulate};
use aidnav_core::align::{AlignError, AlignSettings, HeadingSource, LevelSource, align};
use aidnav_core::dataset::records::Record;
use aidnav_core::nvector::{c_en_from_n, n_from_lat_lon};
use aidnav_core::rotation::Euler;
use aidnav_core::sim::sensors::wrap_pi;
use nalgebra::Matrix3;

/// A scenario at `lat` with a rest of `rest_s`, then (if `move_s > 0`) a forward acceleration
/// to 2 m/s and a 6 deg/s turn, on the given IMU, with 1 Hz GNSS fixes.
fn scenario(lat: f64, lon: f64, heading: f64, imu: &str, rest_s: f64, move_s: f64) -> String {
    let mut s = format!(
        r#"
seed = 7
duration_s = {dur}
[initial]
lat_deg = {lat}
lon_deg = {lon}
h_m = 20.0
roll_deg = 1.5
pitch_deg = -2.5
heading_deg = {heading}
v_n_mps = [0.0, 0.0, 0.0]
[imu]
spec = "{imu}"
[[sensor]]
name = "gnss"
spec = "gnss"
[[segment]]
duration_s = {rest_s}
"#,
        dur = rest_s + move_s,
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

/// The records and the true roll, pitch, heading at the start.
fn run(text: &str) -> (Vec<Record>, [f64; 3]) {
    let (recs, e, _) = run_eb(text);
    (recs, e)
}

/// Also the true attitude relative to the Earth at the start.
fn run_eb(text: &str) -> (Vec<Record>, [f64; 3], Matrix3<f64>) {
    let sc = parse(text).unwrap();
    let recs = simulate(&sc);
    let first = recs
        .iter()
        .find_map(|r| match r {
            Record::Truth(t) => Some(t.nav_state()),
            _ => None,
        })
        .unwrap();
    let e = first.euler_nb();
    (recs, [e.roll, e.pitch, e.yaw], *first.c_eb().matrix())
}

/// Angle between the alignment's attitude relative to the Earth (its heading is relative to
/// north at its own start position) and the true one: free of the north singularity at a pole.
fn attitude_error(a: &aidnav_core::align::Alignment, c_eb: &Matrix3<f64>) -> f64 {
    let n = n_from_lat_lon(a.llh[0], a.llh[1]);
    let c_nb = Euler {
        roll: a.roll,
        pitch: a.pitch,
        yaw: a.heading,
    }
    .to_dcm();
    let mine = c_en_from_n(&n).matrix() * c_nb;
    aidnav_core::rotation::log_so3(&(mine.transpose() * c_eb)).norm()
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

fn check_level(a: &aidnav_core::align::Alignment, truth: [f64; 3]) {
    for (got, want, what) in [(a.roll, truth[0], "roll"), (a.pitch, truth[1], "pitch")] {
        let e = wrap_pi(got - want).abs();
        assert!(
            e <= 3.0 * a.level_sigma_rad,
            "{what} error {:.4} deg vs sigma {:.4} deg",
            e.to_degrees(),
            a.level_sigma_rad.to_degrees()
        );
    }
}

#[test]
fn navigation_grade_imu_gyrocompasses_at_60_deg_north() {
    let (recs, truth) = run(&scenario(60.0, 179.9, 37.0, "nav-grade-imu", 300.0, 0.0));
    let a = align(&recs, &settings("nav-grade-imu")).unwrap_or_else(|e| panic!("{e}"));
    println!("nav grade, 60 N: {}", a.describe());
    assert!(matches!(a.level, LevelSource::Rest { duration_s } if duration_s > 299.0));
    assert!(matches!(
        a.heading_source,
        HeadingSource::Gyrocompass { .. }
    ));
    check_level(&a, truth);
    let e = wrap_pi(a.heading - truth[2]).abs();
    assert!(
        e <= 3.0 * a.heading_sigma_rad,
        "heading error {e} vs {}",
        a.heading_sigma_rad
    );
    assert!(a.heading_sigma_rad < 0.1_f64.to_radians());
    assert!(
        e < 0.2_f64.to_radians(),
        "heading error {} deg",
        e.to_degrees()
    );
}

#[test]
fn tactical_imu_at_rest_cannot_gyrocompass_and_says_so() {
    let (recs, _) = run(&scenario(45.0, 10.0, 120.0, "tactical-mems-imu", 60.0, 0.0));
    let err = align(&recs, &settings("tactical-mems-imu")).unwrap_err();
    let AlignError::NoHeading(why) = &err else {
        panic!("{err}")
    };
    assert!(why.contains("gyrocompassing over the rest gives"), "{err}");
}

#[test]
fn tactical_imu_takes_the_heading_from_motion_after_a_rest() {
    let (recs, truth) = run(&scenario(
        45.0,
        10.0,
        120.0,
        "tactical-mems-imu",
        60.0,
        30.0,
    ));
    let a = align(&recs, &settings("tactical-mems-imu")).unwrap_or_else(|e| panic!("{e}"));
    println!("tactical, rest then motion: {}", a.describe());
    assert!(matches!(a.level, LevelSource::Rest { .. }));
    let HeadingSource::Motion {
        gyrocompass_sigma_rad: Some(gs),
        turned_rad,
        ..
    } = a.heading_source
    else {
        panic!("{:?}", a.heading_source)
    };
    assert!(gs > 5.0_f64.to_radians());
    // The course is taken while turning: the turn carried back with the gyros matters.
    assert!(turned_rad.abs() > 1.0_f64.to_radians(), "{turned_rad}");
    check_level(&a, truth);
    let e = wrap_pi(a.heading - truth[2]).abs();
    assert!(e <= 3.0 * a.heading_sigma_rad);
    // No sideslip in the simulation: the course is the heading up to the fixes' noise (1.5 m
    // over 30 m, all the fixes fitted: about 2 deg).
    assert!(
        e < 5.0_f64.to_radians(),
        "heading error {} deg",
        e.to_degrees()
    );
}

#[test]
fn at_the_north_pole_gyrocompassing_is_refused_and_motion_gives_the_heading() {
    let (recs, truth, c_eb) = run_eb(&scenario(90.0, 179.9, 10.0, "nav-grade-imu", 30.0, 30.0));
    let a = align(&recs, &settings("nav-grade-imu")).unwrap_or_else(|e| panic!("{e}"));
    println!("nav grade, North Pole: {}", a.describe());
    assert!(matches!(
        a.heading_source,
        HeadingSource::Motion {
            gyrocompass_sigma_rad: Some(_),
            ..
        }
    ));
    check_level(&a, truth);
    // The start fix is metres from the pole, so its north differs from the truth's (longitude
    // 0 convention at the pole): compare the attitudes relative to the Earth.
    let e = attitude_error(&a, &c_eb);
    println!("attitude error at the pole {:.2} deg", e.to_degrees());
    assert!(
        e < 5.0_f64.to_radians(),
        "attitude error {} deg",
        e.to_degrees()
    );
}

#[test]
fn no_rest_levels_on_the_first_second_and_takes_the_course() {
    // Moving from the start: 1 m/s north-east, no turn.
    let text = scenario(-33.0, -70.0, 45.0, "tactical-mems-imu", 60.0, 0.0).replace(
        "v_n_mps = [0.0, 0.0, 0.0]",
        "v_n_mps = [0.7071, 0.7071, 0.0]",
    );
    let (recs, truth) = run(&text);
    let a = align(&recs, &settings("tactical-mems-imu")).unwrap_or_else(|e| panic!("{e}"));
    println!("tactical, moving: {}", a.describe());
    // Steady motion looks like a rest to the IMU; the fixes show the motion.
    assert!(matches!(a.level, LevelSource::SteadyMotion { duration_s } if duration_s > 50.0));
    assert!(matches!(
        a.heading_source,
        HeadingSource::Motion {
            gyrocompass_sigma_rad: None,
            ..
        }
    ));
    check_level(&a, truth);
    let e = wrap_pi(a.heading - truth[2]).abs();
    assert!(
        e < 5.0_f64.to_radians(),
        "heading error {} deg",
        e.to_degrees()
    );
    // The velocity from the fixes (1.5 m sigma over about a second).
    for (got, want) in a.vel[..2].iter().zip([std::f64::consts::FRAC_1_SQRT_2; 2]) {
        assert!((got - want).abs() < 3.0, "velocity {:?}", a.vel);
    }
}

#[test]
fn specific_force_far_from_gravity_is_an_error() {
    let (mut recs, _) = run(&scenario(45.0, 179.9, 0.0, "nav-grade-imu", 10.0, 0.0));
    for r in &mut recs {
        if let Record::Imu(i) = r {
            // As if the accelerometers were given in g instead of m/s^2.
            i.inc.dv_ib_b =
                aidnav_core::frames::Vec3::from_vector(i.inc.dv_ib_b.vector() / 9.806_65);
        }
    }
    let err = align(&recs, &AlignSettings::default()).unwrap_err();
    assert!(matches!(err, AlignError::NotGravity(_)), "{err}");
}
