//! Strapdown against exact analytic IMU increments, one hour at 100 Hz.
//!
//! The motions (`aidnav_core::analytic`, where each derivation is written out) have constant
//! angular rate and specific force in B, so the increments are exactly `omega_ib_b dt` and
//! `f_ib_b dt` and the truth is closed-form. Here the derived rates are also checked against
//! first principles before the run.
//!
//! The vertical channel runs free (no height aiding, no damping loop): with exact
//! increments the only vertical error source is the integration itself, and the test bounds
//! its growth through the channel's instability (time constant ~570 s) over the hour.

use aidnav_core::analytic::{AnalyticMotion, NavErrors};
use aidnav_core::earth::{OMEGA_IE, normal_gravity};
use aidnav_core::rotation::Euler;
use aidnav_core::strapdown::{NavState, Strapdown};

const DT: f64 = 0.01;
const STEPS: usize = 360_000; // 1 h at 100 Hz

fn run(m: &AnalyticMotion) -> (NavState, NavErrors) {
    let mut sd = Strapdown::new(m.initial);
    let inc = m.increment(DT);
    for _ in 0..STEPS {
        sd.step(&inc).unwrap();
    }
    let end = *sd.state();
    assert!((end.t - 3600.0).abs() < 1e-6);
    (end, m.errors(&end))
}

/// The bars are an f64 rounding budget, not today's output: 360 000 steps, each rounding a
/// position of 6.4e6 m to about 1.1e-16 relative, accumulate at worst linearly to
/// 360 000 * 1.1e-16 * 6.4e6 m = 2.5e-4 m horizontally; the vertical channel is unstable
/// (time constant sqrt(R / 2g) = 570 s) and grows what it is given, so it gets 1e-3 m; the
/// attitude, a unit quaternion or DCM rounded to 1.1e-16 per step, 360 000 * 1.1e-16 = 4e-11
/// rad. Measured (printed): horizontal 6.6e-6 to 3.6e-5 m, vertical 1.8e-7 to 2.5e-4 m,
/// attitude 1.7e-12 to 6.4e-12 rad. A wrong term of the navigation equations (a missing
/// transport rate or Coriolis term, a gravity error of 1e-6 g) gives metres in an hour.
fn check(e: &NavErrors, what: &str) {
    println!(
        "{what}: horizontal {:.3e} m, vertical {:.3e} m, attitude {:.3e} rad",
        e.horizontal_m, e.vertical_m, e.attitude_rad
    );
    assert!(
        e.horizontal_m < 2.5e-4,
        "{what}: horizontal {} m",
        e.horizontal_m
    );
    assert!(e.vertical_m < 1e-3, "{what}: vertical {} m", e.vertical_m);
    assert!(
        e.attitude_rad < 4e-11,
        "{what}: attitude {} rad",
        e.attitude_rad
    );
}

fn stationary(lat_deg: f64, lon_deg: f64, h: f64, euler: Euler, wander: f64) -> AnalyticMotion {
    let m =
        AnalyticMotion::stationary(lat_deg.to_radians(), lon_deg.to_radians(), h, euler, wander)
            .unwrap();
    // First principles: a body at rest turns at the Earth rate and feels normal gravity.
    assert!((m.omega_ib_b.norm() - OMEGA_IE).abs() < 1e-18);
    let gamma = normal_gravity(lat_deg.to_radians().sin(), h);
    assert!((m.f_ib_b.norm() - gamma).abs() < 1e-12);
    m
}

#[test]
fn stationary_at_the_equator() {
    let m = stationary(0.0, 10.0, 0.0, Euler::from_deg(2.0, -3.0, 30.0), 0.0);
    check(&run(&m).1, "stationary 0 deg");
}

#[test]
fn stationary_at_45_north() {
    let m = stationary(45.0, -170.0, 100.0, Euler::from_deg(10.0, 5.0, 120.0), 0.7);
    check(&run(&m).1, "stationary 45 N");
}

#[test]
fn stationary_exactly_at_the_north_pole() {
    // Latitude exactly 90 deg: north, east and longitude do not exist here, and a
    // latitude/longitude mechanization divides by cos(lat) = 0. The wander frame does not care.
    let m = stationary(90.0, 0.0, 0.0, Euler::from_deg(-5.0, 8.0, 200.0), 0.4);
    check(&run(&m).1, "stationary North Pole");
}

#[test]
fn moving_east_along_the_equator() {
    let v = 200.0;
    let lon0 = 179.5f64.to_radians(); // crosses the date line after 0.6 h
    let m = AnalyticMotion::east_along_equator(lon0, v, Euler::from_deg(3.0, -2.0, 80.0), 0.25)
        .unwrap();
    // First principles: the body turns at Omega + v/a about north (a = 6378137 m).
    assert!((m.omega_ib_b.norm() - (OMEGA_IE + v / 6_378_137.0)).abs() < 1e-18);
    let (end, e) = run(&m);
    check(&e, "east along the equator");
    // Across the date line: 720 km east of 179.5 E is about -174.03 deg.
    let (_, lon) = end.position().lat_lon();
    assert!(
        (lon.to_degrees() + 174.033).abs() < 0.01,
        "{}",
        lon.to_degrees()
    );
    let v_n = end.v_eb_n();
    assert!((v_n.get(1) - v).abs() < 1e-4 && v_n.get(0).abs() < 1e-4 && v_n.get(2).abs() < 1e-4);
}
