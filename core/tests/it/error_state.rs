//! The error-state convention (`filter::error_state`): `nav_error(x^, x)` is the error of
//! the estimate `x^` relative to the truth `x` (true minus estimate, in the estimate's L), and
//! `inject(x^, dx)` the state whose error is `dx`. Their round trip must leave a remainder that
//! is second order in `dx`, for large errors, fast vehicles, anywhere on the Earth.

use aidnav_core::filter::{NavError, inject, nav_error, with_error};
use aidnav_core::frames::Vec3;
use aidnav_core::nvector::Position;
use aidnav_core::rotation::Euler;
use aidnav_core::strapdown::NavState;
use nalgebra::Vector3;

/// Mean Earth radius for the dimensionless size of a position error [m].
const R: f64 = 6.371e6;

fn state(lat_deg: f64, lon_deg: f64) -> NavState {
    NavState::new(
        0.0,
        Position::from_lat_lon(lat_deg.to_radians(), lon_deg.to_radians(), 350.0).unwrap(),
        // A fast vehicle: the frame rotation of a position correction shows in velocity.
        Vec3::new(180.0, -120.0, 15.0),
        Euler::from_deg(12.0, -25.0, 140.0),
        0.7,
    )
}

/// The remainder `nav_error(x, inject(x, dx)) - dx` per block.
fn remainder(
    x: &NavState,
    dx: &NavError,
    inj: impl Fn(&NavState, &NavError) -> NavState,
) -> [f64; 3] {
    let e = nav_error(x, &inj(x, dx));
    [
        (e.dp - dx.dp).norm(),
        (e.dv - dx.dv).norm(),
        (e.psi - dx.psi).norm(),
    ]
}

/// Errors up to 10 km and 10 deg (and 5 m/s), in mixed directions.
fn errors() -> Vec<NavError> {
    let mut out = Vec::new();
    for (k, scale) in [1.0, 0.3, 0.05].iter().enumerate() {
        let s = *scale;
        let sgn = if k % 2 == 0 { 1.0 } else { -1.0 };
        out.push(NavError::new(
            Vector3::new(7000.0, -7000.0 * sgn, 300.0) * s,
            Vector3::new(3.0, -2.0, 4.0 * sgn) * s,
            Vector3::new(5.0, -6.0, 8.0 * sgn).map(f64::to_radians) * s,
        ));
    }
    out
}

/// The convention's own round trip: second order. Bound: the position remainder stays below
/// `c |dp|^2 / R` with `c = 2` (chord against arc, and the horizontal scale `R + h` changing
/// with the vertical error: both `|dp|^2 / R` at most); velocity and attitude are exact to
/// rounding (a position correction turns L, and inject turns both with it).
#[test]
fn round_trip_remainder_is_second_order_everywhere() {
    for (lat, lon) in [(0.0, 179.9), (60.0, -45.0), (90.0, 0.0), (-89.99, 120.0)] {
        let x = state(lat, lon);
        for dx in errors() {
            let r = remainder(&x, &dx, inject);
            let half = NavError::new(dx.dp * 0.5, dx.dv * 0.5, dx.psi * 0.5);
            let rh = remainder(&x, &half, inject);
            let bound = 2.0 * dx.dp.norm().powi(2) / R;
            println!(
                "lat {lat:>6}: |dp| {:>7.1} m, |psi| {:>5.2} deg: remainder dp {:.3e} m (bound {:.3e}), dv {:.1e} m/s, psi {:.1e} rad; halved: dp {:.3e} (ratio {:.2})",
                dx.dp.norm(),
                dx.psi.norm().to_degrees(),
                r[0],
                bound,
                r[1],
                r[2],
                rh[0],
                r[0] / rh[0]
            );
            assert!(
                r[0] <= bound,
                "position remainder {} m above {bound} m",
                r[0]
            );
            assert!(
                r[1] < 1e-9 && r[2] < 1e-12,
                "velocity/attitude remainder {r:?}"
            );
            // Second order: halving dx divides the remainder by about four (at least 3.5; a
            // first-order remainder would halve).
            assert!(
                r[0] / rh[0] > 3.5,
                "position remainder falls by only {} when dx is halved",
                r[0] / rh[0]
            );
        }
    }
}

/// The convention the filter once had: position corrected, velocity and attitude added in the
/// old components without the turn of L. Its remainder is first order (`dtheta x v`,
/// `dtheta`), which the test above would catch: here that is shown on the very same errors.
#[test]
fn the_mixed_convention_fails_the_same_check() {
    use aidnav_core::filter::error_state::position_angles;
    let mixed = |nav: &NavState, dx: &NavError| {
        let dtheta = position_angles(nav, &dx.dp);
        let mut s = *nav;
        s.c_el = nav.c_el.turned_second(&dtheta);
        s.h = nav.h - dx.dp.z;
        s.v_eb_l = nav.v_eb_l + Vec3::from_vector(dx.dv);
        s.c_lb = nav.c_lb.turned_first(&Vec3::from_vector(dx.psi));
        s
    };
    let x = state(60.0, -45.0);
    let dx = errors()[0];
    let r = remainder(&x, &dx, mixed);
    let half = NavError::new(dx.dp * 0.5, dx.dv * 0.5, dx.psi * 0.5);
    let rh = remainder(&x, &half, mixed);
    println!(
        "mixed convention: velocity remainder {:.3e} m/s, halved {:.3e} (ratio {:.2}); attitude {:.3e} rad (ratio {:.2})",
        r[1],
        rh[1],
        r[1] / rh[1],
        r[2],
        r[2] / rh[2]
    );
    assert!(r[1] > 1e-3 && (r[1] / rh[1] - 2.0).abs() < 0.3);
    assert!(r[2] > 1e-4 && (r[2] / rh[2] - 2.0).abs() < 0.3);
}

/// Monte Carlo draws start with exactly the drawn error.
#[test]
fn with_error_gives_exactly_the_error_asked_for() {
    for (lat, lon) in [(0.0, 179.9), (60.0, -45.0), (90.0, 0.0)] {
        let x = state(lat, lon);
        for dx in errors() {
            let est = with_error(&x, &dx);
            let e = nav_error(&est, &x);
            let d = [
                (e.dp - dx.dp).norm(),
                (e.dv - dx.dv).norm(),
                (e.psi - dx.psi).norm(),
            ];
            assert!(
                d[0] < 1e-6 && d[1] < 1e-9 && d[2] < 1e-12,
                "lat {lat}: {d:?}"
            );
        }
    }
}

/// The filter's error model against the navigation equations themselves, through an
/// independent perturbation: the covariance the filter propagates from a diagonal `P0` (no
/// noise, no sensor or IMU error states) must equal `sum_i dx_i(T) dx_i(T)^T`, where `dx_i(T)`
/// is the error at `T` of a strapdown run started from `with_error(x0, eps_i e_i)` (central
/// differences, the error read with `nav_error`), never the filter's own correction or system
/// matrix. A wrong or missing term of the system matrix (a sign of the specific-force
/// coupling, the vertical gravity gradient, a transport-rate term) changes `P(T)`.
///
/// Two motions: at rest at 60 deg N, and 250 m/s east along the equator (the transport-rate
/// and Coriolis terms with speed), each 300 s from a tilted, turned body.
///
/// Bar, from an error budget: the filter's transition matrix is a truncated series over its
/// 0.1 s propagation steps with the system matrix averaged over each (relative error of order
/// |F| dt ~ 1e-4 per step, a few 1e-3 over 300 s for these slow modes), and the central
/// differences leave a third-order remainder (eps = 1 m, 0.01 m/s, 1e-4 rad: relative ~ 1e-6).
/// Bar: every element within 1 % of `sqrt(P_ii P_jj)` (measured: 2.5e-3 at rest, 6.9e-4
/// moving). The mutation check (`scripts/mutants.py`) shows it fails without the vertical
/// gravity gradient, with the transport-rate rotation of the position error reversed, and
/// with half the Coriolis term in the velocity error, which no other test caught.
#[test]
fn the_error_model_matches_the_navigation_equations_by_finite_differences() {
    use aidnav_core::analytic::AnalyticMotion;
    use aidnav_core::filter::config::{ImuErrorModel, InitialSigmas, TimingOptions};
    use aidnav_core::filter::{Filter, FilterConfig};
    use aidnav_core::strapdown::Strapdown;
    use nalgebra::DMatrix;

    let eps = [1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4];
    let motions = [
        (
            "at rest, 60 deg N",
            AnalyticMotion::stationary(
                60f64.to_radians(),
                10f64.to_radians(),
                -30.0,
                Euler::from_deg(3.0, -2.0, 40.0),
                0.3,
            )
            .unwrap(),
        ),
        (
            "250 m/s east on the equator",
            AnalyticMotion::east_along_equator(
                179.9f64.to_radians(),
                250.0,
                Euler::from_deg(-2.0, 4.0, 90.0),
                -0.6,
            )
            .unwrap(),
        ),
    ];
    let (dt, steps) = (0.01, 30_000);
    for (what, motion) in motions {
        let x0 = motion.initial;
        let inc = motion.increment(dt);
        let run = |start: NavState| -> NavState {
            let mut s = Strapdown::new(start);
            for _ in 0..steps {
                s.step(&inc).unwrap();
            }
            *s.state()
        };
        let nominal = run(x0);
        // The filter: no noise, only the nine navigation states, P0 = diag(eps^2).
        let cfg = FilterConfig {
            imu: ImuErrorModel {
                gyro_arw: 0.0,
                accel_vrw: 0.0,
                gyro_bias_sigma: 0.0,
                gyro_gm: (0.0, 100.0),
                accel_bias_sigma: 0.0,
                accel_gm: (0.0, 100.0),
                gyro_scale_sigma: 0.0,
                accel_scale_sigma: 0.0,
            },
            sensors: Vec::new(),
            initial: InitialSigmas {
                horizontal_m: eps[0],
                vertical_m: eps[2],
                velocity_mps: eps[3],
                level_rad: eps[6],
                heading_rad: eps[8],
            },
            gate_probability: None,
            gate_recover_after: 0,
            iterations: 1,
            propagation_interval_s: 0.1,
            timing: TimingOptions::default(),
        };
        let mut f = Filter::new(x0, cfg);
        assert_eq!(f.layout().n(), 9);
        for _ in 0..steps {
            f.propagate(&inc).unwrap();
        }
        f.flush_covariance().unwrap();
        let pf = f.covariance().clone();
        // The same from the navigation equations, one error component at a time.
        let mut pd = DMatrix::<f64>::zeros(9, 9);
        for i in 0..9 {
            let dx = |s: f64| {
                let mut v = [Vector3::zeros(); 3];
                v[i / 3][i % 3] = s * eps[i];
                NavError::new(v[0], v[1], v[2])
            };
            let e = |s: f64| {
                let b = nav_error(&run(with_error(&x0, &dx(s))), &nominal).blocks();
                nalgebra::DVector::from_iterator(9, b.iter().flat_map(|v| v.iter().copied()))
            };
            let col = (e(1.0) - e(-1.0)) * 0.5;
            pd += &col * col.transpose();
        }
        let mut worst = (0.0f64, 0, 0);
        for i in 0..9 {
            for j in 0..9 {
                let r = (pf[(i, j)] - pd[(i, j)]).abs() / (pd[(i, i)] * pd[(j, j)]).sqrt();
                if r > worst.0 {
                    worst = (r, i, j);
                }
            }
        }
        println!(
            "{what}: worst element {:?} off by {:.2e} of sqrt(P_ii P_jj); height sigma {:.4} m (filter) vs {:.4} m (navigation equations)",
            (worst.1, worst.2),
            worst.0,
            pf[(2, 2)].sqrt(),
            pd[(2, 2)].sqrt()
        );
        assert!(
            worst.0 < 0.01,
            "{what}: P({}, {}) off by {:.3e} of sqrt(P_ii P_jj)",
            worst.1,
            worst.2,
            worst.0
        );
    }
}

/// The reset after a correction: with the estimate turned by the attitude correction `c`, the
/// new attitude error `psi'` depends on the remaining error `d` through `attitude_reset(c) =
/// I + [c x] / 2`, the derivative of `log(exp(d + c) exp(-c))` at `d = 0` (independent truth:
/// finite differences of `nav_error` after `inject`). The bound is second order in `c`
/// (measured 0.17 |c|^2 against 0.2 |c|^2); leaving the reset out (`I`) misses by `|c| / 2`,
/// and the opposite sign by `|c|`.
#[test]
fn the_attitude_reset_is_the_derivative_of_the_error_after_a_correction() {
    use aidnav_core::filter::error_state::attitude_reset;
    for (lat, lon) in [(59.9, 10.7), (89.99, -179.9), (-45.0, 179.99)] {
        let est = state(lat, lon);
        for c_deg in [
            Vector3::new(0.5, -0.5, 0.0),
            Vector3::new(0.0, 0.0, 5.0),
            Vector3::new(3.0, -7.0, 10.0),
        ] {
            let c = c_deg.map(f64::to_radians);
            let corrected = inject(&est, &NavError::new(Vector3::zeros(), Vector3::zeros(), c));
            let eps = 1e-6;
            let mut j = nalgebra::Matrix3::zeros();
            for k in 0..3 {
                let err_after = |s: f64| {
                    let mut d = Vector3::zeros();
                    d[k] = s;
                    // The truth whose error relative to est is d + c (exact in attitude).
                    let truth = inject(
                        &est,
                        &NavError::new(Vector3::zeros(), Vector3::zeros(), d + c),
                    );
                    nav_error(&corrected, &truth).psi
                };
                j.set_column(k, &((err_after(eps) - err_after(-eps)) / (2.0 * eps)));
            }
            let g = attitude_reset(&c);
            let miss = (j - g).amax();
            let bound = 0.2 * c.norm_squared();
            println!(
                "lat {lat}: c = {c_deg:?} deg: |J - G| = {miss:.2e} (bound {bound:.2e}), |J - I| = {:.2e}",
                (j - nalgebra::Matrix3::identity()).amax()
            );
            assert!(
                miss < bound,
                "reset Jacobian off by {miss} for c = {c_deg:?} deg"
            );
        }
    }
}

/// The filter's update leaves the covariance of the error after its reset: the Joseph-form
/// posterior, computed here from the model's own Jacobian, mapped by `attitude_reset` of the
/// correction it fed back (a heading fix correcting a 5 deg heading error, so `G` is far from
/// the identity).
#[test]
fn an_update_leaves_the_covariance_of_the_reset_error() {
    use aidnav_core::filter::error_state::attitude_reset;
    use aidnav_core::filter::models::{Heading, MeasurementModel};
    use aidnav_core::filter::{Filter, FilterConfig, Gate, InitialSigmas, LogEntry};
    use aidnav_core::sim::builtin;
    use nalgebra::DMatrix;
    let s = builtin::load("car-gnss").unwrap().unwrap();
    let sig = InitialSigmas {
        horizontal_m: 2.0,
        vertical_m: 3.0,
        velocity_mps: 0.05,
        level_rad: 0.5f64.to_radians(),
        heading_rad: 5f64.to_radians(),
    };
    let cfg = FilterConfig::matching(&s, sig);
    let mut est = state(59.9, 10.7);
    est.v_eb_l = Vec3::new(0.0, 0.0, 0.0);
    let mut f = Filter::new(est, cfg);
    f.enable_log();
    let model = Heading {
        heading_rad: Euler::from_dcm(est.c_nb().matrix()).yaw + 5f64.to_radians(),
        sigma_rad: 0.1f64.to_radians(),
        states: Default::default(),
    };
    let p0 = f.covariance().clone();
    let lin = model.linearize(&f.lin_point());
    let (h, r) = (&lin.h, model.noise());
    let s_inv = (h * &p0 * h.transpose() + &r).try_inverse().unwrap();
    let k = &p0 * h.transpose() * s_inv;
    let n = p0.nrows();
    let ikh = DMatrix::identity(n, n) - &k * h;
    let joseph = &ikh * &p0 * ikh.transpose() + &k * &r * k.transpose();
    f.update(&model, Gate::Off).unwrap();
    let log = f.take_log();
    let Some(LogEntry::Corrected {
        dx, p_plus, reset, ..
    }) = log.last()
    else {
        panic!("no correction logged: {log:?}");
    };
    assert!(
        reset,
        "the filter's log says its covariance is not after the reset"
    );
    let att = f.layout().att;
    let c = att.get(dx);
    assert!(c.z.to_degrees() > 4.0, "heading correction {c:?}");
    let mut g = DMatrix::identity(n, n);
    g.view_mut((att.range().start, att.range().start), (3, 3))
        .copy_from(&attitude_reset(&c));
    let want = &g * &joseph * g.transpose();
    let rel = |a: &DMatrix<f64>, b: &DMatrix<f64>| (a - b).amax() / b.amax();
    println!(
        "posterior vs G P G^T: {:.1e}; vs the Joseph form alone: {:.1e}",
        rel(p_plus, &want),
        rel(p_plus, &joseph)
    );
    assert!(rel(p_plus, &want) < 1e-12);
    // Not the Joseph form alone: the level block turned by half the heading correction.
    let lv = |p: &DMatrix<f64>| p[(att.range().start, att.range().start)];
    assert!((lv(p_plus) / lv(&joseph) - 1.0).abs() > 1e-4);
}

/// A position fix a million times finer than the prior (sigma 2e-6 m against 2 m, variances
/// 4e-12 against 4, no lever arm): each posterior position variance is the scalar closed form
/// `P R / (P + R)` to 1e-9 of itself. The Joseph form multiplied out into
/// `P - K pht^T - pht K^T + K S K^T` is a difference of terms of size P whose rounding (about
/// 1e-16 of 4) is 1e-4 of the result, and fails it (tried); the Joseph form taken as
/// `M = P - K pht^T`, `M - (M H^T) K^T + K R K^T` keeps it.
#[test]
fn a_fix_much_finer_than_the_prior_keeps_its_digits() {
    use aidnav_core::dataset::records::MeasValue;
    use aidnav_core::filter::models::prepare;
    use aidnav_core::filter::{Filter, FilterConfig, Gate, InitialSigmas};
    use aidnav_core::sim::builtin;
    let s = builtin::load("car-gnss").unwrap().unwrap();
    let sig = InitialSigmas {
        horizontal_m: 2.0,
        vertical_m: 2.0,
        velocity_mps: 0.05,
        level_rad: 0.5f64.to_radians(),
        heading_rad: 5f64.to_radians(),
    };
    let mut cfg = FilterConfig::matching(&s, sig);
    assert_eq!(cfg.sensors[0].info.name, "gnss");
    cfg.sensors[0].info.lever_arm_b = Vector3::zeros();
    let est = state(59.9, 10.7);
    let mut f = Filter::new(est, cfg);
    let at = est.position();
    let fix = MeasValue::Position {
        n_e: *at.n_eb_e.vector(),
        h: at.h,
        sigma_horizontal_m: 2e-6,
        sigma_height_m: Some(2e-6),
    };
    let model = prepare(&f, 0, &fix).unwrap();
    f.update(model.as_ref(), Gate::Off).unwrap();
    let (p, r) = (4.0, 4e-12);
    let want = p * r / (p + r);
    let got = f.layout().pos.sigmas(f.covariance()).map(|s| s * s);
    let worst = got
        .iter()
        .map(|v| (v / want - 1.0).abs())
        .fold(0.0, f64::max);
    println!(
        "fix of 2e-6 m on a 2 m prior: position variances {got:?} against {want:.6e}, worst {worst:.1e}"
    );
    assert!(worst < 1e-9, "{worst}");
}
