//! Simulation and estimation in one stream, scored against the truth: the basis of the Monte
//! Carlo command and of the consistency tests.

use nalgebra::{Matrix3, Vector3};

use super::estimator::{Estimator, Event};
use super::{ATT, Filter, FilterConfig, FilterError, POS, VEL, nav_error, perturb};
use crate::dataset::records::Record;
use crate::sim::run::{SimError, simulate};
use crate::sim::scenario::Scenario;
use crate::sim::trajectory::TrajectorySimulator;
use crate::smoother::Smoother;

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
    /// True minus estimated: position [m], velocity [m/s], attitude [rad] in L.
    pub error: [Vector3<f64>; 3],
    /// 1-sigma of the same, diagonal of P.
    pub sigma: [Vector3<f64>; 3],
    /// Heading sigma [rad].
    pub heading_sigma: f64,
}

/// Failure of a scored run.
#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    /// The filter broke down.
    #[error(transparent)]
    Filter(#[from] FilterError),
    /// The simulation failed.
    #[error("simulation: {0}")]
    Sim(String),
}

fn block(p: &nalgebra::DMatrix<f64>, o: usize) -> Matrix3<f64> {
    p.fixed_view::<3, 3>(o, o).into_owned()
}

fn nees(e: &Vector3<f64>, p: &Matrix3<f64>) -> f64 {
    p.cholesky().map_or(f64::NAN, |c| e.dot(&c.solve(e)))
}

/// Covariance of the sum of two 3-blocks (bias = constant + Gauss-Markov).
fn sum_block(
    p: &nalgebra::DMatrix<f64>,
    a: Option<usize>,
    b: Option<usize>,
) -> Option<Matrix3<f64>> {
    match (a, b) {
        (Some(a), Some(b)) => {
            let cross = p.fixed_view::<3, 3>(a, b).into_owned();
            Some(block(p, a) + block(p, b) + cross + cross.transpose())
        }
        (Some(a), None) | (None, Some(a)) => Some(block(p, a)),
        (None, None) => None,
    }
}

/// Result of a run.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// Scored epochs.
    pub epochs: Vec<Epoch>,
    /// Per-sensor statistics.
    pub stats: Vec<super::estimator::SensorStats>,
    /// Largest |P - P^T| and smallest eigenvalue of P at the end.
    pub covariance_health: (f64, f64),
    /// Largest orthonormality error of the attitude and position matrices at the end.
    pub orthonormality: f64,
    /// Times of gated measurements, per sensor.
    pub events: Vec<Event>,
    /// Smoothed epochs (at the same times as `epochs`), when smoothing was asked for.
    pub smoothed: Vec<Epoch>,
    /// Whether every smoothed sigma (diagonal) was at most the filter's, and the largest
    /// relative excess where not.
    pub smoothed_not_above_filter: (bool, f64),
    /// Largest relative difference of smoothed and filter sigma at the last epoch.
    pub last_epoch_difference: f64,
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
    run_with(scenario, cfg, seed, None, gate, every_s, keep_events)
}

/// Options of a scored run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunOptions {
    /// Explicit initial error `[dp, dv, psi]` instead of a drawn one.
    pub initial_error: Option<[Vector3<f64>; 3]>,
    /// Innovation gating.
    pub gate: bool,
    /// Scoring interval [s].
    pub every_s: f64,
    /// Keep the update events.
    pub keep_events: bool,
    /// Also run the smoother and score it.
    pub smooth: bool,
}

/// As [`run`], with an explicit initial error `[dp, dv, psi]` (true minus estimate, in L)
/// instead of a drawn one.
pub fn run_with(
    scenario: &Scenario,
    cfg: &FilterConfig,
    seed: u64,
    initial_error: Option<[Vector3<f64>; 3]>,
    gate: bool,
    every_s: f64,
    keep_events: bool,
) -> Result<RunResult, HarnessError> {
    run_opts(
        scenario,
        cfg,
        seed,
        RunOptions {
            initial_error,
            gate,
            every_s,
            keep_events,
            smooth: false,
        },
    )
}

/// A scored run with all options (see [`RunOptions`]).
pub fn run_opts(
    scenario: &Scenario,
    cfg: &FilterConfig,
    seed: u64,
    o: RunOptions,
) -> Result<RunResult, HarnessError> {
    let RunOptions {
        initial_error,
        gate,
        every_s,
        keep_events,
        smooth,
    } = o;
    let mut s = scenario.clone();
    s.seed = seed;
    let truth0 = TrajectorySimulator::new(s.trajectory.clone(), s.max_substep_s)
        .truth()
        .nav_state();
    let [dp, dv, psi] =
        initial_error.unwrap_or_else(|| super::draw_initial_error(seed, &cfg.initial));
    // Estimate = truth - error (the error state is truth minus estimate).
    let initial = perturb(&truth0, &-dp, &-dv, &-psi);
    let mut filter = Filter::new(initial, cfg.clone());
    let mut smoother = if smooth {
        filter.enable_log();
        Some(
            Smoother::new(filter.layout().n, initial.t, filter.covariance(), None)
                .map_err(|e| HarnessError::Sim(e.to_string()))?,
        )
    } else {
        None
    };
    let mut est = Estimator::new(filter, gate);
    let mut truths = Vec::new();
    let mut smoother_failure: Option<String> = None;
    let mut epochs = Vec::new();
    let mut events = Vec::new();
    let mut next = 0.0;
    let mut failure: Option<FilterError> = None;
    let sim = simulate::<FilterError>(
        &s,
        |rec| {
            let ev = est.feed(&rec)?;
            if keep_events {
                events.extend(ev);
            }
            if let Some(sm) = &mut smoother
                && let Err(e) = sm.record(est.filter_mut().take_log())
            {
                smoother_failure.get_or_insert(e.to_string());
            }
            if let Record::Truth(t) = &rec
                && t.t >= next - 1e-9
                && (t.t - est.filter().nav().t).abs() < 1e-9
            {
                next += every_s;
                let f = est.filter();
                let f2 = f.flushed()?;
                let p = f2.covariance();
                let error = nav_error(f.nav(), &t.nav_state());
                let pb = [block(p, POS), block(p, VEL), block(p, ATT)];
                let l = f.layout();
                let gyro = sum_block(p, l.gyro_bias, l.gyro_gm)
                    .map(|pg| nees(&(t.gyro_bias_b - f.gyro_bias()), &pg));
                let accel = sum_block(p, l.accel_bias, l.accel_gm)
                    .map(|pa| nees(&(t.accel_bias_b - f.accel_bias()), &pa));
                epochs.push(Epoch {
                    t: t.t,
                    nees: [
                        nees(&error[0], &pb[0]),
                        nees(&error[1], &pb[1]),
                        nees(&error[2], &pb[2]),
                        gyro.unwrap_or(f64::NAN),
                        accel.unwrap_or(f64::NAN),
                    ],
                    error,
                    sigma: [0, 1, 2].map(|g| pb[g].diagonal().map(f64::sqrt)),
                    heading_sigma: f2.nav_sigmas()[8],
                });
                if let Some(sm) = &mut smoother {
                    if let Err(e) = sm.output_flushed(&f2) {
                        smoother_failure.get_or_insert(e.to_string());
                    }
                    truths.push(*t);
                }
            }
            Ok(())
        },
        |_| {},
    );
    match sim {
        Ok(_) => {}
        Err(SimError::Sink(e)) => failure = Some(e),
        Err(e) => return Err(HarnessError::Sim(e.to_string())),
    }
    if let Some(e) = failure {
        return Err(e.into());
    }
    if let Some(e) = smoother_failure {
        return Err(HarnessError::Sim(format!("smoother: {e}")));
    }
    let mut smoothed = Vec::new();
    let mut not_above = (true, 0.0f64);
    let mut last_diff = 0.0f64;
    if let Some(sm) = smoother {
        est.filter_mut().flush_covariance()?;
        let log = est.filter_mut().take_log();
        let mut sm = sm;
        sm.record(log)
            .map_err(|e| HarnessError::Sim(e.to_string()))?;
        // A last output at the very end: there the smoother has nothing more to add.
        sm.output(est.filter())
            .map_err(|e| HarnessError::Sim(e.to_string()))?;
        let filter = est.filter().clone();
        let mut points = Vec::new();
        sm.finish(&filter, |p| {
            points.push(p);
            Ok(())
        })
        .map_err(|e| HarnessError::Sim(e.to_string()))?;
        points.reverse();
        let l = filter.layout();
        if let Some(end) = points.pop() {
            for i in 0..l.n {
                let (s, f) = (end.p[(i, i)].sqrt(), end.p_filter_diag[i].sqrt());
                last_diff = last_diff.max(((s - f) / f.max(1e-300)).abs());
            }
        }
        for (p, t) in points.iter().zip(&truths) {
            let error = nav_error(&p.nav, &t.nav_state());
            let pb = [block(&p.p, POS), block(&p.p, VEL), block(&p.p, ATT)];
            let bias = |a, b, truth: &Vector3<f64>| {
                sum_block(&p.p, a, b).map(|pg| {
                    let e3 = |o: Option<usize>| {
                        o.map_or_else(Vector3::zeros, |o| {
                            Vector3::new(p.est[o], p.est[o + 1], p.est[o + 2])
                        })
                    };
                    nees(&(truth - e3(a) - e3(b)), &pg)
                })
            };
            for i in 0..l.n {
                let (s, f) = (p.p[(i, i)], p.p_filter_diag[i]);
                let excess = (s - f) / f.max(1e-300);
                if excess > 1e-9 {
                    not_above.0 = false;
                }
                not_above.1 = not_above.1.max(excess);
            }
            smoothed.push(Epoch {
                t: p.t,
                nees: [
                    nees(&error[0], &pb[0]),
                    nees(&error[1], &pb[1]),
                    nees(&error[2], &pb[2]),
                    bias(l.gyro_bias, l.gyro_gm, &t.gyro_bias_b).unwrap_or(f64::NAN),
                    bias(l.accel_bias, l.accel_gm, &t.accel_bias_b).unwrap_or(f64::NAN),
                ],
                error,
                sigma: [0, 1, 2].map(|g| pb[g].diagonal().map(f64::sqrt)),
                heading_sigma: super::nav_sigmas(&p.nav, &p.p)[8],
            });
        }
    }
    let f = est.filter();
    let ortho = crate::rotation::orthonormality_error(f.nav().c_lb.matrix())
        .max(crate::rotation::orthonormality_error(f.nav().c_el.matrix()));
    Ok(RunResult {
        epochs,
        stats: est.stats.clone(),
        covariance_health: f.covariance_health(),
        orthonormality: ortho,
        events,
        smoothed,
        smoothed_not_above_filter: not_above,
        last_epoch_difference: last_diff,
    })
}
