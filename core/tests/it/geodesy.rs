//! Property tests of the position conversions: lat/lon/h -> ECEF -> n-vector/h -> lat/lon/h,
//! everywhere including the poles, the date line, and heights from -11 km to +40 000 km.

use aidnav_core::Vec3;
use aidnav_core::earth::Ellipsoid;
use aidnav_core::frames::E;
use aidnav_core::nvector::{
    Position, PositionError, c_el_from_n_and_wander, c_en_from_n, ecef_to_n_and_h,
    great_circle_angle, n_and_h_to_ecef, n_from_c_el, wander_from_c_el,
};
use aidnav_core::rotation::orthonormality_error;
use proptest::prelude::*;

/// Round-trip tolerance [m]: 1e-9 m, or where the ECEF coordinates themselves cannot hold
/// 1e-9 m (their f64 spacing is 2^-52 |p|, 1.4e-9 m at 6400 km from the centre and 1e-8 m at
/// 46 000 km), four units of that spacing. The round trip cannot be better than the ECEF
/// vector it passes through.
fn tolerance(p_norm: f64) -> f64 {
    1e-9_f64.max(4.0 * f64::EPSILON * p_norm)
}

fn latitude_deg() -> impl Strategy<Value = f64> {
    prop_oneof![
        -90.0..90.0f64,
        89.999..90.0f64,
        -90.0..-89.999f64,
        Just(90.0),
        Just(-90.0),
        Just(0.0),
    ]
}

fn longitude_deg() -> impl Strategy<Value = f64> {
    prop_oneof![
        -180.0..180.0f64,
        179.9999..180.0f64,
        -180.0..-179.9999f64,
        Just(180.0),
        Just(-180.0),
    ]
}

fn height_m() -> impl Strategy<Value = f64> {
    prop_oneof![
        -11_000.0..10_000.0f64,
        10_000.0..40_000_000.0f64,
        Just(-11_000.0),
        Just(0.0),
        Just(40_000_000.0),
    ]
}

/// Errors of a round trip [m]: (horizontal from the n-vectors, horizontal from the printed
/// lat/lon, vertical).
fn round_trip(lat_deg: f64, lon_deg: f64, h: f64) -> (f64, f64, f64, f64) {
    let pos = Position::from_lat_lon(lat_deg.to_radians(), lon_deg.to_radians(), h).unwrap();
    let p = pos.ecef();
    let back = Position::from_ecef(&p).unwrap();
    let r = p.norm();
    let horiz = great_circle_angle(&pos.n_eb_e, &back.n_eb_e) * r;
    let (lat2, lon2) = back.lat_lon();
    let dlat = (lat2 - lat_deg.to_radians()).abs() * r;
    let mut dlon = (lon2 - lon_deg.to_radians()).abs();
    if dlon > std::f64::consts::PI {
        dlon = 2.0 * std::f64::consts::PI - dlon; // across the date line
    }
    let dlon_m = dlon * r * lat_deg.to_radians().cos().abs();
    (horiz, dlat.max(dlon_m), (back.h - h).abs(), r)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn lat_lon_h_round_trip(lat in latitude_deg(), lon in longitude_deg(), h in height_m()) {
        let (horiz, latlon, vert, r) = round_trip(lat, lon, h);
        let tol = tolerance(r);
        prop_assert!(horiz < tol, "horizontal {horiz:e} m > {tol:e} at {lat} {lon} {h}");
        prop_assert!(latlon < tol, "lat/lon {latlon:e} m > {tol:e} at {lat} {lon} {h}");
        prop_assert!(vert < tol, "vertical {vert:e} m > {tol:e} at {lat} {lon} {h}");
    }

    #[test]
    fn local_frames_are_orthonormal(lat in latitude_deg(), lon in longitude_deg(), wander in -3.2..3.2f64) {
        let pos = Position::from_lat_lon(lat.to_radians(), lon.to_radians(), 0.0).unwrap();
        let c_en = c_en_from_n(&pos.n_eb_e);
        prop_assert!(orthonormality_error(c_en.matrix()) < 1e-12);
        prop_assert!((c_en.matrix().determinant() - 1.0).abs() < 1e-12);
        let c_el = c_el_from_n_and_wander(&pos.n_eb_e, wander);
        prop_assert!(orthonormality_error(c_el.matrix()) < 1e-12);
        // c_el gives back the n-vector, and (away from the poles, where it is a convention)
        // the wander angle.
        prop_assert!((n_from_c_el(&c_el) - pos.n_eb_e).norm() < 1e-15);
        if lat.abs() < 89.9 {
            let dw = (wander_from_c_el(&c_el) - wander).rem_euclid(2.0 * std::f64::consts::PI);
            prop_assert!(dw.min(2.0 * std::f64::consts::PI - dw) < 1e-12);
        }
    }

    #[test]
    fn n_vector_round_trip_is_exact(x in -1.0..1.0f64, y in -1.0..1.0f64, z in -1.0..1.0f64, h in height_m()) {
        prop_assume!(x * x + y * y + z * z > 1e-6);
        let pos = Position::from_n(nalgebra::Vector3::new(x, y, z), h).unwrap();
        let back = Position::from_ecef(&pos.ecef()).unwrap();
        prop_assert!((back.n_eb_e - pos.n_eb_e).norm() * (6.4e6 + h) < tolerance(6.4e6 + h.abs()));
    }
}

#[test]
fn poles_and_date_line_exactly() {
    for (lat, lon) in [
        (90.0, 0.0),
        (-90.0, 0.0),
        (90.0, 123.0),
        (0.0, 180.0),
        (0.0, -180.0),
        (45.0, 180.0),
    ] {
        for h in [-11_000.0, 0.0, 1.0, 10_000.0, 36_000_000.0] {
            let (horiz, latlon, vert, r) = round_trip(lat, lon, h);
            assert!(
                horiz.max(latlon).max(vert) < tolerance(r),
                "{lat} {lon} {h}: {horiz:e} {latlon:e} {vert:e}"
            );
        }
    }
    // At the North Pole the n-vector is exactly z.
    let p = Vec3::<E>::new(0.0, 0.0, Ellipsoid::WGS84.b() + 100.0);
    let pos = ecef_to_n_and_h(&p, &Ellipsoid::WGS84).unwrap();
    assert_eq!(pos.n_eb_e, Vec3::new(0.0, 0.0, 1.0));
    assert!((pos.h - 100.0).abs() < 1e-9);
}

#[test]
fn bad_positions_are_typed_errors() {
    let wgs = Ellipsoid::WGS84;
    assert_eq!(
        ecef_to_n_and_h(&Vec3::new(f64::NAN, 0.0, 0.0), &wgs),
        Err(PositionError::NotFinite)
    );
    assert_eq!(
        ecef_to_n_and_h(&Vec3::new(0.0, 0.0, 0.0), &wgs),
        Err(PositionError::NearEarthCentre)
    );
    assert!(matches!(
        ecef_to_n_and_h(&Vec3::new(1e9, 0.0, 0.0), &wgs),
        Err(PositionError::HeightOutOfRange { .. })
    ));
    assert!(matches!(
        Position::from_lat_lon(0.0, 0.0, -200_000.0),
        Err(PositionError::HeightOutOfRange { .. })
    ));
    assert_eq!(
        Position::from_n(nalgebra::Vector3::zeros(), 0.0),
        Err(PositionError::ZeroNVector)
    );
    // A point 1000 km below the surface is still converted (below the supported height range
    // it is an error, not a wrong answer).
    let deep = n_and_h_to_ecef(&Vec3::new(1.0, 0.0, 0.0), -1_000_000.0, &wgs);
    assert!(matches!(
        ecef_to_n_and_h(&deep, &wgs),
        Err(PositionError::HeightOutOfRange { .. })
    ));
}

/// The transport rate of the wander-azimuth frame against the textbook north-east-down formula,
/// written here with its own WGS-84 radii (Titterton & Weston, eq. 3.48 and 3.83):
/// `omega_en_n = (v_E / (R_E + h), -v_N / (R_N + h), -v_E tan(lat) / (R_E + h))`. L is N turned
/// by the wander angle about the down axis (`c_el = c_en Rz(wander)`), so the horizontal
/// components of `omega_el_l` are those of `Rz(wander)^T omega_en_n`, and its vertical one is
/// zero (that is what a wander-azimuth frame is). The crate forms it without latitude, from
/// the curvature tensor; a sign, a swapped radius or a missing height fails here. Bar: 1e-12 of
/// the rate, a rounding budget of a few thousand f64 units in the last place (measured 3e-16).
#[test]
fn transport_rate_matches_the_north_east_down_formula() {
    use aidnav_core::earth::transport_rate_l;
    use aidnav_core::frames::L;
    use aidnav_core::nvector::n_from_lat_lon;
    use nalgebra::{Matrix3, Vector3};
    let a = 6_378_137.0_f64;
    let f = 1.0 / 298.257_223_563;
    let e2 = f * (2.0 - f);
    let mut worst = 0.0f64;
    let mut cases = 0;
    for lat_deg in [-89.0, -60.0, -45.0, -10.0, 0.0, 30.0, 63.0, 85.0] {
        for lon_deg in [-179.9, 0.0, 100.0] {
            for wander in [0.0, 0.7, -2.0, 3.1] {
                for h in [-5_000.0, 0.0, 12_000.0] {
                    for v_n in [
                        Vector3::new(10.0, 0.0, 0.0),
                        Vector3::new(0.0, 10.0, 0.0),
                        Vector3::new(7.0_f64, -4.0, 1.0),
                    ] {
                        let lat = f64::to_radians(lat_deg);
                        let w = (1.0 - e2 * lat.sin().powi(2)).sqrt();
                        let r_n = a * (1.0 - e2) / w.powi(3);
                        let r_e = a / w;
                        let omega_n = Vector3::new(
                            v_n.y / (r_e + h),
                            -v_n.x / (r_n + h),
                            -v_n.y * lat.tan() / (r_e + h),
                        );
                        let (s, c) = f64::sin_cos(wander);
                        let rz = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
                        let want = rz.transpose() * omega_n;
                        let n = n_from_lat_lon(lat, f64::to_radians(lon_deg));
                        let c_el = c_el_from_n_and_wander(&n, wander);
                        let v_l = Vec3::<L>::from_vector(rz.transpose() * v_n);
                        let got = transport_rate_l(&c_el, h, &v_l).into_vector();
                        let scale = 10.0 / (r_n + h);
                        let err = ((got.x - want.x).hypot(got.y - want.y)) / scale;
                        assert!(
                            err < 1e-12 && got.z == 0.0,
                            "lat {lat_deg} lon {lon_deg} wander {wander} h {h} v_n {v_n:?}: {got:?} against {want:?}"
                        );
                        worst = worst.max(err);
                        cases += 1;
                    }
                }
            }
        }
    }
    println!("transport rate: {cases} cases, worst relative difference {worst:.1e}");
}
