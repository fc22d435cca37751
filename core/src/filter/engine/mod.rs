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
//! propagation step with `Phi = I` and `P- = P + (lambda - 1) P_nn` (`P_nn` the navigation
//! block). After every update the covariance is mapped by the attitude reset of the fed-back
//! correction ([`super::error_state::attitude_reset`]), so it is that of the error relative
//! to the corrected state.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::config::FilterConfig;
use super::error_state::{NavError, attitude_reset, inject, nav_sigmas};
use super::layout::{NoiseDiagonal, StateLayout, SystemMatrix};
use super::models::{LinPoint, Linearized, MeasurementModel, ZARU_MAX_WINDOW_S};
use crate::earth::{curvature_l, earth_rate_l, normal_gravity, sin_lat_of, transport_rate_l};
use crate::frames::Vec3;
use crate::rotation::skew;
use crate::strapdown::{ImuIncrement, NavState, Strapdown, StrapdownError};

mod propagation;
mod update;

pub use update::corrected;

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
    /// A measurement update failed: the sensor and its time, and why.
    #[error(
        "the `{sensor}` measurement at t = {t_s} s: {source}; check that sensor's sigmas and error model (its [[sensor]] table, [estimator.sensors.{sensor}]) and the IMU model"
    )]
    Update {
        /// The sensor's name.
        sensor: String,
        /// The measurement's time [s].
        t_s: f64,
        /// Cause.
        #[source]
        source: Box<FilterError>,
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
        /// A posteriori covariance (after the reset, if `reset`).
        p_plus: DMatrix<f64>,
        /// Whether `p_plus` is mapped by the attitude reset of `dx`
        /// ([`super::error_state::attitude_reset`]; the filter always does, a linear test
        /// system does not).
        reset: bool,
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
    /// Whether this measurement asked for a recovery by replay that took measurements above
    /// the gate (set by the estimator, which ran the filter again from the first rejected one
    /// with the sensor's gate open; this update is then the recovery's, inflated or not).
    pub reopened: bool,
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
    /// The last time a zero-velocity or zero-angular-rate update declared the vehicle at rest,
    /// and how long that declaration holds ([`Filter::at_rest`]) [s].
    rest_declared: Option<(f64, f64)>,
    /// What the smoother needs, when recording (drained by the owner).
    log: Option<Vec<LogEntry>>,
}

/// The chi-square bound (3 degrees of freedom, 99.9 %) that the estimated velocity must meet,
/// against its own covariance, for the vehicle to count as at rest ([`Filter::at_rest`]).
pub const REST_VELOCITY_CHI2: f64 = 16.27;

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
            rest_declared: None,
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

    /// Whether the vehicle counts as at rest at time `t` for the velocity sensors'
    /// linearisation: a zero-velocity or zero-angular-rate update declared it at `t_r <= t`
    /// (recorded by the update) and `t` is within one and a half of the rest updates' own
    /// interval of it (the half for timing jitter). The interval is the longest between rest
    /// updates since this rest began, each at most [`ZARU_MAX_WINDOW_S`] (so the hold is at most
    /// 1.5 s); a rest update more than that after the previous one begins a new rest and holds
    /// only its own epoch. So a stream of rest updates holds the state at rest between its
    /// epochs, two streams at different rates hold it for the slower one's interval, and the
    /// vehicle leaves rest within one and a half intervals of its last rest update. Causal: it
    /// is the state of the filter, restored with it by the replay of late data.
    ///
    /// The estimated velocity must also be consistent with rest, `v^T P_v^-1 v` at most
    /// [`REST_VELOCITY_CHI2`], with the current velocity and the covariance as last
    /// propagated (not flushed to `t`; `t` is meant to be the filter's time): a
    /// zero-angular-rate update also passes its gate on a vehicle driving straight, and there
    /// the velocity sensors' speed terms are real information (taken at zero, a heading error
    /// would be read as a sideways velocity error).
    pub fn at_rest(&self, t: f64) -> bool {
        let Some((last, hold)) = self.rest_declared else {
            return false;
        };
        if !(t >= last && t - last <= 1.5 * hold + 1e-9) {
            return false;
        }
        self.velocity_consistent_with_rest()
    }

    /// Whether the estimated velocity is within [`REST_VELOCITY_CHI2`] of zero by its own
    /// covariance.
    fn velocity_consistent_with_rest(&self) -> bool {
        let v = self.nav().v_eb_l.into_vector();
        let p_v = self.layout.vel.cov(&self.p);
        p_v.cholesky()
            .is_some_and(|c| v.dot(&c.solve(&v)) <= REST_VELOCITY_CHI2)
    }

    /// Record that a rest update at `t` was applied (see [`Filter::at_rest`]); `consistent`
    /// says whether the velocity before it (before any inflation) was consistent with rest. A
    /// rest update on a vehicle whose velocity says it moves (a ZUPT applied with the gate off,
    /// or by a recovery that reopened the gate) declares nothing and ends any rest.
    fn declare_rest(&mut self, t: f64, consistent: bool) {
        if !consistent {
            self.rest_declared = None;
            return;
        }
        self.rest_declared = Some(match self.rest_declared {
            Some((last, hold)) if t <= last => (last, hold),
            Some((last, hold)) if t - last <= ZARU_MAX_WINDOW_S => {
                let live = t - last <= 1.5 * hold + 1e-9;
                (t, (t - last).max(if live { hold } else { 0.0 }))
            }
            _ => (t, 0.0),
        });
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
pub(crate) fn symmetrize(p: &mut DMatrix<f64>) -> f64 {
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
