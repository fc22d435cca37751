//! Time update: the strapdown step on compensated increments, the error dynamics summed over
//! the propagation interval, the covariance propagated with its process noise, inflation.

use super::*;

impl Filter {
    /// Integrate one IMU increment (compensated with the estimated IMU errors) up to the time
    /// `t_end` (the sample's stamp; the increment's `dt` must span from the current time to
    /// it), and accumulate the error dynamics; propagates the covariance when the interval is
    /// full.
    pub fn propagate(&mut self, inc: &ImuIncrement) -> Result<(), FilterError> {
        let t_end = self.nav().t + inc.dt;
        self.propagate_to(inc, t_end, ExtraNoise::default())
    }

    /// [`Filter::propagate`] ending exactly at `t_end`, with extra process noise for the step.
    pub fn propagate_to(
        &mut self,
        inc: &ImuIncrement,
        t_end: f64,
        extra: ExtraNoise,
    ) -> Result<(), FilterError> {
        let compensated = self.compensation().apply(inc);
        self.rate_window.0 += inc.dtheta_ib_b.vector();
        self.rate_window.1 += inc.dt;
        let t0 = self.nav().t;
        self.strapdown
            .step_to(&compensated, t_end)
            .map_err(|source| FilterError::Strapdown { t_s: t0, source })?;
        let dt = compensated.dt;
        let omega = compensated.dtheta_ib_b.into_vector() / dt;
        let f_b = compensated.dv_ib_b.into_vector() / dt;
        self.omega_ib_b = omega;
        self.step_dt = dt;
        self.add_system_matrix(&omega, &f_b);
        self.f_count += 1;
        self.extra_var.0 += extra.attitude * dt;
        self.extra_var.1 += extra.velocity * dt;
        if self.nav().t - self.t_cov >= self.cfg.propagation_interval_s - 1e-9 {
            self.flush_covariance()?;
        }
        Ok(())
    }

    /// Add the continuous-time system matrix at the current state, for rates `omega_b`, `f_b`,
    /// to the running sum over the propagation interval (in place: no allocation per IMU
    /// sample).
    pub(super) fn add_system_matrix(&mut self, omega_b: &Vector3<f64>, f_b: &Vector3<f64>) {
        let s = *self.nav();
        let c_lb = *s.c_lb.matrix();
        let omega_ie = earth_rate_l(&s.c_el).into_vector();
        let omega_el = transport_rate_l(&s.c_el, s.h, &s.v_eb_l).into_vector();
        let f_l = c_lb * f_b;
        let k = curvature_l(&s.c_el, s.h);
        let inv_r = 0.5 * (k[(0, 0)] + k[(1, 1)]);
        let g = normal_gravity(sin_lat_of(&s.c_el), s.h);
        let ws2 = g * inv_r;
        let (gyro_tau, accel_tau) = (self.cfg.imu.gyro_gm.1, self.cfg.imu.accel_gm.1);
        let l = &self.layout;
        let (pos, vel, att) = (l.pos, l.vel, l.att);
        let mut f = SystemMatrix::new(&mut self.f_sum);
        f.add(pos, vel, &Matrix3::identity());
        f.add(pos, pos, &(-skew(&omega_el)));
        f.add(vel, att, &(-skew(&f_l)));
        f.add(vel, vel, &(-skew(&(omega_ie * 2.0 + omega_el))));
        f.add(
            vel,
            pos,
            &Matrix3::from_diagonal(&Vector3::new(-ws2, -ws2, 2.0 * ws2)),
        );
        f.add(att, att, &(-skew(&(omega_ie + omega_el))));
        if let Some(b) = l.gyro_bias {
            f.add(att, b, &(-c_lb));
        }
        if let Some(b) = l.gyro_gm {
            f.add(att, b, &(-c_lb));
            f.add(b, b, &(-Matrix3::identity() / gyro_tau));
        }
        if let Some(b) = l.accel_bias {
            f.add(vel, b, &(-c_lb));
        }
        if let Some(b) = l.accel_gm {
            f.add(vel, b, &(-c_lb));
            f.add(b, b, &(-Matrix3::identity() / accel_tau));
        }
        if let Some(b) = l.gyro_scale {
            f.add(att, b, &(-c_lb * Matrix3::from_diagonal(omega_b)));
        }
        if let Some(b) = l.accel_scale {
            f.add(vel, b, &(-c_lb * Matrix3::from_diagonal(f_b)));
        }
    }

    /// The diagonal of the process-noise density Q of the IMU model (Q is diagonal).
    pub(super) fn process_noise(&self) -> DVector<f64> {
        let m = &self.cfg.imu;
        let mut q = DVector::zeros(self.layout.n());
        let mut add = |b: crate::filter::layout::Block3, v: f64| {
            for i in b.range() {
                q[i] += v;
            }
        };
        add(self.layout.vel, m.accel_vrw.powi(2));
        add(self.layout.att, m.gyro_arw.powi(2));
        if let Some(b) = self.layout.gyro_gm {
            add(b, 2.0 * m.gyro_gm.0.powi(2) / m.gyro_gm.1);
        }
        if let Some(b) = self.layout.accel_gm {
            add(b, 2.0 * m.accel_gm.0.powi(2) / m.accel_gm.1);
        }
        q
    }

    /// A copy whose covariance is propagated to the current time, for reading the sigmas at an
    /// output epoch without changing the filter (the copy records nothing for the smoother).
    pub fn flushed(&self) -> Result<Filter, FilterError> {
        let mut f = self.clone();
        f.disable_log();
        f.flush_covariance()?;
        Ok(f)
    }

    /// Propagate the covariance over the IMU steps accumulated since the last propagation.
    pub fn flush_covariance(&mut self) -> Result<(), FilterError> {
        if self.f_count == 0 {
            return Ok(());
        }
        let t_now = self.nav().t;
        let dt = t_now - self.t_cov;
        let f = &self.f_sum / self.f_count as f64;
        let n = self.layout.n();
        // Phi = I + F dt + (F dt)^2 / 2 and Qd = Q dt + (F Q + Q F^T) dt^2 / 2 + F Q F^T dt^3 / 3,
        // Q diagonal. F has nonzero rows only for the states with dynamics (navigation, the
        // Gauss-Markov biases), so Phi - I = A is zero outside those rows `r`, and
        // Phi P Phi^T = P + A P + (A P)^T + A P A^T is built from the r x n block of A alone:
        // the same covariance as the full products (to rounding) at a third of their work.
        let rows: Vec<usize> = (0..n)
            .filter(|&i| f.row(i).iter().any(|&x| x != 0.0))
            .collect();
        let r = rows.len();
        let f_r = DMatrix::from_fn(r, n, |a, j| f[(rows[a], j)]);
        let f_rr = DMatrix::from_fn(r, r, |a, b| f_r[(a, rows[b])]);
        // Rows r of F F: F[k, :] is zero for k outside r.
        let a_r = &f_r * dt + (&f_rr * &f_r) * (dt * dt * 0.5);
        let q_diag = self.process_noise();
        let fq_r = DMatrix::from_fn(r, n, |a, j| f_r[(a, j)] * q_diag[j]);
        let fqf = &fq_r * f_r.transpose() * (dt.powi(3) / 3.0);
        let ap = &a_r * &self.p;
        let apa = &ap * a_r.transpose();
        let h = dt * dt / 2.0;
        for (a, &i) in rows.iter().enumerate() {
            for j in 0..n {
                let x = ap[(a, j)] + fq_r[(a, j)] * h;
                self.p[(i, j)] += x;
                self.p[(j, i)] += x;
            }
        }
        for (a, &i) in rows.iter().enumerate() {
            for (b, &j) in rows.iter().enumerate() {
                self.p[(i, j)] += apa[(a, b)] + fqf[(a, b)];
            }
        }
        for (i, q) in q_diag.iter().enumerate() {
            self.p[(i, i)] += q * dt;
        }
        if self.extra_var != (0.0, 0.0) {
            let mut d = NoiseDiagonal::new(&mut self.p);
            d.add3(self.layout.att, self.extra_var.0);
            d.add3(self.layout.vel, self.extra_var.1);
        }
        self.asym_removed = self.asym_removed.max(symmetrize(&mut self.p));
        if let Some(log) = &mut self.log {
            let mut phi = DMatrix::identity(n, n);
            for (a, &i) in rows.iter().enumerate() {
                for j in 0..n {
                    phi[(i, j)] += a_r[(a, j)];
                }
            }
            log.push(LogEntry::Propagated {
                t: t_now,
                phi,
                p_minus: self.p.clone(),
            });
        }
        self.f_sum.fill(0.0);
        self.f_count = 0;
        self.extra_var = (0.0, 0.0);
        self.t_cov = t_now;
        Ok(())
    }

    /// The covariance with its navigation block (position, velocity, attitude and their
    /// cross-covariances with the rest) scaled as by `lambda` (`S P S`, `S = sqrt(lambda)` on
    /// the navigation states).
    pub(super) fn nav_scaled(&self, lambda: f64) -> DMatrix<f64> {
        // P + (lambda - 1) P_nn, P_nn the navigation block of P (position, velocity,
        // attitude with their cross-covariances) and zero elsewhere: the navigation variances
        // grow by lambda and their cross-covariances with the sensor states stay. The added
        // term is positive semi-definite (a principal block of P), so the inflation is a
        // process noise the smoother can take: scaling the whole rows and columns instead
        // (S P S) is not a positive increment, and the smoother's covariance then went
        // negative on a real MEMS set.
        let n = self.layout.n();
        let mut nav = vec![false; n];
        for b in [self.layout.pos, self.layout.vel, self.layout.att] {
            for i in b.range() {
                nav[i] = true;
            }
        }
        let k = lambda - 1.0;
        DMatrix::from_fn(n, n, |i, j| {
            self.p[(i, j)] * if nav[i] && nav[j] { 1.0 + k } else { 1.0 }
        })
    }

    /// Scale the navigation block of the covariance as by `lambda` (see [`Filter::update`]'s
    /// recovery), propagated to the current time first; the smoother sees a propagation with
    /// `Phi = I`.
    pub fn inflate_nav(&mut self, lambda: f64) -> Result<(), FilterError> {
        self.flush_covariance()?;
        self.p = self.nav_scaled(lambda.clamp(1.0, MAX_INFLATION));
        self.log_inflation();
        Ok(())
    }

    /// Record a covariance inflation for the smoother: a propagation with `Phi = I`.
    pub(super) fn log_inflation(&mut self) {
        if let Some(log) = &mut self.log {
            let n = self.layout.n();
            log.push(LogEntry::Propagated {
                t: self.strapdown.state().t,
                phi: DMatrix::identity(n, n),
                p_minus: self.p.clone(),
            });
        }
    }
}
