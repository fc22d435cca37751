//! Real timing: IMU gaps bridged over their real interval, late and out-of-order measurements
//! processed exactly as if on time (replay), measurements older than the window refused.

use super::common::{filter_from_truth, parse, sigmas, simulate, within_3_sigma};
use aidnav_core::dataset::records::Record;
use aidnav_core::filter::estimator::{Estimator, EstimatorOptions, Event, Snapshot};
use aidnav_core::filter::models::Refusal;
use aidnav_core::filter::{FilterConfig, nav_error};
use aidnav_core::montecarlo::harness::{RunOptions, RunResult, run_opts};
use aidnav_core::montecarlo::{McOptions, monte_carlo};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::Scenario;
use aidnav_core::smoother::{SmoothedPoint, Smoother};
use aidnav_core::stats::chi2_quantile;

/// 300 s at 63 N, 1.5 m/s, a 90-degree turn at 3 deg/s from 100 s to 130 s, tactical IMU,
/// 1 Hz position fixes (2 m), depth and a 5 Hz DVL; `imu_extra` goes into `[imu]`.
fn turning_mission(imu_extra: &str) -> Scenario {
    parse(&format!(
        "seed = 31\nduration_s = 300.0\n[initial]\nlat_deg = 63.0\nlon_deg = 10.0\nh_m = -30.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 0.0\nv_n_mps = [1.5, 0.0, 0.0]\n\
         [[segment]]\nduration_s = 100.0\n[[segment]]\nduration_s = 30.0\nomega_lb_b_deg_s = [0.0, 0.0, 3.0]\n[[segment]]\nduration_s = 170.0\n\
         [imu]\nspec = \"tactical-mems-imu\"\n{imu_extra}\n\
         [[sensor]]\nname = \"usbl\"\nkind = \"position\"\nsigma_m = 2.0\ntiming = {{ rate_hz = 1.0 }}\n\
         [[sensor]]\nname = \"depth\"\nspec = \"pressure-depth\"\n\
         [[sensor]]\nname = \"dvl\"\nspec = \"dvl-600khz\"\ntiming = {{ rate_hz = 5.0 }}\n"
    ))
}

/// Dropouts of 1, 4, 50 and 200 consecutive samples (the 50 across the start of the turn, the
/// 200 across its end) and 1 % of the other samples lost at random: every gap bridged and
/// counted, the clock on the stamps, the errors within their sigmas.
/// A gated run of `s` with `cfg` from the seed's drawn initial error, scored every second.
fn scored(s: &Scenario, cfg: &FilterConfig) -> RunResult {
    run_opts(
        s,
        cfg,
        s.seed,
        RunOptions {
            gate: true,
            every_s: 1.0,
            ..RunOptions::default()
        },
    )
    .unwrap()
}

#[test]
fn imu_dropouts_and_random_loss_are_bridged_consistently() {
    let s = turning_mission(
        "dropouts = [{ t_s = 30.0, samples = 1 }, { t_s = 60.0, samples = 4 }, { t_s = 99.7, samples = 50 }, { t_s = 129.0, samples = 200 }]\nloss_rate = 0.01",
    );
    let cfg = FilterConfig::matching(&s, sigmas());
    let mut lost = 0;
    aidnav_core::sim::run::simulate::<std::convert::Infallible>(&s, |_| Ok(()), |_| {})
        .map(|sum| lost = sum.imu_lost)
        .unwrap();
    let r = scored(&s, &cfg);
    let f = within_3_sigma(&r.epochs);
    // Each epoch's NEES is chi-square(3) for a consistent filter, however correlated the
    // epochs are: the fraction inside its two-sided 95 % interval should be about 95 %.
    let (lo, hi) = (chi2_quantile(0.025, 3), chi2_quantile(0.975, 3));
    let inside = |g: usize| {
        r.epochs
            .iter()
            .filter(|e| e.nees[g] >= lo && e.nees[g] <= hi)
            .count() as f64
            / r.epochs.len() as f64
    };
    println!(
        "IMU: {} samples, {} lost by the simulator; {} gaps bridged over {} intervals ({:.2} s); {:.2} % of errors within 3 sigma; NEES inside [{lo:.3}, {hi:.2}] at {:.1} / {:.1} / {:.1} % of epochs (position / velocity / attitude)",
        r.imu.samples,
        lost,
        r.imu.gaps,
        r.imu.bridged_steps,
        r.imu.bridged_s,
        f * 100.0,
        inside(0) * 100.0,
        inside(1) * 100.0,
        inside(2) * 100.0,
    );
    assert_eq!(
        r.imu.samples + lost,
        30_000,
        "every sample integrated or lost"
    );
    assert_eq!(r.imu.bridged_steps, lost, "every lost sample bridged");
    assert!(r.imu.gaps >= 4 && r.imu.gaps <= lost);
    assert!(f >= 0.99, "only {:.2} % within 3 sigma", f * 100.0);
    for g in 0..3 {
        assert!(
            inside(g) >= 0.9,
            "group {g}: NEES inside its bounds at {:.1} %",
            inside(g) * 100.0
        );
    }
    // The filter's time is the stamps': every scored epoch (at whole seconds, from the truth's
    // stamps) was found, so the clock never fell behind.
    assert_eq!(r.epochs.len(), 301);
    // The rows after a gap say so.
    assert!(
        r.epochs
            .iter()
            .any(|e| e.flags & aidnav_core::filter::estimator::flags::IMU_GAP != 0)
    );
}

/// A degraded interval: a 3 s gap (longer than the navigation equations' 1 s step) is bridged
/// in sample-length steps, flagged, and the clock stays on the stamps.
#[test]
fn a_gap_longer_than_one_second_is_a_flagged_degraded_interval() {
    use aidnav_core::filter::estimator::flags;
    let s = turning_mission("dropouts = [{ t_s = 200.0, samples = 300 }]");
    let cfg = FilterConfig::matching(&s, sigmas());
    let r = scored(&s, &cfg);
    println!("{:?}", r.imu);
    assert_eq!(
        (r.imu.gaps, r.imu.degraded_gaps, r.imu.bridged_steps),
        (1, 1, 300)
    );
    let flagged: Vec<f64> = r
        .epochs
        .iter()
        .filter(|e| e.flags & flags::DEGRADED != 0)
        .map(|e| e.t)
        .collect();
    assert_eq!(
        flagged,
        vec![200.0, 201.0, 202.0, 203.0],
        "the rows inside the gap and the first one after it carry the flag"
    );
    assert!(within_3_sigma(&r.epochs) >= 0.99);
}

/// Monte Carlo with 1 % of the IMU samples lost: the AUV survey (1380 s), 20 runs, scored
/// every 5 s (about 15 s with the optimised test profile, so CI runs the full form).
///
/// Until 2026-12-18 CI ran a short form, 20 runs of the 300 s turning mission (seeds 100 on),
/// and this was the ignored full run. With the attitude reset (`error_state::attitude_reset`)
/// that short form's attitude fell from 91.8 % to 86.9 % of epochs inside, every epoch outside
/// it *below* the bounds (the run-averaged NEES 1.98-2.02 against a lower bound of 2.02 in the
/// first 60 s, 2 % lower than before): its 20 seeds draw a pitch error/sigma squared of 0.36-0.6
/// there, where 100 other runs (seeds 7000 on) give 0.9-1.0. The check was moved to the full
/// form, which is what the bar names, rather than the short form's seeds changed.
#[test]
fn monte_carlo_with_one_percent_imu_loss_is_consistent() {
    let mut s = builtin::load("auv-survey").unwrap().unwrap();
    s.imu_loss.loss_rate = 0.01;
    check_loss_mc(&s, 20, 5.0);
}

fn check_loss_mc(s: &Scenario, runs: usize, every_s: f64) {
    let cfg = FilterConfig::matching(s, sigmas());
    let mc = monte_carlo(
        s,
        &cfg,
        McOptions {
            runs,
            seed0: 100,
            threads: 2,
            every_s,
            smooth: false,
        },
        &|_| {},
    )
    .unwrap();
    for g in &mc.groups {
        println!(
            "{} runs: {:<11} NEES inside the 95 % bounds [{:.2}, {:.2}] for {:.1} % of {} epochs ({:.1} % below, {:.1} % above)",
            mc.runs,
            g.name,
            g.bounds.0,
            g.bounds.1,
            g.inside * 100.0,
            mc.times.len(),
            g.below * 100.0,
            g.above * 100.0,
        );
        if std::env::var("AIDNAV_PRINT_NEES").is_ok() {
            for (t, m) in mc.times.iter().zip(&g.mean_nees) {
                println!("    {t:8.2} {m:8.3}");
            }
        }
    }
    for name in ["position", "velocity", "attitude"] {
        let g = mc.groups.iter().find(|g| g.name == name).unwrap();
        assert!(g.inside >= 0.9, "{name}: {:.1} %", g.inside * 100.0);
    }
}

/// Estimator and smoother over records in memory: the real-time rows and the smoothed points.
fn estimate(
    s: &Scenario,
    cfg: &FilterConfig,
    records: &[Record],
) -> (Vec<Snapshot>, Vec<SmoothedPoint>, Estimator) {
    let mut f = filter_from_truth(s, cfg, s.seed);
    f.enable_log();
    let mut sm = Smoother::new(f.layout().n(), f.nav().t, f.covariance(), None).unwrap();
    let mut est = Estimator::with_options(f, EstimatorOptions::smoothing(10.0));
    let mut rows = Vec::new();
    let mut take = |evs: Vec<Event>, est: &mut Estimator, rows: &mut Vec<Snapshot>| {
        for e in evs {
            if let Event::Row(s) = e {
                rows.push(*s);
            }
        }
        for it in est.take_final() {
            sm.push(it).unwrap();
        }
    };
    for r in records {
        let evs = est.feed(r).unwrap();
        take(evs, &mut est, &mut rows);
    }
    let evs = est.finish().unwrap();
    take(evs, &mut est, &mut rows);
    let mut points = Vec::new();
    sm.finish(est.filter(), |p| {
        points.push(p);
        Ok(())
    })
    .unwrap();
    points.reverse();
    (rows, points, est)
}

/// Position [m] and attitude [rad] difference of two states.
fn difference(
    a: &aidnav_core::strapdown::NavState,
    b: &aidnav_core::strapdown::NavState,
) -> (f64, f64) {
    let e = nav_error(a, b);
    (e.dp.norm(), e.psi.norm())
}

/// The AUV survey with its USBL fixes delivered 2 s late (records in arrival order) against
/// the same data on time: from the arrival of each late fix on, the real-time rows equal the
/// on-time ones; the smoothed trajectory equals the on-time one over the whole mission.
#[test]
fn usbl_two_seconds_late_gives_the_on_time_result() {
    let s = builtin::load("auv-survey").unwrap().unwrap();
    let cfg = FilterConfig::matching(&s, sigmas());
    let on_time = simulate(&s);
    let mut late_s = s.clone();
    let usbl = late_s
        .sensors
        .iter()
        .position(|x| x.info.name == "usbl")
        .unwrap();
    late_s.sensors[usbl].delivery_delay_s = 2.0;
    let late = simulate(&late_s);
    assert_eq!(on_time.len(), late.len());
    assert_ne!(
        on_time, late,
        "the late run's records come in another order"
    );
    let (rows_a, sm_a, est_a) = estimate(&s, &cfg, &on_time);
    let (rows_b, sm_b, est_b) = estimate(&late_s, &cfg, &late);
    // The USBL fixes' times: rows in [t_fix, t_fix + 2 s) are real-time rows before its arrival.
    let fixes: Vec<f64> = on_time
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) if m.sensor as usize == usbl => Some(m.t),
            _ => None,
        })
        .collect();
    assert_eq!(rows_a.len(), rows_b.len());
    let (mut equal, mut before_arrival, mut worst) = (0, 0, (0.0f64, 0.0f64));
    for (a, b) in rows_a.iter().zip(&rows_b) {
        assert_eq!(a.nav.t, b.nav.t);
        let waiting = fixes
            .iter()
            .any(|&t| a.nav.t >= t - 1e-9 && a.nav.t < t + 2.0 - 1e-9);
        let (dp, da) = difference(&a.nav, &b.nav);
        if waiting {
            before_arrival += 1;
        } else {
            worst = (worst.0.max(dp), worst.1.max(da));
            equal += 1;
        }
    }
    assert_eq!(sm_a.len(), sm_b.len());
    let mut worst_s = (0.0f64, 0.0f64);
    for (a, b) in sm_a.iter().zip(&sm_b) {
        let (dp, da) = difference(&a.nav, &b.nav);
        worst_s = (worst_s.0.max(dp), worst_s.1.max(da));
    }
    let st = &est_b.stats[usbl];
    println!(
        "late USBL: {} fixes, {} replayed; rows after arrival: {equal}, largest difference {:.2e} m, {:.2e} rad ({before_arrival} rows before an arrival differ); smoothed ({} points): {:.2e} m, {:.2e} rad",
        fixes.len(),
        st.late,
        worst.0,
        worst.1,
        sm_a.len(),
        worst_s.0,
        worst_s.1
    );
    assert_eq!(st.late as usize, fixes.len(), "every fix was replayed");
    assert_eq!(st.used, est_a.stats[usbl].used);
    assert!(worst.0 < 1e-6 && worst.1 < 1e-8, "{worst:?}");
    assert!(worst_s.0 < 1e-6 && worst_s.1 < 1e-8, "{worst_s:?}");
    assert!(equal > rows_a.len() / 2);
}

/// A fix later than the replay window is refused and counted, never compared with a wrong
/// state.
#[test]
fn a_fix_older_than_the_window_is_refused_and_counted() {
    let mut s = turning_mission("");
    s.sensors[0].delivery_delay_s = 7.0;
    let mut cfg = FilterConfig::matching(&s, sigmas());
    cfg.timing.replay_window_s = 5.0;
    let recs = simulate(&s);
    let (_, _, est) = estimate(&s, &cfg, &recs);
    let st = &est.stats[0];
    println!(
        "fixes 7 s late with a 5 s window: {} used, refused {:?}",
        st.used, st.refused
    );
    // A fix at t arrives with the IMU at min(t + 7 s, 300 s) (the last ones after the end of
    // the IMU stream): too late when older than 5 s then, so t < 295 s.
    assert_eq!(*st.refused.get(&Refusal::TooLate).unwrap_or(&0), 295);
    assert_eq!((st.used, st.late), (6, 6));
    cfg.timing.replay_window_s = 8.0;
    let (_, _, est) = estimate(&s, &cfg, &recs);
    assert_eq!((est.stats[0].used, est.stats[0].late), (301, 301));
}

/// One IMU sample stamped 5 s ahead of its neighbours (a crafted or corrupt stamp): the
/// estimator bridges the 5 s to it and refuses the 500 samples after it as out of order, and
/// says so. The refusals were counted in the state a replay restores, and the car's late
/// fixes replay it: the count said 1 of the 500 (0.5 s ahead: 1 of 50).
#[test]
fn a_sample_stamped_ahead_counts_every_sample_it_hides() {
    let s = parse(include_str!("../../../config/scenarios/car-gnss.toml"));
    let cfg = FilterConfig::matching(&s, sigmas());
    let mut recs = simulate(&s);
    let n = recs.iter().filter(|r| matches!(r, Record::Imu(_))).count() as u64;
    let k = recs
        .iter()
        .position(|r| matches!(r, Record::Imu(i) if i.t > 100.0))
        .unwrap();
    let Record::Imu(i) = &mut recs[k] else {
        unreachable!()
    };
    i.t += 5.0;
    let (_, _, est) = estimate(&s, &cfg, &recs);
    let imu = est.imu;
    println!("a sample 5 s ahead: {imu:?}");
    assert_eq!(imu.refused_order, 500);
    assert_eq!(imu.samples + imu.refused(), n);
    assert_eq!(
        (imu.gaps, imu.degraded_gaps, imu.bridged_steps),
        (1, 1, 500)
    );
    // The replays that restored the count did happen.
    let replays: u64 = est.stats.iter().map(|st| st.late).sum();
    assert!(replays > 0, "no replay");
}

/// Output rows at any rate: the state at the first IMU epoch at or after each output time,
/// one row per epoch however many output times it reaches (at 250 Hz and 10 kHz on a 100 Hz
/// IMU, the rows of 100 Hz). The slots were stepped through one by one: at 1e9 Hz, 1e7 steps
/// per epoch (an estimate that never ended).
#[test]
fn outputs_at_any_rate_are_one_row_per_epoch_reached() {
    let s = parse(include_str!("../../../config/scenarios/car-gnss.toml"));
    let cfg = FilterConfig::matching(&s, sigmas());
    let recs = simulate(&s);
    let rows = |rate: f64| {
        let mut est = Estimator::with_options(
            filter_from_truth(&s, &cfg, 1),
            EstimatorOptions {
                gate: true,
                output_rate_hz: rate,
                smoother_outputs: false,
                start_exclusive: false,
            },
        );
        let mut t = Vec::new();
        for r in &recs {
            for e in est.feed(r).unwrap() {
                if let Event::Row(x) = e {
                    t.push(x.nav.t);
                }
            }
        }
        for e in est.finish().unwrap() {
            if let Event::Row(x) = e {
                t.push(x.nav.t);
            }
        }
        t
    };
    let epochs: Vec<f64> = recs
        .iter()
        .filter_map(|r| match r {
            Record::Imu(i) => Some(i.t),
            _ => None,
        })
        .collect();
    let at_imu = rows(100.0);
    assert_eq!(rows(250.0), at_imu);
    assert_eq!(rows(1e4), at_imu);
    // Beyond what the settings accept (10 kHz), through the options: one slot at a time this
    // was 1e7 steps per epoch, 4.7e11 in all.
    assert_eq!(rows(1e9), at_imu);
    // 3 Hz: for each output time k/3 up to the last epoch, the first epoch (or the start)
    // at or after it, once (a plain search).
    let start = filter_from_truth(&s, &cfg, 1).nav().t;
    let mut times = vec![start];
    times.extend(&epochs);
    let mut want: Vec<f64> = Vec::new();
    let mut k = (start * 3.0 - 1e-9).ceil() as u64;
    while k as f64 / 3.0 <= times[times.len() - 1] + 1e-9 {
        let out = k as f64 / 3.0;
        let e = *times.iter().find(|&&e| e + 1e-9 >= out).unwrap();
        if want.last() != Some(&e) {
            want.push(e);
        }
        k += 1;
    }
    let got = rows(3.0);
    println!(
        "rows at 100 Hz {}, at 3 Hz {} ({} by the plain search)",
        at_imu.len(),
        got.len(),
        want.len()
    );
    assert_eq!(got, want);
}

/// A measurement update that fails names its sensor and time: the car's GNSS fixes from 10 s
/// on claiming a sigma of 1e-300 m (past the readers' checks, through the library) end the run
/// at the second of them (11 s) with the `gnss` measurement named; the error had said only
/// "at t = 11 s the covariance is not positive definite (measurement update)".
#[test]
fn a_failed_update_names_its_sensor() {
    use aidnav_core::dataset::records::MeasValue;
    use aidnav_core::filter::engine::FilterError;
    let s = parse(include_str!("../../../config/scenarios/car-gnss.toml"));
    let cfg = FilterConfig::matching(&s, sigmas());
    let mut recs = simulate(&s);
    // Every fix from 10 s on (one alone passes: the covariance collapses without breaking).
    for r in &mut recs {
        if let Record::Measurement(m) = r
            && m.sensor == 0
            && m.t > 10.0
        {
            let MeasValue::Position {
                sigma_horizontal_m,
                sigma_height_m,
                ..
            } = &mut m.value
            else {
                panic!("sensor 0 is not the GNSS position")
            };
            *sigma_horizontal_m = 1e-300;
            *sigma_height_m = Some(1e-300);
        }
    }
    let mut est = Estimator::new(filter_from_truth(&s, &cfg, 1), true);
    let e = recs
        .iter()
        .find_map(|r| est.feed(r).err())
        .expect("the update fails");
    println!("{e}");
    match &e {
        FilterError::Update { sensor, t_s, .. } => {
            assert_eq!(sensor, "gnss");
            assert!(*t_s > 10.0);
        }
        other => panic!("{other}"),
    }
    assert!(
        e.to_string().contains("the `gnss` measurement at t = "),
        "{e}"
    );
}
