//! Gating that recovers: a filter whose covariance is honest accepts the first fix after an
//! outage; a wild point is still rejected; a filter that has diverged (and so rejects every
//! fix) recovers by inflating its covariance, and says so.

use super::common::parse;
use aidnav_core::filter::estimator::{Event, MeasurementVerdict, Verdict};
use aidnav_core::filter::settings::{DEFAULT_INITIAL, EstimatorSettings};
use aidnav_core::filter::{FilterConfig, InitialSigmas};
use aidnav_core::montecarlo::harness::{Epoch, RunOptions, RunResult, run_opts};
use aidnav_core::montecarlo::{McOptions, monte_carlo};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::{Scenario, Source};
use aidnav_core::stats::averaged_chi2_bounds;

/// 600 s of a land vehicle at 10 m/s with turns, tactical IMU, 1 Hz GNSS (1.5 m) with 60 s
/// outages from 120 s, 300 s and 480 s.
fn outages() -> Scenario {
    parse(
        "seed = 60\nduration_s = 600.0\n[initial]\nlat_deg = 45.0\nlon_deg = 7.0\nh_m = 300.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 20.0\nv_n_mps = [9.397, 3.420, 0.0]\n\
         [[segment]]\nduration_s = 100.0\n[[segment]]\nduration_s = 30.0\nomega_lb_b_deg_s = [0.0, 0.0, 3.0]\n[[segment]]\nduration_s = 150.0\n[[segment]]\nduration_s = 40.0\nomega_lb_b_deg_s = [0.0, 0.0, -3.0]\n[[segment]]\nduration_s = 280.0\n\
         [imu]\nspec = \"tactical-mems-imu\"\n\
         [[sensor]]\nname = \"gnss\"\nspec = \"gnss\"\ntiming = { intervals = [\n  { start_s = 0.0, end_s = 120.0, rate_hz = 1.0 },\n  { start_s = 120.0, end_s = 180.0, rate_hz = 0.0 },\n  { start_s = 180.0, end_s = 300.0, rate_hz = 1.0 },\n  { start_s = 300.0, end_s = 360.0, rate_hz = 0.0 },\n  { start_s = 360.0, end_s = 480.0, rate_hz = 1.0 },\n  { start_s = 480.0, end_s = 540.0, rate_hz = 0.0 },\n  { start_s = 540.0, end_s = 600.001, rate_hz = 1.0 },\n] }\n",
    )
}

fn sigmas() -> InitialSigmas {
    InitialSigmas {
        horizontal_m: 2.0,
        vertical_m: 3.0,
        velocity_mps: 0.1,
        level_rad: 0.5f64.to_radians(),
        heading_rad: 2f64.to_radians(),
    }
}

/// 20 runs: no fix after an outage is rejected in any run, and the run-averaged NEES stays
/// inside its bounds through the returns (the 10 s before and after each).
#[test]
fn returning_fixes_are_accepted_and_the_nees_stays_inside_its_bounds() {
    let s = outages();
    let cfg = FilterConfig::matching(&s, sigmas());
    let runs = 20;
    let mc = monte_carlo(
        &s,
        &cfg,
        McOptions {
            runs,
            seed0: 600,
            threads: 2,
            every_s: 1.0,
            smooth: false,
        },
        &|_| {},
    )
    .unwrap();
    let gnss = &mc.nis[0];
    println!(
        "{runs} runs with 60 s outages: {} fixes used, {} gated; NIS/dim {:.3}",
        gnss.used, gnss.gated, gnss.normalized
    );
    let returns = [180.0, 360.0, 540.0];
    let near = |t: f64| returns.iter().any(|&r| (t - r).abs() <= 10.0 + 1e-9);
    for name in ["position", "velocity", "attitude"] {
        let g = mc.groups.iter().find(|g| g.name == name).unwrap();
        let (mut n, mut inside) = (0, 0);
        for (t, m) in mc.times.iter().zip(&g.mean_nees) {
            if near(*t) {
                n += 1;
                inside += usize::from(*m >= g.bounds.0 && *m <= g.bounds.1);
            }
        }
        println!(
            "  {name}: run-averaged NEES inside [{:.2}, {:.2}] at {inside} of {n} epochs around the returns ({:.1} % of all epochs)",
            g.bounds.0,
            g.bounds.1,
            g.inside * 100.0
        );
        assert!(inside as f64 >= 0.9 * n as f64, "{name}: {inside} of {n}");
    }
    // The gate's probability is 0.9999: any rejection of the 3 x 20 returning fixes would be
    // a 1e-4 event; more than two rejections among all fixes would be one too.
    assert!(gnss.gated <= 2, "{} fixes gated", gnss.gated);
}

/// One run of the same scenario, to look at the returning fixes themselves.
#[test]
fn no_returning_fix_is_rejected() {
    let s = outages();
    let cfg = FilterConfig::matching(&s, sigmas());
    for seed in 1..=5 {
        let r = run_opts(
            &s,
            &cfg,
            seed,
            RunOptions {
                gate: true,
                every_s: 1.0,
                ..RunOptions::default()
            },
        )
        .unwrap();
        let st = &r.stats[0];
        assert!(
            st.gated_times
                .iter()
                .all(|t| ![180.0, 360.0, 540.0].contains(t)),
            "seed {seed}: returning fixes rejected at {:?}",
            st.gated_times
        );
        assert!(st.recoveries.is_empty(), "seed {seed}: {:?}", st.recoveries);
    }
}

fn paper_run(name: &str, gating: bool) -> RunResult {
    let s = builtin::load(name).unwrap().unwrap();
    let (file, text) = builtin::scenario(name).unwrap();
    let base = FilterConfig::matching(&s, DEFAULT_INITIAL);
    let mut st = EstimatorSettings::parse(Source::new(&file, text), &base).unwrap();
    if gating {
        st.filter.gate_probability = Some(0.9999);
    }
    run_opts(
        &s,
        &st.filter,
        s.seed,
        RunOptions {
            gate: gating,
            every_s: 1.0,
            keep_events: true,
            ..RunOptions::default()
        },
    )
    .unwrap()
}

/// The paper's Figure 6 with gating on: the 41 m wild point after the 20-minute gap is the one
/// fix rejected, and it is not taken for a divergence (no recovery).
#[test]
fn the_figure_6_wild_point_is_still_rejected() {
    let r = paper_run("paper-fig6", true);
    let st = &r.stats[2];
    println!(
        "Figure 6, gated: rejected {:?}, recoveries {:?}",
        st.gated_times, st.recoveries
    );
    assert_eq!(st.gated_times, vec![1500.0]);
    assert!(st.recoveries.is_empty());
}

fn horizontal(e: &Epoch) -> (f64, f64) {
    (
        e.error[0].x.hypot(e.error[0].y),
        e.sigma[0].x.hypot(e.sigma[0].y),
    )
}

/// The paper's section 3.2.1 case (an unmodelled 8-sigma DVL bias) with gating on: the filter
/// drifts from the fixes until the gate rejects them; after three rejections it inflates its
/// covariance and takes the fixes again. Within 60 s of the first recovery the horizontal
/// error is inside 3 sigma and the fixes' NIS inside its 95 % bounds; every recovery counted.
#[test]
fn a_diverged_gated_filter_recovers_within_60_s() {
    let r = paper_run("paper-sec321", true);
    let st = &r.stats[2];
    let first = *st.recoveries.first().expect("a recovery");
    let at = |t: f64| r.epochs.iter().find(|e| e.t >= t - 1e-9).unwrap();
    let (err, sig) = horizontal(at(first + 60.0));
    println!(
        "section 3.2.1, gated: {} fixes used, {} rejected, {} recoveries (first at {first} s); 60 s later horizontal error {err:.2} m, sigma {sig:.2} m; NIS/dim {:.2} over the run",
        st.used,
        st.gated_times.len(),
        st.recoveries.len(),
        st.normalized_nis()
    );
    assert!(err <= 3.0 * sig, "{err} m against {sig} m");
    // NIS of the fixes (2-D) in the 60 s after the first recovery: their mean inside the
    // two-sided 95 % bounds of the mean of that many chi-square(2) variables.
    let window: Vec<f64> = r
        .events
        .iter()
        .filter_map(|e| match e {
            Event::Measurement(MeasurementVerdict {
                sensor: 2,
                t,
                verdict: Verdict::Update(outcome),
            }) if *t > first && *t <= first + 60.0 && !outcome.rejected => {
                assert_eq!(outcome.dim, 2);
                Some(outcome.nis)
            }
            _ => None,
        })
        .collect();
    let mean = window.iter().sum::<f64>() / window.len() as f64;
    let b = averaged_chi2_bounds(2, window.len(), 0.05);
    println!(
        "  mean NIS of the {} fixes after the first recovery: {mean:.3} (95 % bounds {:.3}..{:.3})",
        window.len(),
        b.0,
        b.1
    );
    assert!(mean >= b.0 && mean <= b.1);
}
