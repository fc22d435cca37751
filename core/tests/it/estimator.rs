//! The estimator: Monte Carlo consistency, each sensor alone, gyrocompassing, wild points,
//! iterated updates, numerical health, bad input.

use super::common::{parse, sigmas, within_3_sigma};
use aidnav_core::filter::{FilterConfig, InitialSigmas, NavError};
use aidnav_core::montecarlo::harness::{RunOptions, RunResult, run, run_opts};
use aidnav_core::montecarlo::{McOptions, monte_carlo};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::Scenario;
use nalgebra::Vector3;

mod consistency {
    use super::*;

    fn check(name: &str, smooth: bool) {
        let s = builtin::load(name).unwrap().unwrap();
        let cfg = FilterConfig::matching(&s, sigmas());
        let o = McOptions {
            runs: 30,
            seed0: 1,
            threads: 2,
            every_s: 5.0,
            smooth,
        };
        let mc = monte_carlo(&s, &cfg, o, &|_| {}).unwrap();
        println!("{name}: {} runs, {} epochs", mc.runs, mc.times.len());
        for (which, g) in mc.tagged_groups() {
            println!(
                "  {which:<8} {:<11} NEES bounds [{:.2}, {:.2}]: inside {:.1} %, below {:.1} %, above {:.1} %",
                g.name,
                g.bounds.0,
                g.bounds.1,
                g.inside * 100.0,
                g.below * 100.0,
                g.above * 100.0
            );
        }
        for n in &mc.nis {
            println!(
                "  NIS {:<8} {:.4} (bounds {:.4}..{:.4}), {} used, {} gated",
                n.name, n.normalized, n.bounds.0, n.bounds.1, n.used, n.gated
            );
            assert!(
                (n.normalized - 1.0).abs() < 0.05,
                "{name}: NIS of {} is {}",
                n.name,
                n.normalized
            );
        }
        for (which, groups) in [("filter", &mc.groups), ("smoother", &mc.smoother_groups)] {
            if groups.is_empty() {
                continue;
            }
            for group in ["position", "velocity", "attitude"] {
                let g = groups.iter().find(|g| g.name == group).unwrap();
                assert!(
                    g.inside >= 0.9,
                    "{name}: {which} {group} NEES inside the bounds for only {:.1} % of epochs",
                    g.inside * 100.0
                );
            }
        }
        if smooth {
            println!(
                "  largest relative excess of a smoothed variance over the filter's a posteriori one: {:e}",
                mc.smoothed_excess
            );
            assert!(mc.smoothed_excess <= 1e-9, "{}", mc.smoothed_excess);
        }
    }

    /// Filter and smoother (issue 5's smoother consistency shares these runs).
    #[test]
    fn auv_survey_monte_carlo_is_consistent() {
        check("auv-survey", true);
    }

    #[test]
    fn north_pole_monte_carlo_is_consistent() {
        check("north-pole", false);
    }
}

/// A 300 s mission at 63 N: 1.5 m/s north, a 90-degree turn, tactical MEMS IMU, with `sensor`
/// (a `[[sensor]]` table) as the only aiding.
fn alone(sensor: &str, moving: bool) -> Scenario {
    let (v, segments) = if moving {
        (
            "[1.5, 0.0, 0.0]",
            "[[segment]]\nduration_s = 100.0\n[[segment]]\nduration_s = 30.0\nomega_lb_b_deg_s = [0.0, 0.0, 3.0]\n[[segment]]\nduration_s = 170.0\n",
        )
    } else {
        ("[0.0, 0.0, 0.0]", "")
    };
    parse(&format!(
        "seed = 21\nduration_s = 300.0\n[initial]\nlat_deg = 63.0\nlon_deg = 10.0\nh_m = -30.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 0.0\nv_n_mps = {v}\n{segments}[imu]\nspec = \"tactical-mems-imu\"\n{sensor}"
    ))
}

/// Three transponders 150-250 m around the start, ranged in turn at 1 Hz.
const LBL: &str = "[[sensor]]\nname = \"t1\"\nkind = \"range\"\nsigma_m = 0.3\ntransponder = { lat_deg = 63.002, lon_deg = 10.004, h_m = -80.0 }\ntiming = { rate_hz = 1.0 }\n[[sensor]]\nname = \"t2\"\nkind = \"range\"\nsigma_m = 0.3\ntransponder = { lat_deg = 62.999, lon_deg = 10.003, h_m = -70.0 }\ntiming = { rate_hz = 1.0, start_s = 0.33 }\n[[sensor]]\nname = \"t3\"\nkind = \"range\"\nsigma_m = 0.3\ntransponder = { lat_deg = 63.001, lon_deg = 9.996, h_m = -90.0 }\ntiming = { rate_hz = 1.0, start_s = 0.66 }\n";

mod each_sensor_alone {
    use super::*;

    fn go(sensor: &str, moving: bool) -> RunResult {
        let s = alone(sensor, moving);
        let cfg = FilterConfig::matching(&s, sigmas());
        let r = run(&s, &cfg, 5, true, 1.0, false).unwrap();
        let f = within_3_sigma(&r.epochs);
        let last = r.epochs.last().unwrap();
        println!(
            "{}: {:.2} % of errors within 3 sigma; final sigma pos {:.3?} vel {:.4?} att(deg) {:.4?}",
            sensor.lines().nth(2).unwrap_or(""),
            f * 100.0,
            last.sigma[0].as_slice(),
            last.sigma[1].as_slice(),
            last.sigma[2].map(f64::to_degrees).as_slice()
        );
        assert!(f >= 0.98, "only {:.2} % within 3 sigma", f * 100.0);
        r
    }

    #[test]
    fn position_fix_brings_horizontal_sigma_to_about_the_fix_sigma() {
        let r = go(
            "[[sensor]]\nname = \"gnss\"\nkind = \"position\"\nsigma_m = 1.5\nheight_sigma_m = 3.0\ntiming = { rate_hz = 1.0 }\n",
            true,
        );
        let s = r.epochs.last().unwrap().sigma[0];
        // Hundreds of fixes averaged through the IMU: below one fix sigma, not far below.
        assert!(s.x < 1.5 && s.y < 1.5 && s.x > 0.15 && s.y > 0.15, "{s:?}");
        assert!(s.z < 3.0);
        // The row at t = 0 holds the posterior of the first fix (taken at t = 0, before any
        // propagation): horizontal sigma (1/2^2 + 1/1.5^2)^-1/2 = 1.2 m exactly.
        let first = &r.epochs[0];
        assert_eq!(first.t, 0.0);
        assert!(
            (first.sigma[0].x - 1.2).abs() < 1e-9,
            "{}",
            first.sigma[0].x
        );
    }

    #[test]
    fn depth_sensor_fixes_the_vertical_only() {
        let r = go(
            "[[sensor]]\nname = \"depth\"\nkind = \"depth\"\nsigma_m = 0.05\ntiming = { rate_hz = 1.0 }\n",
            true,
        );
        let s = r.epochs.last().unwrap().sigma[0];
        assert!(s.z < 0.05, "vertical {}", s.z);
        assert!(
            s.x > 2.0 && s.y > 2.0,
            "horizontal is not observable: {s:?}"
        );
    }

    #[test]
    fn height_sensor_fixes_the_vertical_only() {
        let r = go(
            "[[sensor]]\nname = \"baro\"\nkind = \"height\"\nsigma_m = 0.3\ntiming = { rate_hz = 1.0 }\n",
            true,
        );
        let s = r.epochs.last().unwrap().sigma[0];
        assert!(s.z < 0.3, "vertical {}", s.z);
    }

    #[test]
    fn dvl_brings_along_track_velocity_sigma_below_its_own() {
        let r = go(
            "[[sensor]]\nname = \"dvl\"\nkind = \"dvl\"\nsigma_mps = 0.01\nlever_arm_b_m = [0.5, 0.0, 0.3]\ntiming = { rate_hz = 5.0 }\n",
            true,
        );
        let last = r.epochs.last().unwrap();
        // After the turn the vehicle heads east (L's y, wander 0): the DVL gives the body-frame
        // velocity, so the along-track sigma falls below the DVL's, while the cross-track sigma
        // is the heading sigma times the speed (1.5 m/s), as the DVL cannot see heading.
        let (along, cross) = (last.sigma[1].y, last.sigma[1].x);
        let expected_cross = last.heading_sigma * 1.5;
        println!(
            "along-track {along:.4} m/s, cross-track {cross:.4} m/s, heading sigma x speed {expected_cross:.4} m/s"
        );
        assert!(along < 0.01, "along-track sigma {along}");
        assert!(
            (cross / expected_cross - 1.0).abs() < 0.2,
            "cross-track {cross} vs {expected_cross}"
        );
    }

    #[test]
    fn compass_brings_heading_sigma_to_its_own() {
        let r = go(
            "[[sensor]]\nname = \"compass\"\nkind = \"heading\"\nsigma_deg = 1.0\ntiming = { rate_hz = 1.0 }\n",
            true,
        );
        let h = r.epochs.last().unwrap().heading_sigma.to_degrees();
        // Budget: at most 301 independent 1 deg fixes and a 2 deg prior carry the information
        // 1/sigma^2 <= 301 + 1/4, so the heading sigma cannot be below 0.0576 deg (a filter
        // that takes a fix as more than one fix, or a mis-scaled noise, goes below); the
        // gyro's random walk between fixes (0.1 deg/sqrt(h), a steady state of
        // sqrt(1 deg * 0.0017 deg) = 0.04 deg) and its bias keep it above that, at most 0.1 deg.
        // Measured 0.076 deg.
        assert!((0.0576..0.1).contains(&h), "heading sigma {h} deg");
    }

    #[test]
    fn zupt_stops_velocity_error_and_levels() {
        let r = go(
            "[[sensor]]\nname = \"zupt\"\nkind = \"zupt\"\nsigma_mps = 0.001\ntiming = { rate_hz = 1.0 }\n",
            false,
        );
        let last = r.epochs.last().unwrap();
        assert!(
            last.sigma[1].x < 0.002 && last.sigma[1].z < 0.002,
            "{:?}",
            last.sigma[1]
        );
        // Levelling: roll/pitch sigma far below the initial 0.5 deg.
        assert!(
            last.sigma[2].x.to_degrees() < 0.05 && last.sigma[2].y.to_degrees() < 0.05,
            "{:?}",
            last.sigma[2]
        );
    }

    /// Range aiding from an LBL array of three transponders, interrogated in turn. (With a
    /// single transponder the EKF is not consistent: the tangential error is unobservable, and
    /// linearising at the drifting estimate gives it false information; see the README.)
    /// The README's statement that single-transponder range aiding is not consistent in this
    /// EKF, measured: the same 300 s run with the array's first transponder alone. The bar
    /// pins the limitation (a consistent filter has about 99 % within 3 sigma, as the array
    /// run does); if a change makes it consistent, this fails and the README must say so.
    #[test]
    fn a_single_transponder_is_not_consistent() {
        let single: String = LBL
            .split("[[sensor]]")
            .nth(1)
            .map(|t| format!("[[sensor]]{t}"))
            .unwrap();
        let s = alone(&single, true);
        let cfg = FilterConfig::matching(&s, sigmas());
        let r = run(&s, &cfg, 5, true, 1.0, false).unwrap();
        let f = within_3_sigma(&r.epochs);
        println!(
            "single transponder: {:.1} % of errors within 3 sigma",
            f * 100.0
        );
        assert!(f < 0.9, "{:.1} % within 3 sigma", f * 100.0);
    }

    #[test]
    fn ranges_to_an_lbl_array_bring_position_sigma_below_the_range_sigma() {
        let r = go(LBL, true);
        let last = r.epochs.last().unwrap().sigma[0];
        assert!(last.x < 0.3 && last.y < 0.3 && last.z < 0.6, "{last:?}");
    }
}

#[test]
fn gyrocompassing_finds_north_within_ten_minutes() {
    // At rest at 45 N with ZUPTs, navigation-grade IMU, initial heading sigma 30 deg and a true
    // initial heading error of 25 deg.
    let s = parse(
        "seed = 45\nduration_s = 900.0\n[initial]\nlat_deg = 45.0\nlon_deg = 7.0\nh_m = 200.0\nroll_deg = 1.0\npitch_deg = 2.0\nheading_deg = 123.0\nv_n_mps = [0.0, 0.0, 0.0]\n[imu]\nspec = \"nav-grade-imu\"\n[[sensor]]\nname = \"zupt\"\nspec = \"zupt\"\n",
    );
    let init = InitialSigmas {
        heading_rad: 30f64.to_radians(),
        ..sigmas()
    };
    let cfg = FilterConfig::matching(&s, init);
    let err = NavError::new(
        Vector3::zeros(),
        Vector3::zeros(),
        Vector3::new(0.002, -0.003, 25f64.to_radians()),
    );
    let r = run_opts(
        &s,
        &cfg,
        45,
        RunOptions {
            initial_error: Some(err),
            gate: true,
            every_s: 10.0,
            ..RunOptions::default()
        },
    )
    .unwrap();
    let at = |t: f64| r.epochs.iter().find(|e| e.t >= t - 1e-6).unwrap();
    for t in [0.0, 60.0, 120.0, 300.0, 600.0, 900.0] {
        let e = at(t);
        println!(
            "t {t:>5}: heading error {:>9.4} deg, sigma {:>8.4} deg",
            e.error[2].z.to_degrees(),
            e.heading_sigma.to_degrees()
        );
    }
    let ten = at(600.0);
    assert!(
        ten.heading_sigma.to_degrees() < 0.1,
        "heading sigma {} deg at 10 min",
        ten.heading_sigma.to_degrees()
    );
    for e in r.epochs.iter().filter(|e| e.t >= 600.0) {
        assert!(
            e.error[2].z.abs() < 3.0 * e.heading_sigma,
            "t {}: heading error {} deg, sigma {} deg",
            e.t,
            e.error[2].z.to_degrees(),
            e.heading_sigma.to_degrees()
        );
    }
}

mod wild_points {
    use super::*;

    /// USBL-like fixes (2.4 m, every 2 s) as the only aiding of a tactical IMU, and a 41 m
    /// outlier at t = 200 s (the paper's Figure 6 numbers).
    fn scenario() -> Scenario {
        alone(
            "[[sensor]]\nname = \"usbl\"\nkind = \"position\"\nsigma_m = 2.4\nwild_points = [{ t_s = 200.0, north_m = 29.0, east_m = 29.0 }]\ntiming = { rate_hz = 0.5 }\n",
            true,
        )
    }

    fn horizontal_error(r: &RunResult, t: f64) -> f64 {
        let e = r.epochs.iter().find(|e| e.t >= t - 1e-6).unwrap();
        e.error[0].x.hypot(e.error[0].y)
    }

    #[test]
    fn a_41_m_outlier_is_rejected_by_default_and_moves_the_filter_without_gating() {
        let s = scenario();
        let cfg = FilterConfig::matching(&s, sigmas());
        let gated = run(&s, &cfg, 8, true, 1.0, false).unwrap();
        let open = run(&s, &cfg, 8, false, 1.0, false).unwrap();
        assert_eq!(
            gated.stats[0].gated_times,
            vec![200.0],
            "the outlier, and only it, is rejected"
        );
        assert!(open.stats[0].gated_times.is_empty());
        let (before, after_g, after_o) = (
            horizontal_error(&gated, 199.0),
            horizontal_error(&gated, 201.0),
            horizontal_error(&open, 201.0),
        );
        let sigma = gated
            .epochs
            .iter()
            .find(|e| e.t >= 201.0 - 1e-6)
            .unwrap()
            .sigma[0]
            .x;
        println!(
            "horizontal error before {before:.2} m; after the outlier: gated {after_g:.2} m (sigma {sigma:.2} m), without gating {after_o:.2} m"
        );
        assert!(
            after_g < 3.0 * sigma * std::f64::consts::SQRT_2,
            "gated filter stays put: {after_g} m"
        );
        assert!(
            after_o > 3.0 * after_g.max(1.0),
            "without gating the filter jumps: {after_o} m"
        );
    }
}

#[test]
fn iterated_updates_beat_a_single_update_for_range_from_a_large_error() {
    // At rest, three transponders 150-250 m away, initial horizontal error (120, -90) m with a
    // 150 m sigma: the range equations are far from linear at the prior.
    let s = alone(
        "[[sensor]]\nname = \"t1\"\nkind = \"range\"\nsigma_m = 0.5\ntransponder = { lat_deg = 63.0015, lon_deg = 10.0, h_m = -80.0 }\ntiming = { times_s = [1.0, 2.0, 3.0] }\n[[sensor]]\nname = \"t2\"\nkind = \"range\"\nsigma_m = 0.5\ntransponder = { lat_deg = 62.999, lon_deg = 10.004, h_m = -80.0 }\ntiming = { times_s = [1.0, 2.0, 3.0] }\n[[sensor]]\nname = \"t3\"\nkind = \"range\"\nsigma_m = 0.5\ntransponder = { lat_deg = 62.9992, lon_deg = 9.9965, h_m = -60.0 }\ntiming = { times_s = [1.0, 2.0, 3.0] }\n",
        false,
    );
    let init = InitialSigmas {
        horizontal_m: 150.0,
        vertical_m: 1.0,
        ..sigmas()
    };
    let err = NavError::new(
        Vector3::new(120.0, -90.0, 0.0),
        Vector3::zeros(),
        Vector3::zeros(),
    );
    let mut results = Vec::new();
    for iterations in [1, 2, 5, 10] {
        let mut cfg = FilterConfig::matching(&s, init);
        cfg.iterations = iterations;
        cfg.gate_probability = None;
        let r = run_opts(
            &s,
            &cfg,
            3,
            RunOptions {
                initial_error: Some(err),
                every_s: 1.0,
                ..RunOptions::default()
            },
        )
        .unwrap();
        let at = |t: f64| {
            let e = r.epochs.iter().find(|e| e.t >= t - 1e-6).unwrap();
            e.error[0].x.hypot(e.error[0].y)
        };
        // Epoch t is scored before the ranges of time t: 2 s is after the first three ranges.
        println!(
            "iterations {iterations:>2}: horizontal error after the first ranges {:8.3} m, after all nine {:8.3} m",
            at(2.0),
            at(4.0)
        );
        results.push((at(2.0), at(4.0)));
    }
    // Measured: 5.78 m -> 5.54 m after the first three ranges, 0.249 m -> 0.204 m after nine
    // (each range is its own scalar update, so relinearising helps less than in a joint
    // update). Iterations must reduce both.
    let (single, iterated) = (results[0], results[3]);
    assert!(
        iterated.0 < 0.97 * single.0,
        "first ranges: {single:?} vs {iterated:?}"
    );
    assert!(
        iterated.1 < 0.9 * single.1,
        "all nine: {single:?} vs {iterated:?}"
    );
}

#[test]
fn a_24_hour_mission_keeps_the_covariance_and_attitude_healthy() {
    let s = parse(
        "seed = 24\nduration_s = 86400.0\nmax_substep_s = 0.05\n[initial]\nlat_deg = 70.0\nlon_deg = 179.0\nh_m = -100.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 80.0\nv_n_mps = [0.3, 1.8, 0.0]\n[[segment]]\nduration_s = 43200.0\n[[segment]]\nduration_s = 120.0\nomega_lb_b_deg_s = [0.0, 0.0, 1.5]\n[imu]\nspec = \"nav-grade-imu\"\nrate_hz = 10.0\n[[sensor]]\nname = \"dvl\"\nspec = \"dvl-600khz\"\n[[sensor]]\nname = \"depth\"\nspec = \"pressure-depth\"\ntiming = { rate_hz = 0.2 }\n[[sensor]]\nname = \"usbl\"\nspec = \"usbl\"\ntiming = { rate_hz = 0.01 }\n",
    );
    let cfg = FilterConfig::matching(&s, sigmas());
    let r = run_opts(
        &s,
        &cfg,
        24,
        RunOptions {
            gate: true,
            every_s: 600.0,
            smooth: true,
            ..RunOptions::default()
        },
    )
    .unwrap();
    let (asym, min_eig) = r.covariance_health;
    println!(
        "24 h: largest |P - P^T| / max |P| before symmetrisation {asym:e}, smallest eigenvalue {min_eig:e}, orthonormality {:e}, {:.2} % within 3 sigma",
        r.orthonormality,
        within_3_sigma(&r.epochs) * 100.0
    );
    // The asymmetry the products left before each symmetrisation (a tautology if measured
    // after it): rounding of n-by-n products is ~ n eps of the largest element (27 states:
    // ~6e-15); a wrong product (Phi P Phi, a one-sided gain term) leaves orders more.
    assert!(
        asym < 1e-13,
        "relative asymmetry before symmetrisation {asym:e}"
    );
    assert!(min_eig > 0.0, "smallest eigenvalue {min_eig}");
    assert!(
        r.orthonormality < 1e-12,
        "orthonormality {}",
        r.orthonormality
    );
    assert!(within_3_sigma(&r.epochs) >= 0.98);
    // The smoother over the whole day: every point positive definite (an error otherwise), no
    // smoothed sigma above the filter's at the same point, consistent, and no worse than the
    // filter in horizontal RMS.
    let rms = |epochs: &[aidnav_core::montecarlo::harness::Epoch]| {
        (epochs
            .iter()
            .map(|e| e.error[0][0].powi(2) + e.error[0][1].powi(2))
            .sum::<f64>()
            / epochs.len() as f64)
            .sqrt()
    };
    let (rms_f, rms_s) = (rms(&r.epochs), rms(&r.smoothed));
    println!(
        "24 h smoothed: {} points, {:.2} % within 3 sigma, horizontal RMS {rms_s:.2} m (filter {rms_f:.2} m), largest smoothed sigma excess {:e}",
        r.smoothed.len(),
        within_3_sigma(&r.smoothed) * 100.0,
        r.smoothed_excess
    );
    assert_eq!(r.smoothed.len(), r.epochs.len());
    assert!(r.smoothed_excess <= 1e-9, "{}", r.smoothed_excess);
    assert!(within_3_sigma(&r.smoothed) >= 0.98);
    assert!(rms_s <= rms_f, "smoothed {rms_s} m, filter {rms_f} m");
}

/// An independent construction of the state `x = x^ (+) dx` for the Jacobian test, sharing no
/// code with `error_state::inject`: the horizontal error moved through latitude and longitude
/// with the WGS-84 radii of curvature written out here, the new frame built from the new
/// n-vector with the same wander angle, velocity and attitude carried through E.
fn perturbed_independently(
    nav: &aidnav_core::strapdown::NavState,
    dp: Vector3<f64>,
    dv: Vector3<f64>,
    psi: Vector3<f64>,
) -> aidnav_core::strapdown::NavState {
    use aidnav_core::frames::{Rot, Vec3};
    use aidnav_core::nvector::{Position, c_el_from_n_and_wander};
    let (a, f) = (6_378_137.0_f64, 1.0 / 298.257_223_563);
    let e2 = f * (2.0 - f);
    let (lat, lon) = nav.position().lat_lon();
    let w = (1.0 - e2 * lat.sin().powi(2)).sqrt();
    let (r_n, r_e) = (a * (1.0 - e2) / w.powi(3), a / w);
    // L -> N is a rotation about down by the wander angle.
    let wander = nav.wander();
    let (north, east) = (
        wander.cos() * dp.x - wander.sin() * dp.y,
        wander.sin() * dp.x + wander.cos() * dp.y,
    );
    let lat2 = lat + north / (r_n + nav.h);
    let lon2 = lon + east / ((r_e + nav.h) * lat.cos());
    let pos = Position::from_lat_lon(lat2, lon2, nav.h - dp.z).unwrap();
    let c_el2 = c_el_from_n_and_wander(&pos.n_eb_e, wander);
    let v_e = nav.c_el * (nav.v_eb_l + Vec3::from_vector(dv));
    let psi_e = nav.c_el * Vec3::from_vector(psi);
    let c_eb = Rot::<aidnav_core::E, aidnav_core::B>::try_from_matrix(
        aidnav_core::rotation::exp_so3(psi_e.vector()) * nav.c_eb().matrix(),
        1e-9,
    )
    .unwrap();
    aidnav_core::strapdown::NavState {
        t: nav.t,
        c_el: c_el2,
        h: pos.h,
        v_eb_l: c_el2.transpose() * v_e,
        c_lb: c_el2.transpose() * c_eb,
    }
}

/// Every measurement model's Jacobian against finite differences of its prediction, at a
/// tilted, turning, moving state, with every kind of sensor error state (biases, DVL and
/// odometer scale factors, mounting misalignments of the DVL, the non-holonomic constraint and
/// the odometer, lever-arm errors, gyro bias and scale for the zero-angular-rate update). The perturbed states come from
/// [`perturbed_independently`], not from the filter's own correction, so a wrong convention
/// in `inject` or a wrong Jacobian both fail.
#[test]
fn measurement_jacobians_match_finite_differences() {
    use aidnav_core::dataset::records::MeasValue;
    use aidnav_core::filter::Filter;
    use aidnav_core::filter::models::{LinPoint, prepare};
    use aidnav_core::frames::Vec3;
    use aidnav_core::rotation::Euler;
    use aidnav_core::strapdown::{ImuIncrement, NavState};
    use nalgebra::DVector;
    use std::borrow::Cow;
    let s = alone(
        "[[sensor]]\nname = \"fix\"\nkind = \"position\"\nsigma_m = 1.0\nheight_sigma_m = 1.0\nlever_arm_b_m = [1.0, -0.5, 2.0]\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"depth\"\nkind = \"depth\"\nsigma_m = 0.1\nbias_m = 0.3\nlever_arm_b_m = [1.0, 0.5, -2.0]\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"baro\"\nkind = \"height\"\nsigma_m = 0.1\nbias_m = 0.3\nlever_arm_b_m = [-1.0, 0.5, 2.0]\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"dvl\"\nkind = \"dvl\"\nsigma_mps = 0.01\nscale_factor_ppm = 3000.0\nbias_mps = [0.01, 0.0, 0.0]\nlever_arm_b_m = [0.5, 0.2, 0.3]\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"compass\"\nkind = \"heading\"\nsigma_deg = 1.0\nbias_deg = 2.0\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"zupt\"\nkind = \"zupt\"\nsigma_mps = 0.01\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"lbl\"\nkind = \"range\"\nsigma_m = 0.3\nbias_m = 0.2\nlever_arm_b_m = [0.3, 0.4, 1.5]\ntransponder = { lat_deg = 63.002, lon_deg = 10.004, h_m = -80.0 }\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"gnss-vel\"\nkind = \"velocity\"\nsigma_mps = 0.05\nvertical_sigma_mps = 0.1\nlever_arm_b_m = [0.4, -0.3, -1.2]\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"nhc\"\nkind = \"nhc\"\nsigma_mps = 0.1\nlever_arm_b_m = [-1.5, 0.2, 0.6]\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"odo\"\nkind = \"odometer\"\nsigma_mps = 0.02\nscale_factor_ppm = 5000.0\nlever_arm_b_m = [-1.4, 0.8, 0.5]\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"zaru\"\nkind = \"zaru\"\nsigma_deg_per_s = 0.01\ntiming = { rate_hz = 1.0 }\n",
        true,
    );
    let mut cfg = FilterConfig::matching(&s, sigmas());
    // Gyro bias and scale states for the zero-angular-rate model's columns.
    cfg.imu.gyro_bias_sigma = cfg.imu.gyro_bias_sigma.max(1e-4);
    cfg.imu.gyro_scale_sigma = cfg.imu.gyro_scale_sigma.max(1e-3);
    // Every optional sensor state: lever-arm errors of the fix, the DVL and the range
    // sensor, the DVL's mounting misalignment.
    for i in [0, 3, 6, 7, 8, 9] {
        cfg.sensors[i].lever_arm_sigma_m = 0.1;
    }
    for i in [3, 8, 9] {
        cfg.sensors[i].mounting_sigma_rad = 0.01;
    }
    let nav = NavState::new(
        0.0,
        s.trajectory.position,
        Vec3::new(1.2, -0.7, 0.1),
        Euler::from_deg(5.0, -8.0, 130.0),
        0.4,
    );
    let mut f = Filter::new(nav, cfg);
    // One step so that the filter has a turn rate (DVL lever arm term).
    f.propagate(&ImuIncrement {
        dtheta_ib_b: Vec3::new(0.0, 0.0, 0.001),
        dv_ib_b: Vec3::new(0.0, 0.0, -0.0981),
        dt: 0.01,
    })
    .unwrap();
    let l = f.layout().clone();
    let n = l.n();
    // Non-zero estimates of every sensor state, so that their Jacobian columns are exercised
    // away from zero.
    let mut est0 = f.estimates().clone();
    for i in l.additive() {
        est0[i] = 1e-3 * (1.0 + i as f64 * 0.37).sin();
    }
    let values = [
        MeasValue::Position {
            n_e: f.nav().position().n_eb_e.into_vector(),
            h: 0.0,
            sigma_horizontal_m: 1.0,
            sigma_height_m: Some(1.0),
        },
        MeasValue::Depth {
            depth_m: 30.0,
            sigma_m: 0.1,
        },
        MeasValue::Height {
            h_m: -30.0,
            sigma_m: 0.1,
        },
        MeasValue::Dvl {
            v_b: Vector3::new(1.0, 0.0, 0.0),
            sigma_mps: 0.01,
        },
        MeasValue::Heading {
            heading_rad: 2.0,
            sigma_rad: 0.01,
        },
        MeasValue::Zupt { sigma_mps: 0.01 },
        MeasValue::Range {
            range_m: 300.0,
            sigma_m: 0.3,
        },
        MeasValue::Velocity {
            v_n: Vector3::new(1.0, -0.5, 0.1),
            sigma_horizontal_mps: 0.05,
            sigma_vertical_mps: 0.1,
        },
        MeasValue::Nhc {
            lateral_mps: 0.0,
            vertical_mps: 0.0,
            sigma_mps: 0.1,
        },
        MeasValue::Odometer {
            speed_mps: 1.3,
            sigma_mps: 0.02,
        },
        MeasValue::Zaru {
            omega_eb_b: Vector3::zeros(),
            sigma_rad_s: 1e-4,
        },
    ];
    let nav = *f.nav();
    let at = |nav: NavState, est: DVector<f64>| LinPoint {
        nav,
        est: Cow::Owned(est),
        omega_ib_b: f.omega_ib_b(),
        layout: &l,
        at_rest: false,
    };
    let (pos, vel, att) = (l.pos.range(), l.vel.range(), l.att.range());
    let mut worst: f64 = 0.0;
    for (i, v) in values.iter().enumerate() {
        let model = prepare(&f, i, v).unwrap();
        let lin = model.linearize(&at(nav, est0.clone()));
        for j in 0..n {
            let eps = if pos.contains(&j) { 1e-2 } else { 1e-4 };
            let state_at = |sign: f64| {
                let mut d = DVector::<f64>::zeros(n);
                d[j] = sign * eps;
                let blk = |r: &std::ops::Range<usize>| {
                    Vector3::new(d[r.start], d[r.start + 1], d[r.start + 2])
                };
                let x = perturbed_independently(&nav, blk(&pos), blk(&vel), blk(&att));
                let mut e = est0.clone();
                for k in l.additive() {
                    e[k] += d[k];
                }
                (x, e)
            };
            let (xp, ep) = state_at(1.0);
            let (xm, em) = state_at(-1.0);
            // The innovation is z - h(x): its derivative is -H.
            let nu_p = model.linearize(&at(xp, ep)).innovation;
            let nu_m = model.linearize(&at(xm, em)).innovation;
            for r in 0..nu_p.len() {
                let numeric = -aidnav_core::rotation::wrap_pi(nu_p[r] - nu_m[r]) / (2.0 * eps);
                let analytic = lin.h[(r, j)];
                // ECEF rounding (~1e-9 m) over 2 eps sets the floor of the numeric derivative.
                let tol = 5e-5 + 1e-4 * numeric.abs().max(analytic.abs());
                worst = worst.max((numeric - analytic).abs() / tol);
                assert!(
                    (numeric - analytic).abs() < tol,
                    "sensor {i} ({:?}) row {r} state {j}: analytic {analytic} numeric {numeric}",
                    v.kind(),
                );
            }
        }
    }
    println!("Jacobians: worst difference {worst:.3} of its tolerance");
}

/// At rest the velocity sensors' Jacobians take the speed and turn rate at zero once a ZARU
/// or ZUPT has declared the vehicle at rest (`Filter::at_rest`), not at the estimate, whose
/// velocity there is its own error: an update of the constraint, the odometer and the DVL
/// then takes no heading variance (the Earth's-rate lever-arm term left: under 1e-6 of it) and
/// no odometer or DVL scale or mounting variance, where without the declaration the same
/// updates take some of each. The declaration holds between the epochs of a rest stream, for
/// one and a half of its interval, a lone one (2 s after the previous) only its own epoch; a
/// ZUPT declares as a ZARU does; a rejected ZARU declares nothing, and neither does a rest
/// update on a car driving straight (its velocity is not that of a vehicle at rest: 3.2 sigma
/// is, 5 sigma is not), even a ZUPT applied with the gate off.
#[test]
fn velocity_sensors_at_declared_rest_claim_no_attitude() {
    use aidnav_core::dataset::records::MeasValue;
    use aidnav_core::filter::models::prepare;
    use aidnav_core::filter::{Filter, Gate};
    use aidnav_core::frames::Vec3;
    use aidnav_core::rotation::Euler;
    use aidnav_core::strapdown::{ImuIncrement, NavState};
    let s = alone(
        "[[sensor]]\nname = \"nhc\"\nkind = \"nhc\"\nsigma_mps = 0.1\nlever_arm_b_m = [-1.5, 0.2, 0.6]\ntiming = { rate_hz = 10.0 }\n\
         [[sensor]]\nname = \"odo\"\nkind = \"odometer\"\nsigma_mps = 0.05\nscale_factor_ppm = 3000.0\nlever_arm_b_m = [-1.3, 0.8, 0.4]\ntiming = { rate_hz = 10.0 }\n\
         [[sensor]]\nname = \"dvl\"\nkind = \"dvl\"\nsigma_mps = 0.01\nscale_factor_ppm = 3000.0\nlever_arm_b_m = [0.5, 0.2, 0.3]\ntiming = { rate_hz = 10.0 }\n\
         [[sensor]]\nname = \"zaru\"\nkind = \"zaru\"\nsigma_deg_per_s = 0.01\ntiming = { rate_hz = 10.0 }\n\
         [[sensor]]\nname = \"zupt\"\nkind = \"zupt\"\nsigma_mps = 0.01\ntiming = { rate_hz = 1.0 }\n",
        false,
    );
    let mut cfg = FilterConfig::matching(&s, sigmas());
    cfg.sensors[0].mounting_sigma_rad = 0.01;
    cfg.sensors[2].mounting_sigma_rad = 0.01;
    // Standing, with a velocity estimate of a few cm/s: its error.
    let nav = NavState::new(
        0.0,
        s.trajectory.position,
        Vec3::new(0.03, -0.02, 0.01),
        Euler::from_deg(0.0, 0.0, 40.0),
        0.0,
    );
    let mut f0 = Filter::new(nav, cfg);
    let step = ImuIncrement {
        dtheta_ib_b: Vec3::new(0.0, 0.0, 0.0),
        dv_ib_b: Vec3::new(0.0, 0.0, -0.0982),
        dt: 0.01,
    };
    let steps = |f: &mut Filter, k: usize| {
        for _ in 0..k {
            f.propagate(&step).unwrap();
        }
    };
    steps(&mut f0, 10);
    let zaru = MeasValue::Zaru {
        omega_eb_b: nalgebra::Vector3::zeros(),
        sigma_rad_s: 0.01f64.to_radians(),
    };
    let update = |f: &mut Filter, sensor: usize, v: &MeasValue, gate: Gate| {
        let m = prepare(f, sensor, v).unwrap();
        f.update(&*m, gate).unwrap()
    };
    let l = f0.layout().clone();
    let heading = l.att.range().start + 2;
    let odo_scale = l.sensors[1].scale.unwrap().index();
    let dvl_scale = l.sensors[2].scale.unwrap().index();
    let mounting = l.sensors[0].mounting.unwrap().range().start + 2;
    let dvl_mounting = l.sensors[2].mounting.unwrap().range().start + 2;
    let watched = [
        ("heading", heading),
        ("odometer scale", odo_scale),
        ("DVL scale", dvl_scale),
        ("constraint mounting", mounting),
        ("DVL mounting", dvl_mounting),
    ];
    // The velocity sensors' updates at the current epoch; the share of each watched variance
    // they take.
    let taken = |f: &Filter| {
        let mut g = f.clone();
        let before: Vec<f64> = watched.iter().map(|w| g.covariance()[(w.1, w.1)]).collect();
        let v = [
            MeasValue::Nhc {
                lateral_mps: 0.0,
                vertical_mps: 0.0,
                sigma_mps: 0.1,
            },
            MeasValue::Odometer {
                speed_mps: 0.0,
                sigma_mps: 0.05,
            },
            MeasValue::Dvl {
                v_b: nalgebra::Vector3::zeros(),
                sigma_mps: 0.01,
            },
        ];
        for (i, m) in v.iter().enumerate() {
            update(&mut g, i, m, Gate::Off);
        }
        watched
            .iter()
            .zip(before)
            .map(|(w, b)| 1.0 - g.covariance()[(w.1, w.1)] / b)
            .collect::<Vec<f64>>()
    };
    assert!(!f0.at_rest(f0.nav().t));
    let free = taken(&f0);
    let mut rest = f0.clone();
    update(&mut rest, 3, &zaru, Gate::Off);
    assert!(rest.at_rest(rest.nav().t));
    let at_rest = taken(&rest);
    let e = |x: &[f64]| {
        x.iter()
            .map(|v| format!("{v:.3e}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "share of the variance taken (heading, odometer scale, DVL scale, constraint mounting, DVL mounting): estimate's speed {}; declared rest {}",
        e(&free),
        e(&at_rest)
    );
    // Measured: without the declaration 3.6e-4 of the heading variance and 3.5e-7 to 5.6e-5 of
    // the others; at rest 6.8e-8 of the heading (the Earth's rate through the lever arms) and
    // nothing of the others.
    for (k, (name, _)) in watched.iter().enumerate() {
        let (free_min, rest_max) = if k == 0 { (1e-5, 1e-6) } else { (1e-7, 1e-12) };
        assert!(
            free[k] > free_min,
            "{name}: {:.3e} taken without the declaration",
            free[k]
        );
        assert!(
            at_rest[k].abs() < rest_max,
            "{name}: {:.3e} taken at rest",
            at_rest[k]
        );
    }
    // A single declaration holds its own epoch only; a stream at 10 Hz holds between its epochs
    // for 0.15 s.
    let t1 = rest.nav().t;
    steps(&mut rest, 10);
    assert!(!rest.at_rest(rest.nav().t));
    update(&mut rest, 3, &zaru, Gate::Off);
    steps(&mut rest, 10);
    assert!(rest.at_rest(rest.nav().t), "0.1 s after the second ZARU");
    assert!(rest.at_rest(t1 + 0.1 + 0.149));
    assert!(!rest.at_rest(t1 + 0.1 + 0.151));
    // A ZARU the gate rejects (the vehicle is turning at 1 deg/s) declares nothing.
    let mut turning = f0.clone();
    let spin = MeasValue::Zaru {
        omega_eb_b: nalgebra::Vector3::new(0.0, 0.0, 1f64.to_radians()),
        sigma_rad_s: 0.01f64.to_radians(),
    };
    assert!(update(&mut turning, 3, &spin, Gate::On(16.0)).rejected);
    assert!(!turning.at_rest(turning.nav().t));
    // A car driving straight at 15 m/s: its zero angular rate passes the gate, but its velocity
    // is not that of a vehicle at rest (velocity sigma 0.05 m/s), so nothing is declared and
    // the velocity sensors keep their speed terms.
    let mut straight = Filter::new(
        NavState::new(
            0.0,
            s.trajectory.position,
            Vec3::new(15.0, 0.0, 0.0),
            Euler::from_deg(0.0, 0.0, 0.0),
            0.0,
        ),
        f0.config().clone(),
    );
    steps(&mut straight, 10);
    assert!(!update(&mut straight, 3, &zaru, Gate::On(16.0)).rejected);
    assert!(
        !straight.at_rest(straight.nav().t),
        "a straight drive at rest"
    );
    let driving = taken(&straight);
    assert!(
        driving[0] > 1e-2,
        "heading taken driving straight: {:.3e}",
        driving[0]
    );
    // Two rest updates 2 s apart (two stops, or a stray one): the second begins a new rest and
    // holds only its own epoch, not the interval between them.
    let mut stops = f0.clone();
    update(&mut stops, 3, &zaru, Gate::Off);
    steps(&mut stops, 200);
    update(&mut stops, 3, &zaru, Gate::Off);
    assert!(stops.at_rest(stops.nav().t));
    steps(&mut stops, 1);
    assert!(
        !stops.at_rest(stops.nav().t),
        "a lone rest update holds past its epoch"
    );
    // A ZUPT declares rest as a ZARU does; one applied with the gate off to the car driving
    // straight (its velocity far from rest before it) declares nothing.
    let zupt = MeasValue::Zupt { sigma_mps: 0.01 };
    let mut z = f0.clone();
    update(&mut z, 4, &zupt, Gate::Off);
    assert!(z.at_rest(z.nav().t), "a ZUPT declares rest");
    let mut wrong = straight.clone();
    assert!(!update(&mut wrong, 4, &zupt, Gate::Off).rejected);
    assert!(
        !wrong.at_rest(wrong.nav().t),
        "a ZUPT on a moving car declares rest"
    );
    // Near the bound (16.27): a velocity of 3.2 sigma (chi-square 10) is at rest, of 5 sigma
    // (25) is not.
    for (k_sigma, expect) in [(10f64.sqrt(), true), (5.0, false)] {
        let mut g = Filter::new(
            NavState::new(
                0.0,
                s.trajectory.position,
                Vec3::new(0.05 * k_sigma, 0.0, 0.0),
                Euler::from_deg(0.0, 0.0, 40.0),
                0.0,
            ),
            f0.config().clone(),
        );
        steps(&mut g, 10);
        update(&mut g, 3, &zaru, Gate::Off);
        assert_eq!(
            g.at_rest(g.nav().t),
            expect,
            "velocity at {k_sigma:.2} sigma"
        );
    }
}

/// Bad measurements and bad timing are refused with a counted reason, never reach the filter,
/// never stop the run, and never lose the sensor: a future-stamped measurement does not block
/// the later ones; a late one within the replay window is used; bad IMU samples are refused
/// and bridged.
#[test]
fn bad_measurements_are_refused_and_counted() {
    use aidnav_core::dataset::records::{ImuSample, MeasValue, Measurement, Record};
    use aidnav_core::filter::Filter;
    use aidnav_core::filter::estimator::Estimator;
    use aidnav_core::filter::models::Refusal;
    use aidnav_core::frames::Vec3;
    use aidnav_core::sim::trajectory::TrajectorySimulator;
    let mut s = alone(
        "[[sensor]]\nname = \"depth\"\nkind = \"depth\"\nsigma_m = 0.05\ntiming = { rate_hz = 1.0 }\n\
         [[sensor]]\nname = \"lbl\"\nkind = \"range\"\nsigma_m = 0.3\ntransponder = { lat_deg = 63.002, lon_deg = 10.004, h_m = -80.0 }\ntiming = { rate_hz = 1.0 }\n",
        false,
    );
    // The filter knows the range sensor but not its transponder ("unknown transponder").
    let mut cfg = FilterConfig::matching(&s, sigmas());
    cfg.sensors[1].info.transponder_e = None;
    cfg.timing.replay_window_s = 0.5;
    cfg.timing.lead_tolerance_s = 1.0;
    s.sensors.truncate(2);
    let mut sim = TrajectorySimulator::new(s.trajectory.clone(), 1e-3);
    let start = sim.truth().nav_state();
    let mut est = Estimator::new(Filter::new(start, cfg), true);
    let depth = |t: f64, d: f64, sigma: f64| {
        Record::Measurement(Measurement {
            sensor: 0,
            t,
            value: MeasValue::Depth {
                depth_m: d,
                sigma_m: sigma,
            },
        })
    };
    let good_depth = 30.0;
    est.feed(&depth(-1.0, good_depth, 0.05)).unwrap(); // before the start
    for k in 1..=200 {
        let t = k as f64 * 0.01;
        let mut inc = sim.imu_interval(t);
        if k == 140 {
            inc.dv_ib_b = Vec3::new(0.0, 0.0, -200.0); // 2000 g
        }
        if k == 141 {
            inc.dtheta_ib_b = Vec3::new(f64::NAN, 0.0, 0.0);
        }
        est.feed(&Record::Imu(ImuSample { t, inc })).unwrap();
        match k {
            50 => {
                est.feed(&depth(t, good_depth, 0.05)).unwrap();
                est.feed(&depth(t, good_depth, 0.05)).unwrap(); // duplicate
                est.feed(&depth(t - 0.1, good_depth, 0.05)).unwrap(); // late: replayed, used
            }
            60 => drop(est.feed(&depth(t, f64::NAN, 0.05)).unwrap()),
            70 => drop(est.feed(&depth(t, good_depth, 0.0)).unwrap()),
            80 => drop(est.feed(&depth(t, good_depth, -1.0)).unwrap()),
            90 => drop(est.feed(&depth(t, 1e12, 0.05)).unwrap()),
            100 => drop(
                est.feed(&Record::Measurement(Measurement {
                    sensor: 1,
                    t,
                    value: MeasValue::Range {
                        range_m: 300.0,
                        sigma_m: 0.3,
                    },
                }))
                .unwrap(),
            ),
            110 => {
                est.feed(&depth(t, f64::INFINITY, 0.05)).unwrap();
                // A second IMU sample at the same time is refused too.
                est.feed(&Record::Imu(ImuSample {
                    t,
                    inc: aidnav_core::strapdown::ImuIncrement {
                        dtheta_ib_b: Vec3::zeros(),
                        dv_ib_b: Vec3::zeros(),
                        dt: 0.01,
                    },
                }))
                .unwrap();
            }
            120 => drop(est.feed(&depth(t + 5.0, good_depth, 0.05)).unwrap()), // future
            130 => drop(est.feed(&depth(t - 0.7, good_depth, 0.05)).unwrap()), // too late
            150 => drop(est.feed(&depth(t, good_depth, 0.05)).unwrap()),
            _ => {}
        }
    }
    est.finish().unwrap();
    let d = &est.stats[0];
    let count = |r: Refusal| *d.refused.get(&r).unwrap_or(&0);
    println!(
        "depth: used {} (late {}), refused {:?}; range refused {:?}; IMU {:?}",
        d.used, d.late, d.refused, est.stats[1].refused, est.imu
    );
    assert_eq!(d.used, 3, "the two good depths and the late one are used");
    assert_eq!(d.late, 1);
    assert_eq!(count(Refusal::BeforeStart), 1);
    assert_eq!(count(Refusal::Duplicate), 1);
    assert_eq!(count(Refusal::NotFinite), 2);
    assert_eq!(count(Refusal::BadSigma), 2);
    assert_eq!(count(Refusal::Absurd), 1);
    assert_eq!(count(Refusal::Future), 1);
    assert_eq!(count(Refusal::TooLate), 1);
    assert_eq!(
        *est.stats[1]
            .refused
            .get(&Refusal::UnknownTransponder)
            .unwrap(),
        1
    );
    assert_eq!(est.imu.refused_order, 1);
    assert_eq!(est.imu.refused_bad, 2);
    assert_eq!(est.imu.samples, 198);
    assert_eq!((est.imu.gaps, est.imu.bridged_steps), (1, 2));
    // The navigation clock is the stamps' (no lost time) and the filter is healthy.
    assert_eq!(est.filter().nav().t, 2.0);
    let (_, eig) = est.filter().covariance_health();
    assert!(eig > 0.0);
    assert!(est.filter().nav().position().h.is_finite());
}
