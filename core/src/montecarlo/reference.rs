//! The consistent reference of a Monte Carlo: what an exactly consistent filter and smoother with
//! the same covariance history would score.
//!
//! A Monte Carlo's bar ("the run-averaged NEES inside its 95 % bounds at 90 % of the epochs")
//! is a statistic over epochs that are not independent: a weakly observable constant keeps the
//! runs' initial draws through the mission, so its epochs share one draw. What share of 30-run
//! sets meets such a bar even for a perfect filter depends on how the errors are correlated in
//! time, which only the filter's own history says. This module builds that history from one
//! run's final stream (the same [`Final`] items the smoother takes) and draws from it.
//!
//! **The error chain of an optimal filter.** With the a priori covariance `P-`, the a posteriori
//! `P+` and the transition `Phi` that the filter logs, the error `e = x^ - x` of an optimal linear
//! filter is a Gauss-Markov chain: across a propagation `e- = Phi e+ + w` (covariance
//! `P- - Phi P+ Phi^T`, the discrete process noise); across an update `e+ = G (I - K H) e- + G K v`,
//! where `G` is the attitude reset ([`crate::filter::error_state::attitude_reset`]) and
//! `I - K H = G^-1 P+ G^-T (P-)^-1` for the optimal gain (the filter's `P+` is after the reset).
//! Between two scored epochs the chain collapses to one transition `F` (the product) with noise
//! `P_{k+1} - F P_k F^T`.
//!
//! **The smoothed error.** Given all the data, the true trajectory is a Gauss-Markov chain run
//! backward, so the smoothed error is one too: across a propagation
//! `es_k = A es_{k+1} + xi` with `A = P+ Phi^T (P-)^-1` and noise `P+ - A P- A^T` (the RTS gain
//! and the filter's covariances only); across a reset `es- = G^-1 es+` without noise. Collapsed
//! between scored epochs: `es_k = B es_{k+1} + xi_k` with `B` the product and the noise
//! accumulated from the filter's covariances, and the smoothed covariances follow from
//! `Ps_k = B Ps_{k+1} B^T + Xi_k` (a plain second form of the RTS covariance, which a test
//! compares with the smoother's).
//!
//! The draws use the one run's covariances for every run (the covariances of the runs differ by
//! their linearisation points and gated measurements only) and score each group's error with the
//! same covariance blocks as [`super::harness`]. Scored epochs are the filter's output points,
//! each taken at the last filter stage before it (at most one propagation interval earlier).

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::filter::estimator::Final;
use crate::filter::{LogEntry, StateLayout};
use crate::stats::averaged_chi2_bounds;

use super::harness::GROUPS;

/// One scored epoch of the reference.
#[derive(Clone, Debug)]
struct RefEpoch {
    t: f64,
    /// Filter covariance at the epoch.
    p: DMatrix<f64>,
    /// Filter transition from the previous epoch (identity at the first).
    f: DMatrix<f64>,
    /// A factor `L` of the filter's noise from the previous epoch (`L L^T`).
    f_noise: DMatrix<f64>,
    /// Smoother transition from this epoch's successor back to it (`es_k = B es_{k+1} + xi`).
    b: DMatrix<f64>,
    /// Its noise covariance.
    xi: DMatrix<f64>,
    /// A factor of `xi`.
    xi_factor: DMatrix<f64>,
    /// Smoothed covariance at the epoch.
    ps: DMatrix<f64>,
}

/// Builds a [`Reference`] from a run's final stream.
#[derive(Clone, Debug)]
pub struct ReferenceBuilder {
    layout: StateLayout,
    /// Covariance of the current stage.
    cur: DMatrix<f64>,
    /// Filter transition since the last epoch.
    f_acc: DMatrix<f64>,
    /// Smoother transition and noise since the last epoch (in time order: `es_k = B es + xi`).
    b_acc: DMatrix<f64>,
    xi_acc: DMatrix<f64>,
    epochs: Vec<RefEpoch>,
    /// The first covariance that was not positive definite.
    failure: Option<String>,
    /// The largest relative negative eigenvalue set to 0 in a noise factor.
    worst: f64,
}

fn identity(n: usize) -> DMatrix<f64> {
    DMatrix::identity(n, n)
}

fn symmetric(m: DMatrix<f64>) -> DMatrix<f64> {
    let t = m.transpose();
    (m + t) * 0.5
}

/// A factor `L` with `L L^T = m` for a symmetric positive semi-definite `m`, computed in the
/// scale of `scale`'s diagonal (states of very different units); negative eigenvalues (rounding)
/// are set to 0 and the largest of them, relative to the largest eigenvalue, is returned.
fn psd_factor(m: &DMatrix<f64>, scale: &DMatrix<f64>) -> (DMatrix<f64>, f64) {
    let n = m.nrows();
    let d = DVector::from_fn(n, |i, _| scale[(i, i)].max(1e-300).sqrt());
    let scaled = DMatrix::from_fn(n, n, |i, j| m[(i, j)] / (d[i] * d[j]));
    let eig = symmetric(scaled).symmetric_eigen();
    let top = eig.eigenvalues.max().max(1e-300);
    let worst = (-eig.eigenvalues.min()).max(0.0) / top;
    let mut l = eig.eigenvectors.clone();
    for (j, lambda) in eig.eigenvalues.iter().enumerate() {
        let s = lambda.max(0.0).sqrt();
        for i in 0..n {
            l[(i, j)] *= s * d[i];
        }
    }
    (l, worst)
}

impl ReferenceBuilder {
    /// A builder for a filter of `layout` starting with covariance `p0`.
    pub fn new(layout: StateLayout, p0: &DMatrix<f64>) -> Self {
        let n = layout.n();
        Self {
            layout,
            cur: p0.clone(),
            f_acc: identity(n),
            b_acc: identity(n),
            xi_acc: DMatrix::zeros(n, n),
            epochs: Vec::new(),
            failure: None,
            worst: 0.0,
        }
    }

    /// Take one item of the final stream.
    pub fn push(&mut self, item: &Final) {
        if self.failure.is_some() {
            return;
        }
        match item {
            Final::Log(LogEntry::Propagated { t, phi, p_minus }) => {
                let Some(chol) = p_minus.clone().cholesky() else {
                    self.failure = Some(format!("P- not positive definite at {t} s"));
                    return;
                };
                // A = P+ Phi^T (P-)^-1 = ((P-)^-1 Phi P+)^T.
                let a = chol.solve(&(phi * &self.cur)).transpose();
                let c = symmetric(&self.cur - &a * p_minus * a.transpose());
                self.xi_acc += &self.b_acc * c * self.b_acc.transpose();
                self.b_acc = &self.b_acc * a;
                self.f_acc = phi * &self.f_acc;
                self.cur = p_minus.clone();
            }
            Final::Log(LogEntry::Corrected {
                t,
                dx,
                p_plus,
                reset,
            }) => {
                let n = self.layout.n();
                let mut g_inv = identity(n);
                if *reset {
                    let att = self.layout.att;
                    let g = crate::filter::error_state::attitude_reset(&att.get(dx));
                    let gi = g.try_inverse().expect("I + [c x]/2 is invertible");
                    let r = att.range();
                    g_inv.view_mut((r.start, r.start), (3, 3)).copy_from(&gi);
                }
                let Some(chol) = self.cur.clone().cholesky() else {
                    self.failure = Some(format!("P- not positive definite at {t} s"));
                    return;
                };
                // G (I - K H) = P+ G^-T (P-)^-1 = ((P-)^-1 G^-1 P+)^T.
                let fc = chol.solve(&(&g_inv * p_plus)).transpose();
                self.f_acc = fc * &self.f_acc;
                self.b_acc = &self.b_acc * g_inv;
                self.cur = p_plus.clone();
            }
            Final::Output { nav, .. } => self.epoch(nav.t),
            Final::Measurement(_) => {}
        }
    }

    fn epoch(&mut self, t: f64) {
        let n = self.layout.n();
        let f = std::mem::replace(&mut self.f_acc, identity(n));
        let b = std::mem::replace(&mut self.b_acc, identity(n));
        let xi = std::mem::replace(&mut self.xi_acc, DMatrix::zeros(n, n));
        if let Some(prev) = self.epochs.last_mut() {
            prev.b = b;
            prev.xi = xi;
        }
        let f_noise = match self.epochs.last() {
            Some(prev) => symmetric(&self.cur - &f * &prev.p * f.transpose()),
            None => self.cur.clone(),
        };
        let (f_noise, w) = psd_factor(&f_noise, &self.cur);
        self.worst = self.worst.max(w);
        self.epochs.push(RefEpoch {
            t,
            p: self.cur.clone(),
            f,
            f_noise,
            b: identity(n),
            xi: DMatrix::zeros(n, n),
            xi_factor: DMatrix::zeros(n, n),
            ps: DMatrix::zeros(n, n),
        });
    }

    /// The reference, from the filter's covariance at the end of the stream (`Ps_N`). Fails if
    /// a logged covariance was not positive definite or no epoch was scored.
    pub fn finish(mut self) -> Result<Reference, String> {
        if let Some(f) = self.failure.take() {
            return Err(f);
        }
        if self.epochs.is_empty() {
            return Err("no output point in the stream".into());
        }
        // The tail after the last epoch: Ps there from the end's P+.
        let n = self.layout.n();
        let last = self.epochs.len() - 1;
        let ps_last = symmetric(&self.b_acc * &self.cur * self.b_acc.transpose() + &self.xi_acc);
        self.epochs[last].ps = ps_last;
        let mut worst = self.worst;
        for k in (0..last).rev() {
            let ps = {
                let (e, next) = (&self.epochs[k], &self.epochs[k + 1]);
                symmetric(&e.b * &next.ps * e.b.transpose() + &e.xi)
            };
            let (factor, w) = psd_factor(&self.epochs[k].xi, &ps);
            worst = worst.max(w);
            self.epochs[k].ps = ps;
            self.epochs[k].xi_factor = factor;
        }
        // The last epoch's smoothed error is drawn from Ps itself.
        let (lf, _) = psd_factor(&self.epochs[last].ps, &self.epochs[last].ps);
        self.epochs[last].xi_factor = lf;
        let groups = group_maps(&self.layout, n);
        Ok(Reference {
            epochs: self.epochs,
            groups,
            clipped: worst,
        })
    }
}

/// Per group of [`GROUPS`]: the 3 x n map from the error state to the scored error (a block, or
/// the sum of a constant and a Gauss-Markov bias), `None` where not estimated.
fn group_maps(l: &StateLayout, n: usize) -> Vec<Option<DMatrix<f64>>> {
    let put = |blocks: &[Option<crate::filter::layout::Block3>]| {
        let mut m = DMatrix::zeros(3, n);
        let mut any = false;
        for b in blocks.iter().flatten() {
            any = true;
            let r = b.range();
            for i in 0..3 {
                m[(i, r.start + i)] += 1.0;
            }
        }
        any.then_some(m)
    };
    vec![
        put(&[Some(l.pos)]),
        put(&[Some(l.vel)]),
        put(&[Some(l.att)]),
        put(&[l.gyro_bias, l.gyro_gm]),
        put(&[l.accel_bias, l.accel_gm]),
    ]
}

/// What an exactly consistent filter and smoother with one run's covariance history score.
#[derive(Clone, Debug)]
pub struct Reference {
    epochs: Vec<RefEpoch>,
    groups: Vec<Option<DMatrix<f64>>>,
    /// The largest negative eigenvalue set to 0 in a noise factor (filter or smoother),
    /// relative to its largest (rounding; near 0 for a sound history).
    pub clipped: f64,
}

/// One group's share of epochs inside the bounds over the sets of a [`Reference::sets`] draw.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceGroup {
    /// `filter` or `smoother`.
    pub who: &'static str,
    /// Group name.
    pub name: &'static str,
    /// Per set, the share of epochs whose run-averaged NEES is inside the 95 % bounds.
    pub inside: Vec<f64>,
    /// Mean NEES divided by 3 over all sets, runs and epochs (1 by construction: a check of
    /// the draws).
    pub mean_nees_per_dim: f64,
}

impl Reference {
    /// Scored epoch times [s].
    pub fn times(&self) -> Vec<f64> {
        self.epochs.iter().map(|e| e.t).collect()
    }

    /// Sigmas (square roots of the diagonal) of each estimated group's covariance block at
    /// every epoch, filter (`smoothed` false) or smoother: `[group][epoch]`.
    pub fn group_sigmas(&self, smoothed: bool) -> Vec<Vec<[f64; 3]>> {
        self.groups
            .iter()
            .flatten()
            .map(|m| {
                self.epochs
                    .iter()
                    .map(|e| {
                        let p = if smoothed { &e.ps } else { &e.p };
                        let c = m * p * m.transpose();
                        [0, 1, 2].map(|i| c[(i, i)].sqrt())
                    })
                    .collect()
            })
            .collect()
    }

    /// Draw `sets` Monte Carlo sets of `runs` runs each from `rng` and score them as
    /// [`super::monte_carlo`] does: per set, group and epoch the run-averaged NEES against the
    /// two-sided 95 % bounds. `nees_factor` scales every drawn error by its square root: 1 for
    /// the consistent reference, above 1 for a filter whose errors are that much larger than
    /// its covariance says (an overconfident one), to show what the statistic sees of it.
    pub fn sets<R: Rng>(
        &self,
        sets: usize,
        runs: usize,
        nees_factor: f64,
        rng: &mut R,
    ) -> Vec<ReferenceGroup> {
        let scale = nees_factor.sqrt();
        let ne = self.epochs.len();
        let n = self.epochs[0].p.nrows();
        // Per group, Cholesky factors of the group covariance at every epoch.
        let chols = |smoothed: bool| -> Vec<Option<Vec<nalgebra::Cholesky<f64, nalgebra::Dyn>>>> {
            self.groups
                .iter()
                .map(|g| {
                    g.as_ref().map(|m| {
                        self.epochs
                            .iter()
                            .map(|e| {
                                let p = if smoothed { &e.ps } else { &e.p };
                                (m * p * m.transpose())
                                    .cholesky()
                                    .expect("a group covariance is positive definite")
                            })
                            .collect()
                    })
                })
                .collect()
        };
        let (cf, cs) = (chols(false), chols(true));
        let bounds = averaged_chi2_bounds(3, runs, 0.05);
        let ng = GROUPS.len();
        // [who][group][set] share inside; [who][group] NEES sum.
        let mut inside = vec![vec![Vec::with_capacity(sets); ng]; 2];
        let mut nees_sum = vec![vec![0.0; ng]; 2];
        let mut z = DVector::zeros(n);
        let draw = |rng: &mut R, z: &mut DVector<f64>| {
            for v in z.iter_mut() {
                let x: f64 = rng.sample(StandardNormal);
                *v = scale * x;
            }
        };
        for _ in 0..sets {
            // [who][group][epoch] NEES summed over the runs.
            let mut acc = vec![vec![vec![0.0; ne]; ng]; 2];
            for _ in 0..runs {
                // Filter: forward.
                let mut e = DVector::zeros(n);
                for (k, ep) in self.epochs.iter().enumerate() {
                    draw(rng, &mut z);
                    e = &ep.f * &e + &ep.f_noise * &z;
                    score(&self.groups, &cf, k, &e, &mut acc[0]);
                }
                // Smoother: backward from the last epoch.
                let mut es = DVector::zeros(n);
                for k in (0..ne).rev() {
                    let ep = &self.epochs[k];
                    draw(rng, &mut z);
                    es = &ep.b * &es + &ep.xi_factor * &z;
                    score(&self.groups, &cs, k, &es, &mut acc[1]);
                }
            }
            for who in 0..2 {
                for g in 0..ng {
                    if self.groups[g].is_none() {
                        continue;
                    }
                    let sums = &acc[who][g];
                    nees_sum[who][g] += sums.iter().sum::<f64>();
                    let ins = sums
                        .iter()
                        .filter(|&&x| (bounds.0..=bounds.1).contains(&(x / runs as f64)))
                        .count();
                    inside[who][g].push(ins as f64 / ne as f64);
                }
            }
        }
        let mut out = Vec::new();
        for (who, name) in [(0, "filter"), (1, "smoother")] {
            for (g, gname) in GROUPS.iter().enumerate() {
                if self.groups[g].is_none() {
                    continue;
                }
                out.push(ReferenceGroup {
                    who: name,
                    name: gname,
                    inside: inside[who][g].clone(),
                    mean_nees_per_dim: nees_sum[who][g] / (sets * runs * ne) as f64 / 3.0,
                });
            }
        }
        out
    }
}

fn score(
    groups: &[Option<DMatrix<f64>>],
    chols: &[Option<Vec<nalgebra::Cholesky<f64, nalgebra::Dyn>>>],
    k: usize,
    e: &DVector<f64>,
    acc: &mut [Vec<f64>],
) {
    for (g, m) in groups.iter().enumerate() {
        if let (Some(m), Some(c)) = (m, &chols[g]) {
            let eg = m * e;
            acc[g][k] += eg.dot(&c[k].solve(&eg));
        }
    }
}
