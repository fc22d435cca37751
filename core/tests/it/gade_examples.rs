//! Gade's n-vector Examples 1-10 (FFI n-vector page, "10 examples") as golden tests.
//! Expected values are the published ones (the page prints them to 8 decimals or to the
//! precision quoted in each test); tolerances are half a unit of the last printed digit or
//! tighter.

use aidnav_core::earth::Ellipsoid;
use aidnav_core::frames::{B, E, N, Rot, Vec3};
use aidnav_core::nvector::{
    add_delta_e, c_en_from_n, cross_track_angle, delta_e, delta_n, destination_on_sphere,
    ecef_to_n_and_h, great_circle_angle, great_circle_intersection, lat_lon_from_n,
    n_and_h_to_ecef, n_from_lat_lon,
};
use aidnav_core::rotation::Euler;

fn n_deg(lat: f64, lon: f64) -> Vec3<E> {
    n_from_lat_lon(lat.to_radians(), lon.to_radians())
}

fn unit(x: f64, y: f64, z: f64) -> Vec3<E> {
    let v = Vec3::<E>::new(x, y, z);
    v * (1.0 / v.norm())
}

fn lat_lon_deg(n: &Vec3<E>) -> (f64, f64) {
    let (lat, lon) = lat_lon_from_n(n);
    (lat.to_degrees(), lon.to_degrees())
}

fn close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got:.15}, want {want:.15} (tol {tol:e})"
    );
}

const R_EARTH: f64 = 6371e3;

#[test]
fn example_1_a_and_b_to_delta() {
    // A: lat 1, lon 2, depth 3 m; B: lat 4, lon 5, depth 6 m; WGS-84.
    let n_ea_e = n_deg(1.0, 2.0);
    let n_eb_e = n_deg(4.0, 5.0);
    let p_ab_e = delta_e(&n_ea_e, -3.0, &n_eb_e, -6.0, &Ellipsoid::WGS84);
    let c_en: Rot<E, N> = c_en_from_n(&n_ea_e);
    let p_ab_n: Vec3<N> = c_en.transpose() * p_ab_e;
    // Published: delta north, east, down = 331730.23, 332997.87, 17404.27 m.
    close(p_ab_n.get(0), 331_730.23, 0.005, "north");
    close(p_ab_n.get(1), 332_997.87, 0.005, "east");
    close(p_ab_n.get(2), 17_404.27, 0.005, "down");
    // The library's own delta in N is the same computation.
    let d = delta_n(&n_ea_e, -3.0, &n_eb_e, -6.0, &Ellipsoid::WGS84);
    assert!((d.into_vector() - p_ab_n.into_vector()).norm() < 1e-9);
    let azimuth = p_ab_n.get(1).atan2(p_ab_n.get(0)).to_degrees();
    close(azimuth, 45.11, 0.005, "azimuth [deg]");
    let distance = p_ab_n.norm();
    close(distance, 470_356.72, 0.005, "distance");
    let elevation = (p_ab_n.get(2) / distance).asin().to_degrees();
    close(elevation, 2.12, 0.005, "elevation [deg]");
}

#[test]
fn example_2_b_and_delta_to_c() {
    // B: n-vector unit([1, 2, 3]), height 400 m; attitude yaw 10, pitch 20, roll 30 deg;
    // delta to C in B: [3000, 2000, 100] m; WGS-72.
    let n_eb_e = unit(1.0, 2.0, 3.0);
    let c_nb: Rot<N, B> = Rot::from_matrix_unchecked(Euler::from_deg(30.0, 20.0, 10.0).to_dcm());
    let c_eb = c_en_from_n(&n_eb_e) * c_nb;
    let p_bc_e = c_eb * Vec3::<B>::new(3000.0, 2000.0, 100.0);
    let c = add_delta_e(&n_eb_e, 400.0, &p_bc_e, &Ellipsoid::WGS72).unwrap();
    let (lat, lon) = lat_lon_deg(&c.n_eb_e);
    // Published: lat, long = 53.32637826, 63.46812344 deg, height = 406.00719607 m.
    close(lat, 53.326_378_264_331_07, 5e-12, "lat");
    close(lon, 63.468_123_435_147_46, 5e-12, "lon");
    close(c.h, 406.007_196_070_009_8, 5e-9, "height");
}

#[test]
fn example_3_ecef_to_geodetic() {
    let p = Vec3::<E>::new(0.71, -0.72, 0.1) * 6371e3;
    let pos = ecef_to_n_and_h(&p, &Ellipsoid::WGS84).unwrap();
    let (lat, lon) = lat_lon_deg(&pos.n_eb_e);
    // Published: lat, long = 5.68507573, -45.40066326 deg, height = 95772.10761822 m.
    close(lat, 5.685_075_734_513_181, 5e-13, "lat");
    close(lon, -45.400_663_255_792_15, 5e-13, "lon");
    close(pos.h, 95_772.107_618_218_01, 5e-9, "height");
}

#[test]
fn example_4_geodetic_to_ecef() {
    let p = n_and_h_to_ecef(&n_deg(1.0, 2.0), 3.0, &Ellipsoid::WGS84);
    // Published: p_EB_E = [6373290.27721828, 222560.20067474, 110568.82718179] m.
    close(p.get(0), 6_373_290.277_218_279, 5e-9, "x");
    close(p.get(1), 222_560.200_674_736_5, 5e-9, "y");
    close(p.get(2), 110_568.827_181_785_9, 5e-9, "z");
}

#[test]
fn example_5_surface_distance() {
    let cases = [
        // (A, B, great-circle km, Euclidean km)
        (
            unit(1.0, 0.0, -2.0),
            unit(-1.0, -2.0, 0.0),
            11_290.394_711_365_48,
            9_869.910_759_474_98,
        ),
        (
            n_deg(88.0, 0.0),
            n_deg(89.0, -170.0),
            332.456_444_105_344_8,
            332.418_724_856_809_7,
        ),
    ];
    for (a, b, s_km, d_km) in cases {
        close(
            great_circle_angle(&a, &b) * R_EARTH / 1000.0,
            s_km,
            1e-9,
            "great circle",
        );
        close((b - a).norm() * R_EARTH / 1000.0, d_km, 1e-9, "euclidean");
    }
}

#[test]
fn example_6_interpolated_position() {
    let cases = [
        (
            unit(1.0, 0.0, -2.0),
            unit(-1.0, -2.0, 0.0),
            -33.328_757_797_490_2,
            -99.462_322_208_025_63,
        ),
        (
            n_deg(89.9, -150.0),
            n_deg(89.9, 150.0),
            89.912_821_999_884_46,
            173.413_224_446_370_5,
        ),
    ];
    let (t0, t1, ti) = (10.0, 20.0, 16.0);
    for (n0, n1, lat_want, lon_want) in cases {
        let n = n0 + (n1 - n0) * ((ti - t0) / (t1 - t0));
        let n = n * (1.0 / n.norm());
        let (lat, lon) = lat_lon_deg(&n);
        close(lat, lat_want, 1e-11, "lat");
        close(lon, lon_want, 1e-11, "lon");
    }
}

#[test]
fn example_7_mean_position() {
    let cases = [
        (
            [
                unit(1.0, 0.0, -2.0),
                unit(-1.0, -2.0, 0.0),
                unit(0.0, -2.0, 3.0),
            ],
            [0.0, -0.999_074_872_880_371_4, -0.043_004_632_065_275_86],
        ),
        (
            [n_deg(90.0, 0.0), n_deg(60.0, 10.0), n_deg(50.0, -20.0)],
            [
                0.384_117_170_292_6,
                -0.046_602_405_485_689_45,
                0.922_107_485_757_139_5,
            ],
        ),
    ];
    for (ns, want) in cases {
        let m = ns[0] + ns[1] + ns[2];
        let m = m * (1.0 / m.norm());
        for (i, w) in want.iter().enumerate() {
            close(m.get(i), *w, 1e-13, "n_EM_E");
        }
    }
}

#[test]
fn example_8_a_and_azimuth_distance_to_b() {
    let cases = [
        (
            unit(1.0, 0.0, -2.0),
            -63.443_399_516_512_96,
            -0.006_879_863_905_895_194,
        ),
        (
            n_deg(80.0, -90.0),
            79.991_548_673_394_45,
            -90.017_698_372_913_97,
        ),
    ];
    for (a, lat_want, lon_want) in cases {
        let b = destination_on_sphere(&a, 200f64.to_radians(), 1000.0 / R_EARTH).unwrap();
        let (lat, lon) = lat_lon_deg(&b);
        close(lat, lat_want, 1e-12, "lat");
        close(lon, lon_want, 1e-12, "lon");
    }
}

#[test]
fn example_9_intersection_of_two_paths() {
    let cases = [
        (
            [
                unit(0.0, 0.0, 1.0),
                unit(-1.0, 0.0, 1.0),
                unit(-2.0, -2.0, 4.0),
                unit(-2.0, 2.0, 2.0),
            ],
            56.3099,
        ),
        (
            [
                n_deg(50.0, 180.0),
                n_deg(90.0, 180.0),
                n_deg(60.0, 160.0),
                n_deg(80.0, -140.0),
            ],
            74.1634,
        ),
    ];
    for ([a1, a2, b1, b2], lat_want) in cases {
        let c = great_circle_intersection(&a1, &a2, &b1, &b2).unwrap();
        let (lat, lon) = lat_lon_deg(&c);
        // Published to 4 decimals; longitude 180 (equal to -180 across the date line).
        close(lat, lat_want, 5e-5, "lat");
        close(lon.abs(), 180.0, 5e-5, "|lon|");
    }
}

#[test]
fn example_10_cross_track_distance() {
    let cases = [
        (
            [
                unit(1.0, 0.0, -2.0),
                unit(-1.0, -2.0, 0.0),
                unit(0.0, -2.0, 3.0),
            ],
            3_834_155.561_819_959,
            3_606_868.492_267_61,
        ),
        (
            [n_deg(0.0, 0.0), n_deg(10.0, 0.0), n_deg(1.0, 0.1)],
            11_117.799_110_145_38,
            11_117.793_467_406_67,
        ),
    ];
    for ([a1, a2, b], s_want, d_want) in cases {
        let angle = cross_track_angle(&a1, &a2, &b);
        close(angle * R_EARTH, s_want, 1e-6, "great-circle cross track");
        close(angle.sin() * R_EARTH, d_want, 1e-6, "euclidean cross track");
    }
}
