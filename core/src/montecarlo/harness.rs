//! Simulation and estimation in one stream, scored against the truth: the basis of the Monte
//! Carlo command and of the consistency tests. It sits above the filter and the smoother and
//! uses both.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Vector3};

use crate::dataset::records::{Record, TruthRecord};
use crate::filter::estimator::{
    Estimator, EstimatorOptions, Event, Final, ImuStats, SensorStats, Snapshot,
};
use crate::filter::{Filter, FilterConfig, FilterError, InitialSigmas, NavError, nav_error};
use crate::sim::run::{SimError, simulate};
use crate::sim::scenario::Scenario;
use crate::sim::trajectory::TrajectorySimulator;
use crate::smoother::{Smoother, SmootherError};

/// Error groups scored by NEES.
pub const GROUPS: [&str; 5] = [
    "position",
    "velocity",
    "attitude",
    "gyro bias",
    "accel bias",
];

/// One scored epoch.
#[derive(Clone, Debug, PartialEq)]
pub struct Epoch {
    /// Time [s].
    pub t: f64,
    /// NEES per group (NaN where the group is not estimated).
    pub nees: [f64; 5],
    /// True minus estimated, per group of [`GROUPS`]: position [m], velocity [m/s], attitude
    /// [rad] in L, gyro bias [rad/s] and accelerometer bias [m/s^2] in B (the totals of a
    /// constant and a Gauss-Markov part; NaN where not estimated).
    pub error: [Vector3<f64>; 5],
    /// 1-sigma of the same, diagonal of P (of the sum's covariance for a bias).
    pub sigma: [Vector3<f64>; 5],
    /// Heading sigma [rad].
    pub heading_sigma: f64,
    /// The row's flags.
    pub flags: u32,
}

/// Failure of a scored run.
#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    /// The filter broke down.
    #[error(transparent)]
    Filter(#[from] FilterError),
    /// The smoother failed.
    #[error("smoother: {0}")]
    Smoother(#[from] SmootherError),
    /// The simulation failed.
    #[error("simulation: {0}")]
    Sim(String),
}

fn nees(e: &Vector3<f64>, p: &Matrix3<f64>) -> f64 {
    p.cholesky().map_or(f64::NAN, |c| e.dot(&c.solve(e)))
}

/// Result of a run.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// Scored epochs.
    pub epochs: Vec<Epoch>,
    /// Per-sensor statistics.
    pub stats: Vec<SensorStats>,
    /// IMU statistics.
    pub imu: ImuStats,
    /// Largest |P - P^T| and smallest eigenvalue of P at the end.
    pub covariance_health: (f64, f64),
    /// Largest orthonormality error of the attitude and position matrices at the end.
    pub orthonormality: f64,
    /// The estimator's events, when asked for.
    pub events: Vec<Event>,
    /// Smoothed epochs (at the same times as `epochs`), when smoothing was asked for.
    pub smoothed: Vec<Epoch>,
    /// Per scored smoothed epoch: the largest relative excess of a smoothed variance over the
    /// filter's a posteriori variance at the same epoch (negative: every one below).
    pub smoothed_excess: f64,
    /// The consistent reference of the run's covariance history, when asked for (or why it
    /// could not be built).
    pub reference: Option<Result<super::reference::Reference, String>>,
}

/// Options of a scored run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunOptions {
    /// Explicit initial error (true minus estimate) instead of a drawn one.
    pub initial_error: Option<NavError>,
    /// Innovation gating.
    pub gate: bool,
    /// Scoring interval [s].
    pub every_s: f64,
    /// Keep the update events.
    pub keep_events: bool,
    /// Also run the smoother and score it.
    pub smooth: bool,
    /// Also build the run's consistent reference ([`super::reference`]).
    pub reference: bool,
    /// Replace the measurements of this sensor (a ZARU of the scenario) by those of the
    /// standstill detector ([`crate::preproc::rest`]) run over the simulated records.
    pub detect_rest: Option<(u16, crate::preproc::rest::RestLimits)>,
}

/// An initial error (true minus estimate, in L) drawn from `sigmas` with random stream 1000
/// of `seed`: the same draw for `aidnav estimate` and the Monte Carlo run of that seed.
pub fn draw_initial_error(seed: u64, sigmas: &InitialSigmas) -> NavError {
    use rand_distr::{Distribution, StandardNormal};
    let mut r = crate::sim::sensors::rng(seed, 1000);
    let mut draw = |sigma: [f64; 3]| {
        Vector3::from_fn(|i, _| {
            sigma[i] * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut r)
        })
    };
    NavError::new(
        draw([sigmas.horizontal_m, sigmas.horizontal_m, sigmas.vertical_m]),
        draw([sigmas.velocity_mps; 3]),
        draw([sigmas.level_rad, sigmas.level_rad, sigmas.heading_rad]),
    )
}

/// Simulate `scenario` with `seed`, estimate with `cfg` from an initial estimate drawn from the
/// configured initial uncertainty (stream `seed`, 1000), score every `every_s` seconds.
pub fn run(
    scenario: &Scenario,
    cfg: &FilterConfig,
    seed: u64,
    gate: bool,
    every_s: f64,
    keep_events: bool,
) -> Result<RunResult, HarnessError> {
    run_opts(
        scenario,
        cfg,
        seed,
        RunOptions {
            gate,
            every_s,
            keep_events,
            ..RunOptions::default()
        },
    )
}

/// Score a state against the truth.
fn score(
    layout: &crate::filter::StateLayout,
    snap_nav: &crate::strapdown::NavState,
    est: &nalgebra::DVector<f64>,
    p: &nalgebra::DMatrix<f64>,
    flags: u32,
    truth: &TruthRecord,
) -> Epoch {
    let l = layout;
    let e = nav_error(snap_nav, &truth.nav_state());
    let error = e.blocks();
    let pb = [l.pos.cov(p), l.vel.cov(p), l.att.cov(p)];
    let nan = Vector3::repeat(f64::NAN);
    let gyro_p = l.sum_cov(l.gyro_bias, l.gyro_gm, p);
    let accel_p = l.sum_cov(l.accel_bias, l.accel_gm, p);
    let gyro_e = truth.gyro_bias_b - l.gyro_bias_total(est);
    let accel_e = truth.accel_bias_b - l.accel_bias_total(est);
    let gyro = gyro_p.map(|pg| nees(&gyro_e, &pg));
    let accel = accel_p.map(|pa| nees(&accel_e, &pa));
    let sig = |c: Option<Matrix3<f64>>| c.map_or(nan, |c| c.diagonal().map(f64::sqrt));
    Epoch {
        t: snap_nav.t,
        nees: [
            nees(&error[0], &pb[0]),
            nees(&error[1], &pb[1]),
            nees(&error[2], &pb[2]),
            gyro.unwrap_or(f64::NAN),
            accel.unwrap_or(f64::NAN),
        ],
        error: [
            error[0],
            error[1],
            error[2],
            if gyro_p.is_some() { gyro_e } else { nan },
            if accel_p.is_some() { accel_e } else { nan },
        ],
        sigma: [
            pb[0].diagonal().map(f64::sqrt),
            pb[1].diagonal().map(f64::sqrt),
            pb[2].diagonal().map(f64::sqrt),
            sig(gyro_p),
            sig(accel_p),
        ],
        heading_sigma: crate::filter::engine::state_nav_sigmas(l, snap_nav, p)[8],
        flags,
    }
}

/// The truth at `t` among the kept ones (dropping older ones).
fn truth_at(truths: &mut VecDeque<TruthRecord>, t: f64) -> Option<TruthRecord> {
    while truths.front().is_some_and(|x| x.t < t - 1e-9) {
        truths.pop_front();
    }
    truths.front().filter(|x| (x.t - t).abs() <= 1e-9).copied()
}

/// A scored run with all options (see [`RunOptions`]).
pub fn run_opts(
    scenario: &Scenario,
    cfg: &FilterConfig,
    seed: u64,
    o: RunOptions,
) -> Result<RunResult, HarnessError> {
    let mut s = scenario.clone();
    s.seed = seed;
    let truth0 = TrajectorySimulator::new(s.trajectory.clone(), s.max_substep_s)
        .truth()
        .nav_state();
    let err = o
        .initial_error
        .unwrap_or_else(|| draw_initial_error(seed, &cfg.initial));
    let initial = crate::filter::with_error(&truth0, &err);
    let mut filter = Filter::new(initial, cfg.clone());
    // The smoother and the reference take the filter's log.
    if o.smooth || o.reference {
        filter.enable_log();
    }
    let mut smoother = if o.smooth {
        Some(Smoother::new(
            filter.layout().n(),
            initial.t,
            filter.covariance(),
            None,
        )?)
    } else {
        None
    };
    let layout = filter.layout().clone();
    let mut reference = o
        .reference
        .then(|| super::reference::ReferenceBuilder::new(&layout, filter.covariance()));
    let est = Estimator::with_options(
        filter,
        EstimatorOptions {
            gate: o.gate,
            output_rate_hz: 1.0 / o.every_s,
            smoother_outputs: o.smooth || o.reference,
            start_exclusive: false,
        },
    );
    let mut truths: VecDeque<TruthRecord> = VecDeque::new();
    // Truths of the scored rows, for the smoother's points (same epochs, same order).
    let mut scored_truths: VecDeque<(f64, TruthRecord)> = VecDeque::new();
    let mut epochs = Vec::new();
    let mut events = Vec::new();
    let mut smoothed_inputs_failure: Option<SmootherError> = None;
    let mut on_events = |evs: Vec<Event>,
                         truths: &mut VecDeque<TruthRecord>,
                         scored_truths: &mut VecDeque<(f64, TruthRecord)>| {
        for e in evs {
            if let Event::Row(snap) = &e {
                let Snapshot { nav, est, p, flags } = snap.as_ref();
                if let Some(t) = truth_at(truths, nav.t) {
                    epochs.push(score(&layout, nav, est, p, *flags, &t));
                    scored_truths.push_back((nav.t, t));
                }
            } else if o.keep_events {
                events.push(e);
            }
        }
    };
    let mut feed_finals = |est: &mut Estimator, smoother: &mut Option<Smoother>| {
        let items: Vec<Final> = est.take_final().collect();
        if let Some(r) = reference.as_mut() {
            for it in &items {
                r.push(it);
            }
        }
        if let Some(sm) = smoother {
            for it in items {
                if let Err(e) = sm.push(it) {
                    smoothed_inputs_failure.get_or_insert(e);
                }
            }
        }
    };
    // The estimator's standstill detector in place of the scenario's ZARU stream (whose own
    // measurements are dropped here, not refused).
    let replaced = o.detect_rest.map(|(i, _)| i);
    let mut est = est.with_rest(o.detect_rest);
    let sim = simulate::<FilterError>(
        &s,
        |rec| {
            if let Record::Truth(t) = &rec {
                truths.push_back(*t);
            }
            if let Record::Measurement(m) = &rec
                && Some(m.sensor) == replaced
            {
                return Ok(());
            }
            let ev = est.feed(&rec)?;
            on_events(ev, &mut truths, &mut scored_truths);
            feed_finals(&mut est, &mut smoother);
            Ok(())
        },
        |_| {},
    );
    match sim {
        Ok(_) => {}
        Err(SimError::Sink(e)) => return Err(e.into()),
        Err(e) => return Err(HarnessError::Sim(e.to_string())),
    }
    let ev = est.finish()?;
    on_events(ev, &mut truths, &mut scored_truths);
    feed_finals(&mut est, &mut smoother);
    if let Some(e) = smoothed_inputs_failure {
        return Err(e.into());
    }
    let mut smoothed = Vec::new();
    let mut excess = f64::NEG_INFINITY;
    if let Some(sm) = smoother {
        let filter = est.filter().clone();
        let mut points = Vec::new();
        sm.finish(&filter, |p| {
            points.push(p);
            Ok(())
        })?;
        points.reverse();
        for p in &points {
            let Some(pos) = scored_truths
                .iter()
                .position(|(t, _)| (t - p.t).abs() <= 1e-9)
            else {
                continue;
            };
            let truth = scored_truths[pos].1;
            for i in 0..layout.n() {
                let (sv, fv) = (p.p[(i, i)], p.p_filter_diag[i]);
                excess = excess.max((sv - fv) / fv.max(1e-300));
            }
            smoothed.push(score(&layout, &p.nav, &p.est, &p.p, p.flags, &truth));
        }
    }
    let f = est.filter();
    let ortho = crate::rotation::orthonormality_error(f.nav().c_lb.matrix())
        .max(crate::rotation::orthonormality_error(f.nav().c_el.matrix()));
    Ok(RunResult {
        epochs,
        stats: est.stats.clone(),
        imu: est.imu,
        covariance_health: f.covariance_health(),
        orthonormality: ortho,
        events,
        smoothed,
        smoothed_excess: excess,
        reference: reference.map(super::reference::ReferenceBuilder::finish),
    })
}
