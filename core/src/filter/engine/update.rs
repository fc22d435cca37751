//! Measurement update: the linearisation point, the iterated update with gating and recovery,
//! the correction fed back.

use super::*;

impl Filter {
    /// The navigation state and estimates after applying a correction `dx` (not committed):
    /// [`inject`] for the navigation states, addition for the others.
    pub fn corrected(
        &self,
        nav: &NavState,
        est: &DVector<f64>,
        dx: &DVector<f64>,
    ) -> (NavState, DVector<f64>) {
        corrected(&self.layout, nav, est, dx)
    }

    /// The point at which a model is linearised: the current state.
    pub fn lin_point(&self) -> LinPoint<'_> {
        self.lin_point_at_rest(self.at_rest(self.nav().t))
    }

    /// [`Filter::lin_point`] with the rest already judged.
    fn lin_point_at_rest(&self, at_rest: bool) -> LinPoint<'_> {
        LinPoint {
            nav: *self.nav(),
            est: std::borrow::Cow::Borrowed(&self.est),
            omega_ib_b: self.omega_ib_b,
            layout: &self.layout,
            at_rest,
        }
    }

    /// The normalised innovation squared of `model` at the current state and covariance,
    /// without updating (the covariance is propagated to the current time first, as an
    /// update would).
    pub fn nis(&mut self, model: &dyn MeasurementModel) -> Result<f64, FilterError> {
        self.flush_covariance()?;
        let lin = model.linearize(&self.lin_point());
        nis_of(&lin, &self.p, &model.noise()).ok_or(FilterError::NotPositiveDefinite {
            t_s: self.nav().t,
            during: "innovation covariance",
        })
    }

    /// Measurement update with `model`, gated as `gate` says.
    pub fn update(
        &mut self,
        model: &dyn MeasurementModel,
        gate: Gate,
    ) -> Result<UpdateOutcome, FilterError> {
        let t = self.nav().t;
        self.flush_covariance()?;
        if model.takes_rate_window() {
            self.rate_window = (Vector3::zeros(), 0.0);
        }
        let n = self.layout.n();
        let m = model.dim();
        let r = model.noise();
        let nav0 = *self.nav();
        let est0 = self.est.clone();
        // Judged once, before any inflation, for the first linearisation and the iterations
        // alike; and for a rest update, whether the velocity it is applied to is that of a
        // vehicle at rest.
        let rest = self.at_rest(t);
        let rest_consistent = model.declares_rest() && self.velocity_consistent_with_rest();
        let lin0 = model.linearize(&self.lin_point_at_rest(rest));
        let Some(first_nis) = nis_of(&lin0, &self.p, &r) else {
            return Err(FilterError::NotPositiveDefinite {
                t_s: t,
                during: "innovation covariance",
            });
        };
        let mut inflation = None;
        match gate {
            Gate::Off => {}
            Gate::On(limit) => {
                if first_nis > limit {
                    return Ok(UpdateOutcome {
                        nis: first_nis,
                        dim: m,
                        rejected: true,
                        inflation: None,
                        fading: None,
                        reopened: false,
                    });
                }
            }
            Gate::Recover(limit) => {
                if first_nis > limit {
                    // The navigation block is inflated by lambda (P <- P + (lambda - 1) P_nn,
                    // see nav_scaled: still a covariance); NIS(lambda) falls monotonically in
                    // lambda: find lambda with NIS = m by bisection in log(lambda), at most
                    // MAX_INFLATION.
                    let nis_at = |lam: f64| {
                        nis_of(&lin0, &self.nav_scaled(lam), &r).unwrap_or(f64::INFINITY)
                    };
                    let target = m as f64;
                    let (mut lo, mut hi) = (0.0f64, MAX_INFLATION.ln());
                    if nis_at(hi.exp()) <= target {
                        for _ in 0..50 {
                            let mid = 0.5 * (lo + hi);
                            if nis_at(mid.exp()) > target {
                                lo = mid;
                            } else {
                                hi = mid;
                            }
                        }
                    }
                    let lambda = hi.exp();
                    self.p = self.nav_scaled(lambda);
                    self.log_inflation();
                    inflation = Some(lambda);
                }
            }
        }
        let mut dx = DVector::zeros(n);
        let mut kh = None;
        for it in 0..self.cfg.iterations.max(1) {
            let lin = if it == 0 {
                lin0.clone()
            } else {
                let (nav_i, est_i) = corrected(&self.layout, &nav0, &est0, &dx);
                model.linearize(&LinPoint {
                    nav: nav_i,
                    est: std::borrow::Cow::Owned(est_i),
                    omega_ib_b: self.omega_ib_b,
                    layout: &self.layout,
                    at_rest: rest,
                })
            };
            let hm = &lin.h;
            let s = hm * &self.p * hm.transpose() + &r;
            let Some(chol) = s.cholesky() else {
                return Err(FilterError::NotPositiveDefinite {
                    t_s: t,
                    during: "innovation covariance",
                });
            };
            // K = P H^T S^-1
            let pht = &self.p * hm.transpose();
            let k = chol.solve(&pht.transpose()).transpose();
            // IEKF: dx_{i+1} = K (nu_i + H_i dx_i)
            let innov = &lin.innovation + hm * &dx;
            dx = &k * innov;
            kh = Some((k, lin.h, pht));
        }
        let (k, hm, pht) = kh.expect("at least one iteration");
        // Joseph form, P = (I - K H) P (I - K H)^T + K R K^T, in products of inner dimension m:
        // M = (I - K H) P = P - K (P H^T)^T, then M (I - K H)^T = M - (M H^T) K^T. (Multiplied
        // out further, P - K pht^T - pht K^T + K S K^T is a cancelling difference that lost
        // digits for a measurement much finer than the prior.)
        let m_p = &self.p - &k * pht.transpose();
        self.p = &m_p - (&m_p * hm.transpose()) * k.transpose() + &k * &r * k.transpose();
        self.asym_removed = self.asym_removed.max(symmetrize(&mut self.p));
        if self.p.clone().cholesky().is_none() {
            return Err(FilterError::NotPositiveDefinite {
                t_s: t,
                during: "measurement update",
            });
        }
        // The covariance of the error relative to the corrected state (error_state's reset).
        let att = self.layout.att;
        att.transform_cov(&mut self.p, &attitude_reset(&att.get(&dx)));
        self.asym_removed = self.asym_removed.max(symmetrize(&mut self.p));
        let (nav, est) = corrected(&self.layout, &nav0, &est0, &dx);
        self.strapdown.set_state(nav);
        self.est = est;
        if model.declares_rest() {
            self.declare_rest(t, rest_consistent);
        }
        if let Some(log) = &mut self.log {
            log.push(LogEntry::Corrected {
                t,
                dx,
                p_plus: self.p.clone(),
                reset: true,
            });
        }
        Ok(UpdateOutcome {
            nis: first_nis,
            dim: m,
            rejected: false,
            inflation,
            fading: None,
            reopened: false,
        })
    }
}

/// The normalised innovation squared of `lin` with covariance `p` and measurement noise `r`
/// (`None`: the innovation covariance is not positive definite).
fn nis_of(lin: &Linearized, p: &DMatrix<f64>, r: &DMatrix<f64>) -> Option<f64> {
    let s = &lin.h * p * lin.h.transpose() + r;
    s.cholesky()
        .map(|c| lin.innovation.dot(&c.solve(&lin.innovation)))
}

/// The navigation state and estimates after a correction `dx` of the whole error state.
pub fn corrected(
    layout: &StateLayout,
    nav: &NavState,
    est: &DVector<f64>,
    dx: &DVector<f64>,
) -> (NavState, DVector<f64>) {
    let e = NavError::new(layout.pos.get(dx), layout.vel.get(dx), layout.att.get(dx));
    let s = inject(nav, &e);
    let mut out = est.clone();
    for i in layout.additive() {
        out[i] += dx[i];
    }
    (s, out)
}
