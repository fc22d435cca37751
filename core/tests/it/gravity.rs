//! Normal gravity at latitudes 0, 45, 90 deg and heights 0, 10 km against WGS-84 values
//! computed independently here: Somigliana's formula in its other form,
//! `gamma = (a gamma_e cos^2 lat + b gamma_p sin^2 lat) / sqrt(a^2 cos^2 lat + b^2 sin^2 lat)`,
//! with the published WGS-84 polar gravity gamma_p = 9.8321849378 m/s^2 and the published
//! m = 0.00344978650684 (NIMA TR8350.2 Table 3.4), then the TR8350.2 height series eq. 4-3.

use aidnav_core::earth::{gravity_e, gravity_l, normal_gravity};
use aidnav_core::nvector::{Position, c_el_from_n_and_wander};

const A: f64 = 6_378_137.0;
const B: f64 = 6_356_752.314_2;
const F: f64 = 1.0 / 298.257_223_563;
const GAMMA_E: f64 = 9.780_325_335_9;
const GAMMA_P: f64 = 9.832_184_937_8;
const M: f64 = 0.003_449_786_506_84;

fn independent(lat_deg: f64, h: f64) -> f64 {
    let (s, c) = lat_deg.to_radians().sin_cos();
    let g0 = (A * GAMMA_E * c * c + B * GAMMA_P * s * s) / (A * A * c * c + B * B * s * s).sqrt();
    g0 * (1.0 - 2.0 / A * (1.0 + F + M - 2.0 * F * s * s) * h + 3.0 / (A * A) * h * h)
}

#[test]
fn normal_gravity_matches_independent_wgs84() {
    for lat in [0.0f64, 45.0, 90.0] {
        for h in [0.0, 10_000.0] {
            let got = normal_gravity(lat.to_radians().sin(), h);
            let want = independent(lat, h);
            assert!(
                (got - want).abs() < 1e-9,
                "lat {lat} h {h}: {got} vs {want}"
            );
        }
    }
    // Published end points: equatorial and polar normal gravity.
    assert!((normal_gravity(0.0, 0.0) - GAMMA_E).abs() < 1e-12);
    assert!((normal_gravity(1.0, 0.0) - GAMMA_P).abs() < 1e-9);
    // Free-air gradient near the surface is about -3.086e-6 s^-2.
    let grad = (normal_gravity(0.5, 10.0) - normal_gravity(0.5, 0.0)) / 10.0;
    assert!((grad + 3.086e-6).abs() < 0.01e-6, "{grad}");
}

#[test]
fn gravity_points_down_along_the_normal_at_the_pole() {
    let pos = Position::from_lat_lon(90f64.to_radians(), 0.0, 0.0).unwrap();
    let g_e = gravity_e(&pos.n_eb_e, 0.0);
    assert!((g_e.get(2) + GAMMA_P).abs() < 1e-9);
    let c_el = c_el_from_n_and_wander(&pos.n_eb_e, 1.0);
    let g_l = gravity_l(&c_el, 0.0);
    assert!((g_l.get(2) - GAMMA_P).abs() < 1e-9 && g_l.get(0) == 0.0 && g_l.get(1) == 0.0);
}
