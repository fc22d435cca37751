//! Simulation and estimation in one stream, scored against the truth: the basis of the Monte
//! Carlo command and of the consistency tests.

use nalgebra::{Matrix3, Vector3};
use rand_distr::{Distribution, StandardNormal};

use super::estimator::{Estimator, Event};
use super::{ATT, Filter, FilterConfig, FilterError, POS, VEL, nav_error, perturb};
use crate::dataset::records::Record;
use crate::sim::run::{SimError, simulate};
use crate::sim::scenario::Scenario;
use crate::sim::sensors::rng;
use crate::sim::trajectory::TrajectorySimulator;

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
    let mut s = scenario.clone();
    s.seed = seed;
    let truth0 = TrajectorySimulator::new(s.trajectory.clone(), s.max_substep_s)
        .truth()
        .nav_state();
    let mut r = rng(seed, 1000);
    let mut draw = |sigma: [f64; 3]| {
        Vector3::from_fn(|i, _| {
            sigma[i] * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut r)
        })
    };
    let i = &cfg.initial;
    let [dp, dv, psi] = initial_error.unwrap_or_else(|| {
        [
            draw([i.horizontal_m, i.horizontal_m, i.vertical_m]),
            draw([i.velocity_mps; 3]),
            draw([i.level_rad, i.level_rad, i.heading_rad]),
        ]
    });
    // Estimate = truth - error (the error state is truth minus estimate).
    let initial = perturb(&truth0, &-dp, &-dv, &-psi);
    let mut est = Estimator::new(Filter::new(initial, cfg.clone()), gate);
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
            if let Record::Truth(t) = &rec
                && t.t >= next - 1e-9
                && (t.t - est.filter().nav().t).abs() < 1e-9
            {
                next += every_s;
                let f = est.filter();
                let mut f2 = f.clone();
                f2.flush_covariance()?;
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
    let f = est.filter();
    let ortho = crate::rotation::orthonormality_error(f.nav().c_lb.matrix())
        .max(crate::rotation::orthonormality_error(f.nav().c_el.matrix()));
    Ok(RunResult {
        epochs,
        stats: est.stats.clone(),
        covariance_health: f.covariance_health(),
        orthonormality: ortho,
        events,
    })
}
