//! Benchmarks of the navigation core: one strapdown step, ECEF <-> n-vector conversions.
//! Run: `cargo bench --bench core`. Medians go in the README.

use aidnav_core::analytic::AnalyticMotion;
use aidnav_core::earth::Ellipsoid;
use aidnav_core::frames::{E, Vec3};
use aidnav_core::nvector::{Position, ecef_to_n_and_h, n_and_h_to_ecef};
use aidnav_core::rotation::{Euler, exp_so3};
use aidnav_core::strapdown::Strapdown;
use divan::{Bencher, black_box};

fn main() {
    divan::main();
}

/// One 100 Hz step of the navigation equations (coning, sculling, predictor-corrector
/// velocity/position, attitude), on a moving vehicle.
#[divan::bench]
fn strapdown_step(bencher: Bencher) {
    let motion =
        AnalyticMotion::east_along_equator(0.3, 150.0, Euler::from_deg(3.0, -2.0, 80.0), 0.25)
            .unwrap();
    let inc = motion.increment(0.01);
    let mut sd = Strapdown::new(motion.initial);
    bencher.bench_local(|| {
        sd.step(black_box(&inc)).unwrap();
    });
}

/// Gade's closed-form ECEF -> n-vector and height (with the residual correction).
#[divan::bench]
fn ecef_to_n_vector(bencher: Bencher) {
    let p: Vec3<E> = Position::from_lat_lon(0.7, -2.1, 1234.5).unwrap().ecef();
    bencher.bench(|| ecef_to_n_and_h(black_box(&p), &Ellipsoid::WGS84).unwrap());
}

/// n-vector and height -> ECEF.
#[divan::bench]
fn n_vector_to_ecef(bencher: Bencher) {
    let pos = Position::from_lat_lon(0.7, -2.1, 1234.5).unwrap();
    bencher.bench(|| n_and_h_to_ecef(black_box(&pos.n_eb_e), black_box(pos.h), &Ellipsoid::WGS84));
}

/// Rotation-vector exponential (Rodrigues).
#[divan::bench]
fn rotation_exp(bencher: Bencher) {
    let phi = nalgebra::Vector3::new(1e-3, -2e-3, 5e-4);
    bencher.bench(|| exp_so3(black_box(&phi)));
}
