//! The filter engine: navigation state, IMU and sensor error estimates, covariance; IMU steps
//! (navigation equations plus the error dynamics), covariance propagation, measurement updates.
//!
//! Error dynamics (psi-angle form, Benson 1975; Groves (2013) section 14.2 in L), with the
//! error state of [`super::error_state`]:
//! `dp' = dv - omega_el x dp`,
//! `dv' = -[f_l x] psi + c_lb df_b - (2 omega_ie + omega_el) x dv + dg`,
//! `psi' = -omega_il x psi + c_lb domega_b`, with `dg = -omega_s^2 dp_h + 2 omega_s^2 dp_z`,
//! `domega_b = -db_g - diag(omega_b) ds_g - n_g`, `df_b = -db_a - diag(f_b) ds_a - n_a`,
//! and `b' = -b / tau + w` for Gauss-Markov states.
//!
//! Discretisation: the system matrix F is averaged over the propagation interval (every IMU
//! step adds its F), then `Phi = I + F dt + (F dt)^2 / 2` and the second-order series
//! `Qd = Q dt + (F Q + Q F^T) dt^2 / 2 + F Q F^T dt^3 / 3`; the interval is configurable
//! independently of the IMU rate (default 0.1 s), and the covariance is always propagated to
//! a measurement's time before its update.
//!
//! Updates: iterated EKF (configurable iterations; 1 = EKF) on a [`MeasurementModel`]
//! linearised at an explicit point, innovation gating by the normalised innovation squared
//! against a chi-square quantile, Joseph-form covariance update with symmetry restored; a
//! covariance that is no longer positive definite is an error
//! ([`FilterError::NotPositiveDefinite`]). A gate recovery inflates the covariance by a factor
//! `lambda` (fading memory, Sorenson and Sacks 1971) chosen so that the innovation's NIS
//! equals its dimension, then updates without the gate; the smoother sees the inflation as a
//! propagation step with `Phi = I` and `P- = lambda P`.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::config::FilterConfig;
use super::error_state::{NavError, inject, nav_sigmas};
use super::layout::{NoiseDiagonal, StateLayout, SystemMatrix};
use super::models::{LinPoint, MeasurementModel};
use crate::earth::{curvature_l, earth_rate_l, normal_gravity, sin_lat_of, transport_rate_l};
use crate::frames::Vec3;
use crate::rotation::skew;
use crate::strapdown::{ImuIncrement, NavState, Strapdown, StrapdownError};

/// Largest covariance inflation of one gate recovery.
pub const MAX_INFLATION: f64 = 1e6;

/// Why the filter stopped.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// The covariance lost positive definiteness (numerical breakdown).
    #[error("at t = {t_s} s the covariance is not positive definite ({during})")]
    NotPositiveDefinite {
        /// Time [s].
        t_s: f64,
        /// What was being done.
        during: &'static str,
    },
    /// The navigation equations refused an increment.
    #[error("at t = {t_s} s: {source}")]
    Strapdown {
        /// Time [s].
        t_s: f64,
        /// Cause.
        #[source]
        source: StrapdownError,
    },
    /// An IMU gap longer than the configured maximum.
    #[error(
        "at t = {t_s} s the IMU stream has a gap of {gap_s} s, longer than the {max_s} s the estimator bridges (estimator.max_imu_gap_s)"
    )]
    ImuGapTooLong {
        /// Time of the sample after the gap [s].
        t_s: f64,
        /// The gap [s].
        gap_s: f64,
        /// The configured maximum [s].
        max_s: f64,
    },
}

/// What the forward pass records for the smoother, in time order.
#[derive(Clone, Debug, PartialEq)]
pub enum LogEntry {
    /// The covariance was propagated to `t`: transition matrix from the previous epoch and the
    /// a priori covariance at `t`.
    Propagated {
        /// Time [s].
        t: f64,
        /// Transition matrix.
        phi: DMatrix<f64>,
        /// A priori covariance.
        p_minus: DMatrix<f64>,
    },
    /// A correction `dx` was fed back at `t`, leaving the covariance `p_plus`.
    Corrected {
        /// Time [s].
        t: f64,
        /// The applied correction (error-state estimate).
        dx: DVector<f64>,
        /// A posteriori covariance.
        p_plus: DMatrix<f64>,
    },
}

impl LogEntry {
    /// Time of the entry [s].
    pub fn t(&self) -> f64 {
        match self {
            LogEntry::Propagated { t, .. } | LogEntry::Corrected { t, .. } => *t,
        }
    }
}

/// How an update treats its innovation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gate {
    /// No gating.
    Off,
    /// Reject when the NIS exceeds this chi-square quantile.
    On(f64),
    /// Recovery: if the NIS exceeds the limit, inflate the covariance until the NIS equals
    /// the measurement's dimension, then use the measurement.
    Recover(f64),
}

/// The result of one measurement update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateOutcome {
    /// Normalised innovation squared of the first iteration (before any inflation).
    pub nis: f64,
    /// Dimension of the measurement.
    pub dim: usize,
    /// Whether the gate rejected it.
    pub rejected: bool,
    /// The covariance inflation factor of a gate recovery, if this update started one.
    pub inflation: Option<f64>,
    /// The inflation applied before this update while a recovery continues (fading to match
    /// the recent innovations), if any.
    pub fading: Option<f64>,
}

/// The IMU error estimates applied to raw increments: total biases and scale-factor errors.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Compensation {
    /// Total gyro bias [rad/s].
    pub gyro_bias: Vector3<f64>,
    /// Total accelerometer bias [m/s^2].
    pub accel_bias: Vector3<f64>,
    /// Gyro scale-factor errors (fractions).
    pub gyro_scale: Vector3<f64>,
    /// Accelerometer scale-factor errors (fractions).
    pub accel_scale: Vector3<f64>,
}

impl Compensation {
    /// The compensated increment: `(1 - s) * raw - bias * dt` per axis.
    pub fn apply(&self, inc: &ImuIncrement) -> ImuIncrement {
        let dt = inc.dt;
        let dth = (Vector3::repeat(1.0) - self.gyro_scale).component_mul(inc.dtheta_ib_b.vector())
            - self.gyro_bias * dt;
        let dv = (Vector3::repeat(1.0) - self.accel_scale).component_mul(inc.dv_ib_b.vector())
            - self.accel_bias * dt;
        ImuIncrement {
            dtheta_ib_b: Vec3::from_vector(dth),
            dv_ib_b: Vec3::from_vector(dv),
            dt,
        }
    }
}

/// Extra process noise of one IMU step, as white-noise densities added to the IMU's own
/// (used while a gap in the IMU stream is bridged) [rad^2/s, m^2/s^3].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExtraNoise {
    /// Added to the gyro's angle random walk density squared [rad^2/s].
    pub attitude: f64,
    /// Added to the accelerometer's velocity random walk density squared [m^2/s^3].
    pub velocity: f64,
}

/// The filter: navigation state, IMU/sensor error estimates, covariance.
#[derive(Clone, Debug)]
pub struct Filter {
    cfg: FilterConfig,
    layout: StateLayout,
    strapdown: Strapdown,
    /// Estimates of the non-navigation states (navigation entries unused, zero).
    est: DVector<f64>,
    p: DMatrix<f64>,
    f_sum: DMatrix<f64>,
    f_count: usize,
    /// The largest asymmetry the covariance had before it was symmetrised, relative to its
    /// largest element (what rounding, or a wrong product, left in it).
    asym_removed: f64,
    /// Extra noise variance accumulated over the interval (attitude, velocity).
    extra_var: (f64, f64),
    t_cov: f64,
    /// Last compensated rates (for the DVL lever arm) [rad/s].
    omega_ib_b: Vector3<f64>,
    /// Length of the last IMU step (0 before the first) [s].
    step_dt: f64,
    /// Raw gyro increments summed since the last zero-angular-rate update, and their span
    /// ([rad], [s]).
    rate_window: (Vector3<f64>, f64),
    /// What the smoother needs, when recording (drained by the owner).
    log: Option<Vec<LogEntry>>,
}

impl Filter {
    /// Start at `initial` (the estimate) with the configured initial uncertainty.
    pub fn new(initial: NavState, cfg: FilterConfig) -> Self {
        let layout = StateLayout::new(&cfg);
        let n = layout.n();
        let mut p = DMatrix::zeros(n, n);
        let i = &cfg.initial;
        let pos = Vector3::new(i.horizontal_m, i.horizontal_m, i.vertical_m);
        layout
            .pos
            .set_cov(&mut p, &Matrix3::from_diagonal(&pos.component_mul(&pos)));
        layout.vel.set_cov(
            &mut p,
            &(Matrix3::identity() * i.velocity_mps * i.velocity_mps),
        );
        let att = Vector3::new(i.level_rad, i.level_rad, i.heading_rad);
        layout
            .att
            .set_cov(&mut p, &Matrix3::from_diagonal(&att.component_mul(&att)));
        let m = &cfg.imu;
        let diag3 = |p: &mut DMatrix<f64>, b: Option<super::layout::Block3>, s: f64| {
            if let Some(b) = b {
                b.set_cov(p, &(Matrix3::identity() * s * s));
            }
        };
        diag3(&mut p, layout.gyro_bias, m.gyro_bias_sigma);
        diag3(&mut p, layout.gyro_gm, m.gyro_gm.0);
        diag3(&mut p, layout.accel_bias, m.accel_bias_sigma);
        diag3(&mut p, layout.accel_gm, m.accel_gm.0);
        diag3(&mut p, layout.gyro_scale, m.gyro_scale_sigma);
        diag3(&mut p, layout.accel_scale, m.accel_scale_sigma);
        for (s, st) in cfg.sensors.iter().zip(&layout.sensors) {
            match st.bias {
                Some(super::layout::BiasStates::Scalar(b)) => {
                    b.set_var(&mut p, s.bias_sigma.powi(2))
                }
                Some(super::layout::BiasStates::Vector(b)) => diag3(&mut p, Some(b), s.bias_sigma),
                None => {}
            }
            if let Some(k) = st.scale {
                k.set_var(&mut p, s.scale_sigma.powi(2));
            }
            diag3(&mut p, st.mounting, s.mounting_sigma_rad);
            diag3(&mut p, st.lever, s.lever_arm_sigma_m);
        }
        Self {
            est: DVector::zeros(n),
            f_sum: DMatrix::zeros(n, n),
            f_count: 0,
            asym_removed: 0.0,
            extra_var: (0.0, 0.0),
            t_cov: initial.t,
            strapdown: Strapdown::new(initial),
            p,
            layout,
            cfg,
            omega_ib_b: Vector3::zeros(),
            step_dt: 0.0,
            rate_window: (Vector3::zeros(), 0.0),
            log: None,
        }
    }

    /// Start recording what the smoother needs.
    pub fn enable_log(&mut self) {
        self.log = Some(Vec::new());
    }
    /// Take the recorded entries (empty when not recording).
    pub fn take_log(&mut self) -> Vec<LogEntry> {
        self.log.as_mut().map(std::mem::take).unwrap_or_default()
    }
    /// Whether the filter records for the smoother.
    pub fn logging(&self) -> bool {
        self.log.is_some()
    }
    /// Stop recording (e.g. on a copy used only to read a flushed covariance).
    pub fn disable_log(&mut self) {
        self.log = None;
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }
    /// The state layout.
    pub fn layout(&self) -> &StateLayout {
        &self.layout
    }
    /// The current navigation state.
    pub fn nav(&self) -> &NavState {
        self.strapdown.state()
    }
    /// Estimates of the IMU and sensor error states (navigation entries are zero).
    pub fn estimates(&self) -> &DVector<f64> {
        &self.est
    }
    /// The error-state covariance (propagated to the last IMU time when
    /// [`Filter::flush_covariance`] was called).
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.p
    }
    /// Last compensated angular rate [rad/s].
    pub fn omega_ib_b(&self) -> Vector3<f64> {
        self.omega_ib_b
    }
    /// Length of the last IMU step, over which [`Filter::omega_ib_b`] is the mean (0 before
    /// the first step) [s].
    pub fn step_dt(&self) -> f64 {
        self.step_dt
    }
    /// The raw (uncompensated) gyro increments summed since the last zero-angular-rate update,
    /// and the time they span ([rad], [s]).
    pub fn rate_window(&self) -> (Vector3<f64>, f64) {
        self.rate_window
    }

    /// Estimated total gyro bias [rad/s].
    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.layout.gyro_bias_total(&self.est)
    }
    /// Estimated total accelerometer bias [m/s^2].
    pub fn accel_bias(&self) -> Vector3<f64> {
        self.layout.accel_bias_total(&self.est)
    }

    /// The IMU error estimates that compensate the raw increments (what a separate strapdown
    /// process needs from the filter).
    pub fn compensation(&self) -> Compensation {
        let l = &self.layout;
        Compensation {
            gyro_bias: self.gyro_bias(),
            accel_bias: self.accel_bias(),
            gyro_scale: l.get_or_zero(l.gyro_scale, &self.est),
            accel_scale: l.get_or_zero(l.accel_scale, &self.est),
        }
    }

    /// Take over IMU error estimates from elsewhere (a restarted filter continuing from a
    /// strapdown process's compensation): totals go into the constant-bias states (the
    /// Gauss-Markov ones where there are none), scale factors into theirs.
    pub fn seed_compensation(&mut self, c: &Compensation) {
        let l = self.layout.clone();
        for (b, v) in [
            (l.gyro_bias.or(l.gyro_gm), c.gyro_bias),
            (l.accel_bias.or(l.accel_gm), c.accel_bias),
            (l.gyro_scale, c.gyro_scale),
            (l.accel_scale, c.accel_scale),
        ] {
            if let Some(b) = b {
                b.set(&mut self.est, &v);
            }
        }
    }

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
    fn add_system_matrix(&mut self, omega_b: &Vector3<f64>, f_b: &Vector3<f64>) {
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

    /// The process-noise density matrix Q of the IMU model.
    fn process_noise(&self) -> DMatrix<f64> {
        let n = self.layout.n();
        let m = &self.cfg.imu;
        let mut q = DMatrix::zeros(n, n);
        let mut d = NoiseDiagonal::new(&mut q);
        d.add3(self.layout.vel, m.accel_vrw.powi(2));
        d.add3(self.layout.att, m.gyro_arw.powi(2));
        if let Some(b) = self.layout.gyro_gm {
            d.add3(b, 2.0 * m.gyro_gm.0.powi(2) / m.gyro_gm.1);
        }
        if let Some(b) = self.layout.accel_gm {
            d.add3(b, 2.0 * m.accel_gm.0.powi(2) / m.accel_gm.1);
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
        let fdt = &f * dt;
        let phi = DMatrix::identity(n, n) + &fdt + &fdt * &fdt * 0.5;
        let q = self.process_noise();
        let fq = &f * &q;
        let mut qd = &q * dt
            + (&fq + fq.transpose()) * (dt * dt / 2.0)
            + &fq * f.transpose() * (dt.powi(3) / 3.0);
        if self.extra_var != (0.0, 0.0) {
            let mut d = NoiseDiagonal::new(&mut qd);
            d.add3(self.layout.att, self.extra_var.0);
            d.add3(self.layout.vel, self.extra_var.1);
        }
        self.p = &phi * &self.p * phi.transpose() + qd;
        self.asym_removed = self.asym_removed.max(symmetrize(&mut self.p));
        if let Some(log) = &mut self.log {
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
    fn nav_scaled(&self, lambda: f64) -> DMatrix<f64> {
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
    fn log_inflation(&mut self) {
        if let Some(log) = &mut self.log {
            let n = self.layout.n();
            log.push(LogEntry::Propagated {
                t: self.strapdown.state().t,
                phi: DMatrix::identity(n, n),
                p_minus: self.p.clone(),
            });
        }
    }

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
        LinPoint {
            nav: *self.nav(),
            est: std::borrow::Cow::Borrowed(&self.est),
            omega_ib_b: self.omega_ib_b,
            layout: &self.layout,
        }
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
        let lin0 = model.linearize(&self.lin_point());
        let nis = |p: &DMatrix<f64>, nu: &DVector<f64>, h: &DMatrix<f64>| {
            let s = h * p * h.transpose() + &r;
            s.cholesky().map(|c| nu.dot(&c.solve(nu)))
        };
        let Some(first_nis) = nis(&self.p, &lin0.innovation, &lin0.h) else {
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
                        let p = self.nav_scaled(lam);
                        let s = &lin0.h * &p * lin0.h.transpose() + &r;
                        s.cholesky().map_or(f64::INFINITY, |c| {
                            lin0.innovation.dot(&c.solve(&lin0.innovation))
                        })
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
            kh = Some((k, lin.h));
        }
        let (k, hm) = kh.expect("at least one iteration");
        // Joseph form: P = (I - K H) P (I - K H)^T + K R K^T.
        let ikh = DMatrix::identity(n, n) - &k * &hm;
        self.p = &ikh * &self.p * ikh.transpose() + &k * &r * k.transpose();
        self.asym_removed = self.asym_removed.max(symmetrize(&mut self.p));
        if self.p.clone().cholesky().is_none() {
            return Err(FilterError::NotPositiveDefinite {
                t_s: t,
                during: "measurement update",
            });
        }
        let (nav, est) = corrected(&self.layout, &nav0, &est0, &dx);
        self.strapdown.set_state(nav);
        self.est = est;
        if let Some(log) = &mut self.log {
            log.push(LogEntry::Corrected {
                t,
                dx,
                p_plus: self.p.clone(),
            });
        }
        Ok(UpdateOutcome {
            nis: first_nis,
            dim: m,
            rejected: false,
            inflation,
            fading: None,
        })
    }

    /// 1-sigma of position (north, east, down) [m], velocity (NED) [m/s] and roll, pitch,
    /// heading [rad].
    pub fn nav_sigmas(&self) -> [f64; 9] {
        state_nav_sigmas(&self.layout, self.nav(), &self.p)
    }

    /// Symmetry and positive definiteness of the covariance: (the largest asymmetry the
    /// propagations and updates left before symmetrisation, relative to the covariance's
    /// largest element; the smallest eigenvalue now).
    pub fn covariance_health(&self) -> (f64, f64) {
        let eig = self.p.clone().symmetric_eigen().eigenvalues.min();
        (self.asym_removed, eig)
    }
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

/// [`nav_sigmas`] for a full covariance in a layout.
pub fn state_nav_sigmas(layout: &StateLayout, s: &NavState, p: &DMatrix<f64>) -> [f64; 9] {
    nav_sigmas(
        s,
        &layout.pos.cov(p),
        &layout.vel.cov(p),
        &layout.att.cov(p),
    )
}

/// Make `p` symmetric in place (each pair replaced by its mean); returns the asymmetry
/// removed, `max |P - P^T| / max |P|`.
fn symmetrize(p: &mut DMatrix<f64>) -> f64 {
    let n = p.nrows();
    let (mut asym, mut largest) = (0.0f64, 0.0f64);
    for i in 0..n {
        largest = largest.max(p[(i, i)].abs());
        for j in i + 1..n {
            let (a, b) = (p[(i, j)], p[(j, i)]);
            asym = asym.max((a - b).abs());
            largest = largest.max(a.abs()).max(b.abs());
            let m = (a + b) * 0.5;
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
    asym / largest.max(f64::MIN_POSITIVE)
}
