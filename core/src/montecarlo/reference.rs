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
//! **Filter and smoother together.** The smoothed error is independent of the data, and the
//! filter's estimate minus the smoother's, `d = e - es`, is a function of the data (of the
//! innovations after the epoch), so `e = es + d` with `es` and `d` independent. `d` is a backward
//! Gauss-Markov chain with the same transitions (`d_k = B d_{k+1} + eta`, covariance `P_k - Ps_k`),
//! so one backward pass draws both errors of a run with their cross-correlation (`Cov(e, es) = Ps`);
//! the filter's forward chain is kept as a check: `B_k P_{k+1} = P_k F_k^T` at every epoch (the
//! lag covariance of the filter's error from both sides, [`Reference::transition_mismatch`]).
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
    /// Smoother transition from this epoch's successor back to it (`es_k = B es_{k+1} + xi`).
    b: DMatrix<f64>,
    /// Its noise covariance.
    xi: DMatrix<f64>,
    /// A factor of `xi` (of `Ps` at the last epoch).
    xi_factor: DMatrix<f64>,
    /// A factor of the noise of `d = e - es` from the successor (of `P - Ps` at the last epoch).
    d_factor: DMatrix<f64>,
    /// Smoothed covariance at the epoch.
    ps: DMatrix<f64>,
}

/// Builds a [`Reference`] from a run's final stream.
#[derive(Clone, Debug)]
pub struct ReferenceBuilder {
    n: usize,
    /// First index of the attitude block (for the reset), if the states have one.
    att: Option<usize>,
    groups: Vec<(&'static str, DMatrix<f64>)>,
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

/// `m` made symmetric (the filter's own [`crate::filter::engine::symmetrize`]).
fn symmetric(mut m: DMatrix<f64>) -> DMatrix<f64> {
    crate::filter::engine::symmetrize(&mut m);
    m
}

fn finite(m: &[f64]) -> bool {
    m.iter().all(|x| x.is_finite())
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
    /// A builder for a filter of `layout` starting with covariance `p0`, scoring the groups of
    /// [`GROUPS`] that it estimates.
    pub fn new(layout: &StateLayout, p0: &DMatrix<f64>) -> Self {
        let n = layout.n();
        let groups = GROUPS
            .iter()
            .zip(group_maps(layout, n))
            .filter_map(|(name, m)| m.map(|m| (*name, m)))
            .collect();
        Self::general(p0, Some(layout.att.range().start), groups)
    }

    /// A builder for any linear error state: covariance `p0` at the start, the attitude block's
    /// first index `att` (needed only by corrections with a reset) and the scored groups, each a
    /// 3 x n map from the state to the group's error.
    pub fn general(
        p0: &DMatrix<f64>,
        att: Option<usize>,
        groups: Vec<(&'static str, DMatrix<f64>)>,
    ) -> Self {
        let n = p0.nrows();
        assert!(
            groups.iter().all(|(_, m)| m.nrows() == 3 && m.ncols() == n),
            "each group maps the {n} states to 3 components"
        );
        Self {
            n,
            att,
            groups,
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
                if !finite(phi.as_slice()) {
                    self.failure = Some(format!("a transition that is not finite at {t} s"));
                    return;
                }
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
                // A covariance that is not finite would reach the eigen-decompositions of
                // `finish`; stop at it (a later Cholesky fails on it too, if there is a later
                // propagation).
                if !finite(p_plus.as_slice()) || !finite(dx.as_slice()) {
                    self.failure = Some(format!("a correction that is not finite at {t} s"));
                    return;
                }
                let mut g_inv = identity(self.n);
                if *reset {
                    let Some(a) = self.att else {
                        self.failure = Some(format!("a reset at {t} s without attitude states"));
                        return;
                    };
                    let c = nalgebra::Vector3::new(dx[a], dx[a + 1], dx[a + 2]);
                    let g = crate::filter::error_state::attitude_reset(&c);
                    let gi = g.try_inverse().expect("I + [c x]/2 is invertible");
                    g_inv.view_mut((a, a), (3, 3)).copy_from(&gi);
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
            Final::Output { nav, .. } => self.output(nav.t),
            Final::Measurement(_) => {}
        }
    }

    /// A scored epoch at `t`, at the current stage.
    pub fn output(&mut self, t: f64) {
        let n = self.n;
        let f = std::mem::replace(&mut self.f_acc, identity(n));
        let b = std::mem::replace(&mut self.b_acc, identity(n));
        let xi = std::mem::replace(&mut self.xi_acc, DMatrix::zeros(n, n));
        if let Some(prev) = self.epochs.last_mut() {
            prev.b = b;
            prev.xi = xi;
        }
        let zero = DMatrix::zeros(n, n);
        self.epochs.push(RefEpoch {
            t,
            p: self.cur.clone(),
            f,
            b: identity(n),
            xi: zero.clone(),
            xi_factor: zero.clone(),
            d_factor: zero.clone(),
            ps: zero,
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
        let last = self.epochs.len() - 1;
        let ps_last = symmetric(&self.b_acc * &self.cur * self.b_acc.transpose() + &self.xi_acc);
        let mut worst = self.worst;
        let mut factor = |m: &DMatrix<f64>, scale: &DMatrix<f64>| {
            let (f, w) = psd_factor(m, scale);
            worst = worst.max(w);
            f
        };
        // The last epoch's errors are drawn from Ps and P - Ps themselves.
        {
            let e = &mut self.epochs[last];
            e.xi_factor = factor(&ps_last, &ps_last);
            e.d_factor = factor(&symmetric(&e.p - &ps_last), &e.p);
            e.ps = ps_last;
        }
        for k in (0..last).rev() {
            let (ps, d_noise) = {
                let (e, next) = (&self.epochs[k], &self.epochs[k + 1]);
                let ps = symmetric(&e.b * &next.ps * e.b.transpose() + &e.xi);
                let d_next = &next.p - &next.ps;
                let d_noise = symmetric(&e.p - &ps - &e.b * d_next * e.b.transpose());
                (ps, d_noise)
            };
            let e = &mut self.epochs[k];
            e.xi_factor = factor(&e.xi, &ps);
            e.d_factor = factor(&d_noise, &e.p);
            e.ps = ps;
        }
        Ok(Reference {
            epochs: self.epochs,
            groups: self.groups,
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

/// The covariance of the group that `m` maps to, at epoch `e`: the filter's or the smoothed.
fn group_cov(m: &DMatrix<f64>, e: &RefEpoch, smoothed: bool) -> DMatrix<f64> {
    let p = if smoothed { &e.ps } else { &e.p };
    m * p * m.transpose()
}

/// What an exactly consistent filter and smoother with one run's covariance history score.
#[derive(Clone, Debug)]
pub struct Reference {
    epochs: Vec<RefEpoch>,
    groups: Vec<(&'static str, DMatrix<f64>)>,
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
    /// Per set, the mean NEES over its runs and epochs divided by 3 (the Monte Carlo's
    /// "mean NEES/dim" of one set).
    pub set_mean_nees_per_dim: Vec<f64>,
    /// Per set, the run-averaged NEES at the first epoch divided by 3.
    pub set_first_nees_per_dim: Vec<f64>,
}

impl Reference {
    /// Scored epoch times [s].
    pub fn times(&self) -> Vec<f64> {
        self.epochs.iter().map(|e| e.t).collect()
    }

    /// Sigmas (square roots of the diagonal) of each group's covariance block at every epoch,
    /// filter (`smoothed` false) or smoother: `[group][epoch]`.
    pub fn group_sigmas(&self, smoothed: bool) -> Vec<Vec<[f64; 3]>> {
        self.groups
            .iter()
            .map(|(_, m)| {
                self.epochs
                    .iter()
                    .map(|e| {
                        let c = group_cov(m, e, smoothed);
                        [0, 1, 2].map(|i| c[(i, i)].sqrt())
                    })
                    .collect()
            })
            .collect()
    }

    /// The filter's covariance and the smoothed one at epoch `k`.
    pub fn covariances(&self, k: usize) -> (&DMatrix<f64>, &DMatrix<f64>) {
        (&self.epochs[k].p, &self.epochs[k].ps)
    }

    /// The largest difference between the lag covariance of the filter's error as the forward
    /// chain gives it (`Cov(e_{k+1}, e_k) = F_k P_k`) and as the backward one does
    /// (`(B_k P_{k+1})^T`), over the epochs and elements, each relative to the two sigmas it
    /// joins. Rounding only, unless a transition is composed wrongly.
    pub fn transition_mismatch(&self) -> f64 {
        let mut worst: f64 = 0.0;
        for k in 0..self.epochs.len().saturating_sub(1) {
            let (e, next) = (&self.epochs[k], &self.epochs[k + 1]);
            let fwd = &next.f * &e.p;
            let bwd = (&e.b * &next.p).transpose();
            for i in 0..fwd.nrows() {
                for j in 0..fwd.ncols() {
                    let s = (next.p[(i, i)] * e.p[(j, j)]).sqrt().max(1e-300);
                    worst = worst.max((fwd[(i, j)] - bwd[(i, j)]).abs() / s);
                }
            }
        }
        worst
    }

    /// One run's errors at the epochs, drawn jointly: the filter's and the smoother's, each
    /// scaled by `scale`.
    pub fn draw_run<R: Rng>(
        &self,
        scale: f64,
        rng: &mut R,
    ) -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
        let ne = self.epochs.len();
        let n = self.epochs[0].p.nrows();
        let mut z = DVector::zeros(n);
        let mut draw = |rng: &mut R| {
            for v in z.iter_mut() {
                let x: f64 = rng.sample(StandardNormal);
                *v = scale * x;
            }
            z.clone()
        };
        let mut es = DVector::zeros(n);
        let mut d = DVector::zeros(n);
        let mut filt = vec![DVector::zeros(n); ne];
        let mut smooth = vec![DVector::zeros(n); ne];
        for k in (0..ne).rev() {
            let ep = &self.epochs[k];
            es = &ep.b * &es + &ep.xi_factor * draw(rng);
            d = &ep.b * &d + &ep.d_factor * draw(rng);
            filt[k] = &es + &d;
            smooth[k] = es.clone();
        }
        (filt, smooth)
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
        assert!(runs > 0, "a set needs at least one run");
        let scale = nees_factor.sqrt();
        let ne = self.epochs.len();
        // Per group, Cholesky factors of the group covariance at every epoch.
        let chols = |smoothed: bool| -> Vec<Vec<nalgebra::Cholesky<f64, nalgebra::Dyn>>> {
            self.groups
                .iter()
                .map(|(_, m)| {
                    self.epochs
                        .iter()
                        .map(|e| {
                            group_cov(m, e, smoothed)
                                .cholesky()
                                .expect("a group covariance is positive definite")
                        })
                        .collect()
                })
                .collect()
        };
        let chols = [chols(false), chols(true)];
        let bounds = averaged_chi2_bounds(3, runs, 0.05);
        let ng = self.groups.len();
        // [who][group][set] share inside; [who][group] NEES sum.
        let mut inside = vec![vec![Vec::with_capacity(sets); ng]; 2];
        let mut nees_sum = vec![vec![0.0; ng]; 2];
        let mut set_means = vec![vec![Vec::with_capacity(sets); ng]; 2];
        let mut set_firsts = vec![vec![Vec::with_capacity(sets); ng]; 2];
        for _ in 0..sets {
            // [who][group][epoch] NEES summed over the runs.
            let mut acc = vec![vec![vec![0.0; ne]; ng]; 2];
            for _ in 0..runs {
                let (filt, smooth) = self.draw_run(scale, rng);
                for (who, errors) in [filt, smooth].iter().enumerate() {
                    for (g, (_, m)) in self.groups.iter().enumerate() {
                        for (k, e) in errors.iter().enumerate() {
                            let eg = m * e;
                            acc[who][g][k] += eg.dot(&chols[who][g][k].solve(&eg));
                        }
                    }
                }
            }
            for who in 0..2 {
                for g in 0..ng {
                    let sums = &acc[who][g];
                    let total = sums.iter().sum::<f64>();
                    nees_sum[who][g] += total;
                    set_means[who][g].push(total / (runs * ne) as f64 / 3.0);
                    set_firsts[who][g].push(sums[0] / runs as f64 / 3.0);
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
            for (g, (gname, _)) in self.groups.iter().enumerate() {
                out.push(ReferenceGroup {
                    who: name,
                    name: gname,
                    inside: inside[who][g].clone(),
                    mean_nees_per_dim: nees_sum[who][g] / (sets * runs * ne) as f64 / 3.0,
                    set_mean_nees_per_dim: set_means[who][g].clone(),
                    set_first_nees_per_dim: set_firsts[who][g].clone(),
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A small linear system whose filter and smoother errors are simulated directly: position,
    /// velocity and a bias; position plus bias measured at every step, velocity at every third
    /// (two corrections at one time), outputs after the propagation of every tenth step (before
    /// that step's corrections, as the estimator's are).
    struct Linear {
        phi: DMatrix<f64>,
        q: DMatrix<f64>,
        p0: DMatrix<f64>,
        h: [DMatrix<f64>; 2],
        r: [f64; 2],
        steps: usize,
    }

    impl Linear {
        fn new() -> Self {
            let dt = 0.1;
            Self {
                phi: DMatrix::from_row_slice(3, 3, &[1.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
                q: DMatrix::from_diagonal(&(DVector::from_vec(vec![1e-4, 1e-2, 1e-5]) * dt)),
                p0: DMatrix::from_diagonal(&DVector::from_vec(vec![4.0, 1.0, 1.0])),
                h: [
                    DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 1.0]),
                    DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 0.0]),
                ],
                r: [0.25, 0.04],
                steps: 200,
            }
        }

        fn updates(&self, step: usize) -> Vec<usize> {
            if step.is_multiple_of(3) {
                vec![0, 1]
            } else {
                vec![0]
            }
        }

        fn gain(&self, p: &DMatrix<f64>, j: usize) -> DMatrix<f64> {
            let h = &self.h[j];
            let s = (h * p * h.transpose())[(0, 0)] + self.r[j];
            p * h.transpose() / s
        }

        /// The covariance history as the filter logs it, into a builder.
        fn reference(&self) -> Reference {
            let id = DMatrix::identity(3, 3);
            let mut b = ReferenceBuilder::general(&self.p0, None, vec![("all", id.clone())]);
            let mut p = self.p0.clone();
            for step in 1..=self.steps {
                let t = step as f64 * 0.1;
                p = &self.phi * &p * self.phi.transpose() + &self.q;
                b.push(&Final::Log(LogEntry::Propagated {
                    t,
                    phi: self.phi.clone(),
                    p_minus: p.clone(),
                }));
                if step.is_multiple_of(10) {
                    b.output(t);
                }
                for j in self.updates(step) {
                    let k = self.gain(&p, j);
                    let a = &id - &k * &self.h[j];
                    p = &a * &p * a.transpose() + &k * k.transpose() * self.r[j];
                    b.push(&Final::Log(LogEntry::Corrected {
                        t,
                        dx: DVector::zeros(3),
                        p_plus: p.clone(),
                        reset: false,
                    }));
                }
            }
            b.finish().unwrap()
        }

        /// One run simulated: the filter's and the plain RTS smoother's errors at the outputs.
        fn simulate<R: Rng>(&self, rng: &mut R) -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
            let id = DMatrix::identity(3, 3);
            let normal = |rng: &mut R| -> f64 { rng.sample(StandardNormal) };
            let l0 = self.p0.clone().cholesky().unwrap().l();
            let lq = self.q.map(f64::sqrt);
            // Stages: (error, covariance, is the a priori stage of a step, output here).
            let mut stages = Vec::new();
            let mut e = &l0 * DVector::from_fn(3, |_, _| normal(rng));
            let mut p = self.p0.clone();
            stages.push((e.clone(), p.clone(), false, false));
            for step in 1..=self.steps {
                e = &self.phi * &e + &lq * DVector::from_fn(3, |_, _| normal(rng));
                p = &self.phi * &p * self.phi.transpose() + &self.q;
                stages.push((e.clone(), p.clone(), true, step.is_multiple_of(10)));
                for j in self.updates(step) {
                    let k = self.gain(&p, j);
                    let a = &id - &k * &self.h[j];
                    // Innovation z - H x^- = -H e + v: the error after is (I - K H) e + K v.
                    e = &a * &e + &k * (self.r[j].sqrt() * normal(rng));
                    p = &a * &p * a.transpose() + &k * k.transpose() * self.r[j];
                    stages.push((e.clone(), p.clone(), false, false));
                }
            }
            // Plain RTS on the errors, backward: across a propagation
            // es_j = e_j + A (es_{j+1} - e_{j+1}), A = P_j Phi^T P_{j+1}^-1; across an update
            // the smoothed error is the same.
            let last = stages.len() - 1;
            let mut es = stages[last].0.clone();
            let (mut filt, mut smooth) = (Vec::new(), Vec::new());
            for j in (0..last).rev() {
                let (next_e, next_p, next_prior, next_out) = &stages[j + 1];
                if *next_out {
                    filt.push(next_e.clone());
                    smooth.push(es.clone());
                }
                if *next_prior {
                    let (e_j, p_j, _, _) = &stages[j];
                    let a =
                        (next_p.clone().cholesky().unwrap().solve(&(&self.phi * p_j))).transpose();
                    es = e_j + a * (&es - next_e);
                }
            }
            filt.reverse();
            smooth.reverse();
            (filt, smooth)
        }
    }

    /// Correlations of the pairs (filter k+1, filter k), (smoother k, smoother k+1) and
    /// (filter k, smoother k) over `runs` runs of `draw`: `[kind][epoch][i * 3 + j]`.
    fn correlations(
        runs: usize,
        mut draw: impl FnMut() -> (Vec<DVector<f64>>, Vec<DVector<f64>>),
    ) -> Vec<Vec<Vec<f64>>> {
        let samples: Vec<_> = (0..runs).map(|_| draw()).collect();
        let ne = samples[0].0.len();
        let pairs = |kind: usize, k: usize| -> Vec<(DVector<f64>, DVector<f64>)> {
            samples
                .iter()
                .map(|(f, s)| match kind {
                    0 => (f[k + 1].clone(), f[k].clone()),
                    1 => (s[k].clone(), s[k + 1].clone()),
                    _ => (f[k].clone(), s[k].clone()),
                })
                .collect()
        };
        (0..3)
            .map(|kind| {
                (0..ne - 1)
                    .map(|k| {
                        let ps = pairs(kind, k);
                        let mut c = vec![0.0; 9];
                        for i in 0..3 {
                            for j in 0..3 {
                                let (mut xy, mut xx, mut yy) = (0.0, 0.0, 0.0);
                                for (x, y) in &ps {
                                    xy += x[i] * y[j];
                                    xx += x[i] * x[i];
                                    yy += y[j] * y[j];
                                }
                                c[i * 3 + j] = xy / (xx * yy).sqrt();
                            }
                        }
                        c
                    })
                    .collect()
            })
            .collect()
    }

    /// The reference's joint draws against the simulated filter and plain RTS smoother: every
    /// lag correlation of the filter's errors, of the smoother's and between the two at one
    /// epoch agrees within 5 standard errors of the difference of two sample correlations
    /// (sqrt(2 / runs)). Drawing the filter's and the smoother's errors independently, a wrong
    /// transition or noise in either chain, or a smoother error not carried over the
    /// corrections fails it.
    #[test]
    fn the_reference_draws_what_a_simulated_filter_and_smoother_give() {
        let sys = Linear::new();
        let reference = sys.reference();
        assert!(reference.clipped < 1e-9, "clipped {}", reference.clipped);
        assert!(
            reference.transition_mismatch() < 1e-9,
            "{}",
            reference.transition_mismatch()
        );
        let runs = 20_000;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let truth = correlations(runs, || sys.simulate(&mut rng));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let drawn = correlations(runs, || reference.draw_run(1.0, &mut rng));
        let tol = 5.0 * (2.0 / runs as f64).sqrt();
        let mut worst: f64 = 0.0;
        let mut fs_mean = 0.0;
        for kind in 0..3 {
            for (a, b) in truth[kind].iter().zip(&drawn[kind]) {
                for (x, y) in a.iter().zip(b) {
                    worst = worst.max((x - y).abs());
                }
                if kind == 2 {
                    fs_mean += a[8] / truth[2].len() as f64;
                }
            }
        }
        // The bias's filter and smoother errors are strongly correlated (else the test of the
        // joint draw would be weak).
        assert!(fs_mean > 0.5, "{fs_mean}");
        assert!(
            worst < tol,
            "largest correlation difference {worst} (tolerance {tol})"
        );
    }

    /// A correction whose covariance is not finite (a broken filter's log) makes the builder
    /// fail, naming its time, instead of reaching the eigen-decompositions with it; so does a
    /// covariance that is not positive definite.
    #[test]
    fn a_broken_history_is_refused_with_its_time() {
        let id = DMatrix::identity(3, 3);
        let entries = |p_plus: DMatrix<f64>| {
            let mut b = ReferenceBuilder::general(&id, None, vec![("all", id.clone())]);
            b.push(&Final::Log(LogEntry::Propagated {
                t: 0.1,
                phi: id.clone(),
                p_minus: &id * 2.0,
            }));
            b.output(0.1);
            b.push(&Final::Log(LogEntry::Corrected {
                t: 0.2,
                dx: DVector::zeros(3),
                p_plus,
                reset: false,
            }));
            b.finish()
        };
        let mut nan = id.clone();
        nan[(1, 1)] = f64::NAN;
        let e = entries(nan).unwrap_err();
        assert!(e.contains("not finite at 0.2 s"), "{e}");
        assert!(entries(id.clone()).is_ok());
        let mut b = ReferenceBuilder::general(&id, None, vec![("all", id.clone())]);
        b.push(&Final::Log(LogEntry::Propagated {
            t: 0.3,
            phi: id.clone(),
            p_minus: -&id,
        }));
        let e = b.finish().unwrap_err();
        assert!(e.contains("not positive definite at 0.3 s"), "{e}");
    }

    /// The covariances of the simulated errors are the reference's: its filter's P (the log's)
    /// and its smoothed Ps (the second form of the RTS covariance), at every epoch.
    #[test]
    fn the_reference_covariances_are_those_of_the_simulated_errors() {
        let sys = Linear::new();
        let reference = sys.reference();
        let runs = 20_000;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let samples: Vec<_> = (0..runs).map(|_| sys.simulate(&mut rng)).collect();
        let ne = reference.times().len();
        assert_eq!(samples[0].0.len(), ne);
        for k in 0..ne {
            let (p, ps) = reference.covariances(k);
            for (who, cov) in [(0, p), (1, ps)] {
                for i in 0..3 {
                    let var = samples
                        .iter()
                        .map(|(f, s)| {
                            if who == 0 {
                                f[k][i] * f[k][i]
                            } else {
                                s[k][i] * s[k][i]
                            }
                        })
                        .sum::<f64>()
                        / runs as f64;
                    // A sample variance's relative standard error is sqrt(2 / runs).
                    let rel = var / cov[(i, i)] - 1.0;
                    assert!(
                        rel.abs() < 5.0 * (2.0 / runs as f64).sqrt(),
                        "epoch {k}, {} {i}: {var} vs {}",
                        ["filter", "smoother"][who],
                        cov[(i, i)]
                    );
                }
            }
        }
    }
}
