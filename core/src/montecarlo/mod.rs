//! Monte Carlo consistency (NavLab paper section 5): many seeded runs of a scenario, the
//! run-averaged NEES of each state group at every scored epoch against the two-sided 95 %
//! chi-square bounds, and the NIS per sensor.

pub mod harness;
pub mod reference;

use crate::filter::FilterConfig;
use crate::sim::scenario::Scenario;
use crate::stats::averaged_chi2_bounds;
use harness::{Epoch, GROUPS, HarnessError, RunOptions, RunResult, run_opts};

/// Consistency of one state group.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupConsistency {
    /// Group name.
    pub name: &'static str,
    /// Run-averaged NEES at each epoch.
    pub mean_nees: Vec<f64>,
    /// Two-sided 95 % bounds of the run-averaged NEES.
    pub bounds: (f64, f64),
    /// Fraction of epochs inside the bounds.
    pub inside: f64,
    /// Fraction below the lower bound (a pessimistic filter) and above the upper (optimistic).
    pub below: f64,
    /// Fraction above the upper bound.
    pub above: f64,
}

/// The Monte Carlo result.
#[derive(Clone, Debug)]
pub struct MonteCarlo {
    /// Runs.
    pub runs: usize,
    /// Epoch times [s].
    pub times: Vec<f64>,
    /// Per group (only the estimated ones), filter.
    pub groups: Vec<GroupConsistency>,
    /// The same for the smoother (empty if it was not run).
    pub smoother_groups: Vec<GroupConsistency>,
    /// Over all runs and scored epochs, the largest relative excess of a smoothed variance
    /// over the filter's a posteriori variance at the same epoch (at most rounding for an
    /// optimal smoother; NaN without smoothing).
    pub smoothed_excess: f64,
    /// Per sensor.
    pub nis: Vec<SensorNis>,
}

impl MonteCarlo {
    /// Every group's consistency, the filter's then the smoother's, each tagged `filter` or
    /// `smoother`.
    pub fn tagged_groups(&self) -> impl Iterator<Item = (&'static str, &GroupConsistency)> {
        let filter = self.groups.iter().map(|g| ("filter", g));
        filter.chain(self.smoother_groups.iter().map(|g| ("smoother", g)))
    }
}

/// NIS of one sensor over all runs.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorNis {
    /// Sensor name.
    pub name: String,
    /// Mean NIS divided by the measurement dimension (1 when consistent).
    pub normalized: f64,
    /// Two-sided 95 % bounds of that number.
    pub bounds: (f64, f64),
    /// Measurements used.
    pub used: u64,
    /// Measurements the gate rejected.
    pub gated: u64,
}

/// Monte Carlo options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct McOptions {
    /// Number of runs.
    pub runs: usize,
    /// First seed; run i uses `seed0 + i`.
    pub seed0: u64,
    /// Worker threads.
    pub threads: usize,
    /// Scoring interval [s].
    pub every_s: f64,
    /// Also score the smoother.
    pub smooth: bool,
}

/// Run the seeds of `o` on its threads and score them.
pub fn monte_carlo(
    scenario: &Scenario,
    cfg: &FilterConfig,
    o: McOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<MonteCarlo, HarnessError> {
    let McOptions {
        runs,
        seed0,
        threads,
        every_s,
        smooth,
    } = o;
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<(usize, RunResult), HarnessError>> = std::thread::scope(|sc| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|_| {
                sc.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        if i >= runs {
                            break;
                        }
                        let o = RunOptions {
                            gate: true,
                            every_s,
                            smooth,
                            ..RunOptions::default()
                        };
                        out.push(run_opts(scenario, cfg, seed0 + i as u64, o).map(|r| (i, r)));
                        progress(done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1);
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("worker"))
            .collect()
    });
    let mut all: Vec<(usize, RunResult)> = results.into_iter().collect::<Result<_, _>>()?;
    all.sort_by_key(|(i, _)| *i);
    let n_epochs = all.iter().map(|(_, r)| r.epochs.len()).min().unwrap_or(0);
    let times: Vec<f64> = all[0].1.epochs[..n_epochs].iter().map(|e| e.t).collect();
    let groups = score(&all, runs, n_epochs, |r| &r.epochs);
    let smoother_groups = if smooth {
        score(&all, runs, n_epochs, |r| &r.smoothed)
    } else {
        Vec::new()
    };
    let n_sensors = all[0].1.stats.len();
    let nis = (0..n_sensors)
        .map(|j| {
            let nis_sum: f64 = all.iter().map(|(_, r)| r.stats[j].nis_sum).sum();
            let dim: u64 = all.iter().map(|(_, r)| r.stats[j].dim_sum).sum();
            let used: u64 = all.iter().map(|(_, r)| r.stats[j].used).sum();
            let gated: u64 = all
                .iter()
                .map(|(_, r)| r.stats[j].gated_times.len() as u64)
                .sum();
            // The NIS sum over all used measurements is chi-square(dim): bounds of sum/dim.
            let b = if dim > 0 {
                averaged_chi2_bounds(1, dim as usize, 0.05)
            } else {
                (f64::NAN, f64::NAN)
            };
            SensorNis {
                name: cfg.sensors[j].info.name.clone(),
                normalized: nis_sum / dim.max(1) as f64,
                bounds: b,
                used,
                gated,
            }
        })
        .collect();
    Ok(MonteCarlo {
        runs,
        times,
        groups,
        smoother_groups,
        smoothed_excess: if smooth {
            all.iter()
                .map(|(_, r)| r.smoothed_excess)
                .fold(f64::NEG_INFINITY, f64::max)
        } else {
            f64::NAN
        },
        nis,
    })
}

fn score(
    all: &[(usize, RunResult)],
    runs: usize,
    n_epochs: usize,
    epochs: impl Fn(&RunResult) -> &Vec<Epoch>,
) -> Vec<GroupConsistency> {
    let mut groups = Vec::new();
    for (g, name) in GROUPS.iter().enumerate() {
        if epochs(&all[0].1).first().is_none_or(|e| e.nees[g].is_nan()) {
            continue;
        }
        let mean: Vec<f64> = (0..n_epochs)
            .map(|k| all.iter().map(|(_, r)| epochs(r)[k].nees[g]).sum::<f64>() / runs as f64)
            .collect();
        let bounds = averaged_chi2_bounds(3, runs, 0.05);
        let frac = |f: &dyn Fn(f64) -> bool| {
            mean.iter().filter(|&&m| f(m)).count() as f64 / n_epochs.max(1) as f64
        };
        groups.push(GroupConsistency {
            name,
            inside: frac(&|m| m >= bounds.0 && m <= bounds.1),
            below: frac(&|m| m < bounds.0),
            above: frac(&|m| m > bounds.1),
            mean_nees: mean,
            bounds,
        });
    }
    groups
}
