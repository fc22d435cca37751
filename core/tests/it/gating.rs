//! Gating that recovers: a filter whose covariance is honest accepts the first fix after an
//! outage; a wild point is still rejected, and so are three in a row; a filter that has
//! diverged (and so rejects every fix) recovers, by replay with the gate open and fading, and
//! says so; a recovery by replay equals the ungated run where it should and keeps the
//! smoother's link across an outage.

use super::common::{filter_from_truth, parse, simulate};
use aidnav_core::dataset::records::{MeasValue, Record};
use aidnav_core::filter::estimator::{
    Estimator, EstimatorOptions, Event, Final, MeasurementVerdict, Verdict,
};
use aidnav_core::filter::settings::{DEFAULT_INITIAL, EstimatorSettings};
use aidnav_core::filter::{FilterConfig, InitialSigmas};
use aidnav_core::montecarlo::harness::{Epoch, RunOptions, RunResult, run_opts};
use aidnav_core::montecarlo::{McOptions, monte_carlo};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::{Scenario, Source};
use aidnav_core::stats::averaged_chi2_bounds;
use aidnav_core::strapdown::NavState;

/// 600 s of a land vehicle at 10 m/s with turns, tactical IMU, 1 Hz GNSS (1.5 m) with 60 s
/// outages from 120 s, 300 s and 480 s.
const OUTAGES: &str = "seed = 60\nduration_s = 600.0\n[initial]\nlat_deg = 45.0\nlon_deg = 7.0\nh_m = 300.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 20.0\nv_n_mps = [9.397, 3.420, 0.0]\n\
         [[segment]]\nduration_s = 100.0\n[[segment]]\nduration_s = 30.0\nomega_lb_b_deg_s = [0.0, 0.0, 3.0]\n[[segment]]\nduration_s = 150.0\n[[segment]]\nduration_s = 40.0\nomega_lb_b_deg_s = [0.0, 0.0, -3.0]\n[[segment]]\nduration_s = 280.0\n\
         [imu]\nspec = \"tactical-mems-imu\"\n\
         [[sensor]]\nname = \"gnss\"\nspec = \"gnss\"\ntiming = { intervals = [\n  { start_s = 0.0, end_s = 120.0, rate_hz = 1.0 },\n  { start_s = 120.0, end_s = 180.0, rate_hz = 0.0 },\n  { start_s = 180.0, end_s = 300.0, rate_hz = 1.0 },\n  { start_s = 300.0, end_s = 360.0, rate_hz = 0.0 },\n  { start_s = 360.0, end_s = 480.0, rate_hz = 1.0 },\n  { start_s = 480.0, end_s = 540.0, rate_hz = 0.0 },\n  { start_s = 540.0, end_s = 600.001, rate_hz = 1.0 },\n] }\n";

fn outages() -> Scenario {
    parse(OUTAGES)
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
/// drifts from the fixes until the gate rejects them; at the fourth fix still above the gate
/// the recovery runs the filter again from the first rejected one with the gate open, and
/// that fourth fix, still above the gate after the three plain updates, inflates the
/// covariance; the fading follows. Within 60 s of the first recovery (the fix that asked for
/// it) the horizontal error is inside 3 sigma and the NIS of the fixes after it inside its
/// 95 % bounds; every recovery counted, and by replay.
#[test]
fn a_diverged_gated_filter_recovers_within_60_s() {
    let r = paper_run("paper-sec321", true);
    let st = &r.stats[2];
    let first = *st.recoveries.first().expect("a recovery");
    assert_eq!(st.recovery_replays as usize, st.recoveries.len());
    assert!(st.recovery_inflations >= 1, "the re-run's end inflated");
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::Recovered { sensor: 2, to_t, .. } if *to_t == first))
    );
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

/// The `outages` scenario with a filter that believes its IMU ten times better than it is
/// (every noise and bias figure of the model divided by 10): after an outage its covariance
/// has grown too little, the gate rejects the returning fixes, and the recovery starts.
fn overconfident(s: &Scenario) -> FilterConfig {
    let mut cfg = FilterConfig::matching(s, sigmas());
    let m = &mut cfg.imu;
    for x in [
        &mut m.gyro_arw,
        &mut m.accel_vrw,
        &mut m.gyro_bias_sigma,
        &mut m.gyro_gm.0,
        &mut m.accel_bias_sigma,
        &mut m.accel_gm.0,
        &mut m.gyro_scale_sigma,
        &mut m.accel_scale_sigma,
    ] {
        *x /= 10.0;
    }
    cfg
}

fn horizontal_error(e: &Epoch) -> f64 {
    e.error[0].x.hypot(e.error[0].y)
}

/// `records` of scenario `s` estimated by `cfg` from the initial error of `s.seed`: the final
/// stream's output points (at `rate_hz`), the estimator and its real-time events.
fn drive(
    s: &Scenario,
    cfg: &FilterConfig,
    records: &[Record],
    gate: bool,
    rate_hz: f64,
) -> (Vec<(f64, NavState)>, Estimator, Vec<Event>) {
    let mut f = filter_from_truth(s, cfg, s.seed);
    f.enable_log();
    let mut est = Estimator::with_options(
        f,
        EstimatorOptions {
            gate,
            ..EstimatorOptions::smoothing(rate_hz)
        },
    );
    let mut out = Vec::new();
    let mut take = |est: &mut Estimator| {
        for it in est.take_final() {
            if let Final::Output { nav, .. } = it {
                out.push((nav.t, nav));
            }
        }
    };
    let mut events = Vec::new();
    for r in records {
        events.extend(est.feed(r).unwrap());
        take(&mut est);
    }
    events.extend(est.finish().unwrap());
    take(&mut est);
    (out, est, events)
}

/// The `outages` scenario with `seed`, estimated by the overconfident filter.
fn final_outputs(s: &Scenario, seed: u64, gate: bool) -> (Vec<(f64, NavState)>, Estimator) {
    let mut s = s.clone();
    s.seed = seed;
    let cfg = overconfident(&s);
    let (out, est, _) = drive(&s, &cfg, &simulate(&s), gate, 1.0);
    (out, est)
}

/// Three wild fixes in a row (60 m too high, against a 3 m height sigma), then good ones,
/// with the honest filter: the three stay rejected and no recovery starts, since the fix
/// after them passes the gate on its own (a recovery asked for at the fourth rejection
/// without looking at the fourth fix would re-run with the wild points taken as updates).
#[test]
fn three_wild_fixes_in_a_row_stay_rejected() {
    let s = outages();
    let cfg = FilterConfig::matching(&s, sigmas());
    let mut records = simulate(&s);
    let wild = [60.0, 61.0, 62.0];
    let mut hit = 0;
    for r in &mut records {
        if let Record::Measurement(m) = r
            && m.sensor == 0
            && wild.contains(&m.t)
            && let MeasValue::Position { h, .. } = &mut m.value
        {
            *h += 60.0;
            hit += 1;
        }
    }
    assert_eq!(hit, 3);
    let (_, est, _) = drive(&s, &cfg, &records, true, 1.0);
    let st = &est.stats[0];
    println!(
        "three wild fixes at {wild:?}: rejected {:?}, recoveries {:?}",
        st.gated_times, st.recoveries
    );
    assert_eq!(st.gated_times, wild.to_vec());
    assert!(st.recoveries.is_empty());
}

/// A recovery by replay runs the filter again from the first rejected fix with the gate
/// open: the three rejected fixes become plain updates, so up to the fix that asked for the
/// recovery (which may then inflate the covariance) the final stream equals, bit for bit, that
/// of a run that took every fix on time with no gate at all. Fails if the re-run starts after
/// the first rejected fix, if a rejected fix is left out or applied twice, or if anything of
/// the rejected first pass leaks into the re-run (a re-run from an earlier checkpoint gives
/// the same bits, and is not a defect).
#[test]
fn a_recovery_by_replay_takes_the_rejected_fixes_as_if_on_time() {
    let s = outages();
    // The comparison with the ungated run holds only for a run whose every rejection was
    // re-weighed by a recovery: the first such seed from 1 (a fix rejected as a wild point
    // elsewhere, as seed 7's at 97 s, makes the two runs differ from there on).
    let (seed, (gated, est)) = (1..=10)
        .map(|seed| (seed, final_outputs(&s, seed, true)))
        .find(|(_, (_, e))| e.stats[0].gated_times.is_empty() && !e.stats[0].recoveries.is_empty())
        .expect("a seed among 1..=10 whose only rejections are recovered");
    let (open, est_open) = final_outputs(&s, seed, false);
    let st = &est.stats[0];
    println!(
        "overconfident filter, seed {seed}, gated: {} fixes used, none rejected in the end, recoveries by replay from {:?} ({} of {})",
        st.used,
        st.recoveries,
        st.recovery_replays,
        st.recoveries.len()
    );
    assert_eq!(st.recovery_replays as usize, st.recoveries.len());
    assert_eq!(st.used, est_open.stats[0].used, "every fix used in the end");
    // The recovery's time is the fix that asked for it, three after the first rejected one.
    let asked = st.recoveries[0];
    assert!([183.0, 363.0, 543.0].contains(&asked), "{asked}");
    // Plain updates at asked - 3, - 2, - 1 (1 Hz fixes); the outputs before the fix at
    // `asked` hold them.
    let mut compared = 0;
    for ((ta, a), (tb, b)) in gated.iter().zip(&open) {
        assert_eq!(ta, tb);
        if *ta >= asked - 1e-9 {
            break;
        }
        assert_eq!(a, b, "at {ta} s");
        compared += 1;
    }
    assert!(compared as f64 >= asked - 1.0, "{compared} points compared");
}

/// The same overconfident filter, smoothed: with the recovery by replay the smoother carries
/// the fixes after each outage back into it; with the old recovery (the covariance inflated
/// at the fix that ends the rejections, `recovery_window_s = 0`) the inflation cuts that link.
/// Bar: the RMS over the recovered outages of each one's largest smoothed horizontal error at
/// most half the inflation's.
#[test]
fn a_recovery_by_replay_keeps_the_smoothers_link_across_the_outage() {
    let s = outages();
    let run = |window: f64| {
        let mut cfg = overconfident(&s);
        cfg.timing.recovery_window_s = window;
        run_opts(
            &s,
            &cfg,
            7,
            RunOptions {
                gate: true,
                every_s: 1.0,
                smooth: true,
                ..RunOptions::default()
            },
        )
        .unwrap()
    };
    let (replay, inflate) = (run(60.0), run(0.0));
    let returns: Vec<f64> = inflate.stats[0]
        .recoveries
        .iter()
        .map(|t| {
            [180.0, 360.0, 540.0]
                .into_iter()
                .filter(|r| r <= t)
                .fold(0.0, f64::max)
        })
        .collect();
    assert!(!returns.is_empty(), "no recovery: the case tests nothing");
    let drift = |r: &RunResult| {
        let worst: Vec<f64> = returns
            .iter()
            .map(|ret| {
                r.smoothed
                    .iter()
                    .filter(|e| e.t > ret - 60.0 && e.t < *ret)
                    .map(horizontal_error)
                    .fold(0.0, f64::max)
            })
            .collect();
        let rms = (worst.iter().map(|x| x * x).sum::<f64>() / worst.len() as f64).sqrt();
        (worst, rms)
    };
    let (a, b) = (drift(&replay), drift(&inflate));
    println!(
        "overconfident filter, smoothed, outages ending at {returns:?}: largest horizontal error by replay {:?} (RMS {:.2} m), by inflation {:?} (RMS {:.2} m)",
        a.0, a.1, b.0, b.1
    );
    let st = &replay.stats[0];
    println!(
        "  recoveries by inflation at {:?}; with the replay at {:?} ({} by replay)",
        inflate.stats[0].recoveries, st.recoveries, st.recovery_replays
    );
    assert!(!st.recoveries.is_empty());
    assert_eq!(st.recovery_replays as usize, st.recoveries.len());
    assert!(a.1 <= 0.5 * b.1, "{} m against {} m", a.1, b.1);
}

/// GNSS velocity at the `outages` scenario's fix times, with the first two of the fixes' three
/// outages.
const GNSS_VELOCITY: &str = "[[sensor]]\nname = \"gnss-velocity\"\nkind = \"velocity\"\nsigma_mps = 0.05\nvertical_sigma_mps = 0.1\ntiming = { intervals = [\n  { start_s = 0.0, end_s = 120.0, rate_hz = 1.0 },\n  { start_s = 120.0, end_s = 180.0, rate_hz = 0.0 },\n  { start_s = 180.0, end_s = 300.0, rate_hz = 1.0 },\n  { start_s = 300.0, end_s = 360.0, rate_hz = 0.0 },\n  { start_s = 360.0, end_s = 600.001, rate_hz = 1.0 },\n] }\n";

/// The recoveries by replay among `events`: (sensor, time of the measurement that asked).
fn recoveries(events: &[Event]) -> Vec<(u16, f64)> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Recovered { sensor, to_t, .. } => Some((*sensor, *to_t)),
            _ => None,
        })
        .collect()
}

/// The `outages` scenario with GNSS velocity beside the fixes (the same times) and the
/// overconfident IMU model, gated: the recoveries by replay report every measurement once and
/// every real-time row once, in time order, though a recovery is asked for in the middle of
/// an epoch's measurements (other sensors' before and after it at the same time, in both
/// sensor orders, and an output row after them): what the record did after the request is
/// undone before the re-run reports it again, and what it did before is not reported again.
/// Fails if a re-run's events or rows are added to the first pass's, or if a row the record
/// emitted after the request is dropped without the re-run emitting it again.
#[test]
fn a_recovery_by_replay_reports_each_measurement_and_row_once() {
    let velocity = GNSS_VELOCITY;
    // A loose velocity (5 m/s, never rejected) first, so that a sensor before the one that
    // asks is applied and reported at the same epoch before the request; then both orders of
    // the fix and the velocity.
    let loose = velocity
        .replace("gnss-velocity", "loose-velocity")
        .replace("sigma_mps = 0.05", "sigma_mps = 5.0")
        .replace("vertical_sigma_mps = 0.1", "vertical_sigma_mps = 5.0");
    let (head, fix) = OUTAGES.split_at(OUTAGES.find("[[sensor]]").unwrap());
    for (order, text) in [
        ("fix, velocity", format!("{head}{loose}{fix}{velocity}")),
        ("velocity, fix", format!("{head}{loose}{velocity}{fix}")),
    ] {
        let s = parse(&text);
        let cfg = overconfident(&s);
        // Each epoch's measurements stamped 5 ms after an IMU sample and delivered before the
        // next: they wait for it and are applied inside that sample's interval, in sensor
        // order, and with output rows at 200 Hz the row at their time follows them, all in
        // the record that asks for the recovery.
        let mut records = simulate(&s);
        for r in &mut records {
            if let Record::Measurement(m) = r {
                m.t += 0.005;
            }
        }
        records.sort_by(|a, b| {
            a.t()
                .total_cmp(&b.t())
                .then(matches!(a, Record::Imu(_)).cmp(&matches!(b, Record::Imu(_))))
        });
        let (outputs, est, events) = drive(&s, &cfg, &records, true, 200.0);
        let recoveries = recoveries(&events);
        let mut seen = std::collections::BTreeSet::new();
        let mut rows = Vec::new();
        for e in &events {
            match e {
                Event::Measurement(v) => {
                    assert!(
                        seen.insert((v.sensor, v.t.to_bits())),
                        "{order}: {v:?} reported twice"
                    );
                }
                Event::Row(r) => rows.push(r.nav.t),
                _ => {}
            }
        }
        let total: u64 = est.stats.iter().map(|x| x.used + x.refused_total()).sum();
        println!(
            "outages with GNSS velocity ({order}), overconfident IMU model: recoveries by replay (sensor, time) {recoveries:?}, {} measurements reported, {total} in the final stream; {} rows",
            seen.len(),
            rows.len()
        );
        assert!(
            !recoveries.is_empty(),
            "no recovery: the case tests nothing"
        );
        assert_eq!(seen.len() as u64, total, "every measurement reported once");
        assert!(rows.windows(2).all(|w| w[1] > w[0]), "rows once, in order");
        assert_eq!(rows.len(), outputs.len(), "a row for every output point");
    }
}

/// Without replay (`replay_window_s = 0`, the recovery's window kept) a measurement that comes
/// after another sensor's at the same epoch, though before it in sensor order, is applied as
/// it comes: the fix after the velocity here. When that fix asks for a recovery, the velocity
/// at its epoch was applied and reported before the request; the re-run must not report it
/// again. Fails if a re-run reports what an out-of-order arrival had reported already.
#[test]
fn without_replay_a_recovery_reports_an_out_of_order_epoch_once() {
    let velocity = GNSS_VELOCITY;
    // A loose velocity (5 m/s, never rejected) after the fix in sensor order, so that the fix
    // is the sensor that asks for the recoveries.
    let loose = velocity
        .replace("sigma_mps = 0.05", "sigma_mps = 5.0")
        .replace("vertical_sigma_mps = 0.1", "vertical_sigma_mps = 5.0");
    let s = parse(&format!("{OUTAGES}{loose}"));
    let mut cfg = overconfident(&s);
    cfg.timing.replay_window_s = 0.0;
    // Each epoch's measurements after its IMU sample, in the reverse of the sensor order.
    let mut records = simulate(&s);
    let key = |r: &Record| match r {
        Record::Measurement(m) => (1, u16::MAX - m.sensor),
        _ => (0, 0),
    };
    records.sort_by(|a, b| a.t().total_cmp(&b.t()).then(key(a).cmp(&key(b))));
    let (_, est, events) = drive(&s, &cfg, &records, true, 1.0);
    let recoveries = recoveries(&events);
    let mut seen = std::collections::BTreeSet::new();
    let mut twice = Vec::new();
    for e in &events {
        if let Event::Measurement(v) = e
            && !seen.insert((v.sensor, v.t.to_bits()))
        {
            twice.push((v.sensor, v.t));
        }
    }
    let total: u64 = est.stats.iter().map(|x| x.used + x.refused_total()).sum();
    println!(
        "outages with GNSS velocity, no replay, each epoch in reverse sensor order: recoveries (sensor, time) {recoveries:?}; {} measurements reported, {total} in the final stream, reported twice {twice:?}",
        seen.len()
    );
    assert!(
        recoveries.iter().any(|r| r.0 == 0),
        "no recovery asked by the fix: the case tests nothing"
    );
    assert!(twice.is_empty(), "reported twice: {twice:?}");
    assert_eq!(seen.len() as u64, total, "every measurement reported once");
}

/// The outages with the overconfident IMU model, every fix delivered 1.5 s late and a loose
/// GNSS velocity on time: each fix is replayed with the velocities after it, and a fix that
/// asks for a gate recovery asks inside its own replay, whose recovery then re-reports from it
/// on, the velocities after it included. A replay marker's `verdicts` counts the measurement
/// events of its re-run and of those recoveries (counted once the record's feed is over), so
/// [`aidnav_core::filter::estimator::reapplied`], what the live aiding process marks and
/// leaves uncounted, leaves each measurement's first verdict exactly once, as many as the
/// final stream has. Fails if the count is taken before the recoveries (each recovery inside
/// a replay then passes one re-applied verdict off as new: a review found it).
#[test]
fn a_recovery_inside_a_replay_is_counted_in_it() {
    use aidnav_core::filter::estimator::reapplied;
    // A loose velocity (5 m/s, never rejected) on time beside the late fixes: the replay of a
    // fix 1.5 s late re-applies the velocities after it, and when the fix asks for a recovery
    // its re-report has them after the asker.
    let loose = GNSS_VELOCITY
        .replace("gnss-velocity", "loose-velocity")
        .replace("sigma_mps = 0.05", "sigma_mps = 5.0")
        .replace("vertical_sigma_mps = 0.1", "vertical_sigma_mps = 5.0");
    let s = parse(&format!("{OUTAGES}{loose}"));
    let cfg = overconfident(&s);
    let mut keyed: Vec<(f64, Record)> = simulate(&s)
        .into_iter()
        .map(|r| match r {
            Record::Measurement(m) if m.sensor == 0 => (m.t + 1.5, r),
            _ => (r.t(), r),
        })
        .collect();
    keyed.sort_by(|a, b| {
        a.0.total_cmp(&b.0)
            .then(matches!(b.1, Record::Imu(_)).cmp(&matches!(a.1, Record::Imu(_))))
    });
    let mut f = filter_from_truth(&s, &cfg, s.seed);
    f.enable_log();
    let mut est = Estimator::with_options(
        f,
        EstimatorOptions {
            gate: true,
            ..EstimatorOptions::smoothing(1.0)
        },
    );
    let (mut replays, mut inside) = (0, 0);
    let mut first = std::collections::BTreeMap::new();
    let mut feeds = Vec::new();
    for (_, r) in &keyed {
        feeds.push(est.feed(r).unwrap());
    }
    feeds.push(est.finish().unwrap());
    for events in &feeds {
        let mut in_replay = false;
        for (e, again) in events.iter().zip(reapplied(events)) {
            match e {
                Event::Replayed { .. } => {
                    replays += 1;
                    in_replay = true;
                }
                Event::Recovered { .. } if in_replay => inside += 1,
                Event::Measurement(v) if !again => {
                    *first.entry((v.sensor, v.t.to_bits())).or_insert(0) += 1;
                }
                _ => {}
            }
        }
    }
    let total: u64 = est.stats.iter().map(|x| x.used + x.refused_total()).sum();
    let twice = first.values().filter(|&&n| n > 1).count();
    println!(
        "fixes 1.5 s late, a loose velocity on time, overconfident IMU model: {replays} replays, {inside} recoveries inside one, {} first verdicts ({twice} twice), {total} in the final stream",
        first.len()
    );
    assert!(
        inside > 0,
        "no recovery inside a replay: the case tests nothing"
    );
    assert_eq!(twice, 0);
    assert_eq!(first.len() as u64, total);
}
