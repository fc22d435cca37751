//! Error-state (indirect) extended Kalman filter with feedback (NavLab paper section 3).
//!
//! The navigation equations ([`crate::strapdown`]) run at IMU rate on increments compensated
//! with the estimated IMU errors; the filter estimates the errors of that solution and feeds
//! every estimate back at once (the error state is zero between updates).
//!
//! Error state, `x_true = x_est + dx`, all in the wander-azimuth frame L of the estimate:
//! - `dp` [m]: position error (horizontal x, y and vertical z down). The horizontal part is
//!   equivalent to the two small angles of L, `dtheta = -K (z_l x dp)` with the ellipsoid's
//!   curvature tensor `K` (see [`crate::earth::curvature_l`]), which is nonsingular everywhere;
//!   metres keep the covariance well scaled.
//! - `dv` [m/s]: velocity error. `psi` [rad]: attitude error, `c_lb_true = exp([psi x]) c_lb`.
//! - IMU errors in B, as configured: gyro and accelerometer random-constant biases,
//!   first-order Gauss-Markov biases, scale factors.
//! - Sensor errors, as configured per sensor: DVL scale factor and bias, depth/height bias,
//!   heading bias, range bias.
//!
//! Error dynamics (psi-angle form, Benson 1975; Groves (2013) section 14.2 in L):
//! `dp' = dv - omega_el x dp`,
//! `dv' = -f_l x psi ... = -[f_l x] psi + c_lb df_b - (2 omega_ie + omega_el) x dv + dg`,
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
//! Updates: iterated EKF (configurable iterations; 1 = EKF), innovation gating by the
//! normalised innovation squared against a chi-square quantile (on by default), Joseph-form
//! covariance update with symmetry restored; a covariance that is no longer positive definite
//! is an error ([`FilterError::NotPositiveDefinite`]).

pub mod estimator;
pub mod harness;
pub mod models;
pub mod montecarlo;
pub mod output;
pub mod settings;

use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};

use crate::dataset::records::{SensorInfo, SensorKind};
use crate::earth::{curvature_l, earth_rate_l, normal_gravity, sin_lat_of, transport_rate_l};
use crate::frames::{B, E, L, Rot, Vec3};
use crate::nvector::{Position, c_nl_from_c_el};
use crate::rotation::{Euler, exp_so3, skew};
use crate::sim::scenario::Scenario;
use crate::sim::sensors::{AidingModel, Param};
use crate::strapdown::{ImuIncrement, NavState, Strapdown, StrapdownError};

/// A measurement model: the predicted measurement at `(nav, estimates)` and its Jacobian
/// with respect to the error state.
pub type MeasurementFn<'a> = dyn Fn(&NavState, &DVector<f64>) -> (DVector<f64>, DMatrix<f64>) + 'a;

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
}

/// Stochastic model of the IMU that the filter assumes (SI units; 0 means "not modelled").
#[derive(Clone, Debug, PartialEq)]
pub struct ImuErrorModel {
    /// Gyro white noise density [rad/sqrt(s)].
    pub gyro_arw: f64,
    /// Accelerometer white noise density [m/s/sqrt(s)].
    pub accel_vrw: f64,
    /// Gyro random-constant bias sigma [rad/s].
    pub gyro_bias_sigma: f64,
    /// Gyro Gauss-Markov bias sigma [rad/s] and correlation time [s].
    pub gyro_gm: (f64, f64),
    /// Accelerometer random-constant bias sigma [m/s^2].
    pub accel_bias_sigma: f64,
    /// Accelerometer Gauss-Markov bias sigma [m/s^2] and correlation time [s].
    pub accel_gm: (f64, f64),
    /// Gyro scale factor sigma [-].
    pub gyro_scale_sigma: f64,
    /// Accelerometer scale factor sigma [-].
    pub accel_scale_sigma: f64,
}

/// How the filter treats one aiding sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorModel {
    /// The sensor.
    pub info: SensorInfo,
    /// Sigma of a random-constant bias state (0: none) [m, m/s, rad by kind].
    pub bias_sigma: f64,
    /// Sigma of a random-constant scale factor state, DVL only (0: none) [-].
    pub scale_sigma: f64,
    /// If set, this sigma replaces the one each measurement carries [m, m/s, rad by kind].
    pub sigma_override: Option<f64>,
}

/// Initial uncertainty (1 sigma).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitialSigmas {
    /// Horizontal position per axis [m].
    pub horizontal_m: f64,
    /// Vertical position [m].
    pub vertical_m: f64,
    /// Velocity per axis [m/s].
    pub velocity_mps: f64,
    /// Roll and pitch [rad].
    pub level_rad: f64,
    /// Heading [rad].
    pub heading_rad: f64,
}

/// Filter configuration, validated and in SI units.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterConfig {
    /// IMU model.
    pub imu: ImuErrorModel,
    /// Sensor models, in dataset sensor order.
    pub sensors: Vec<SensorModel>,
    /// Initial uncertainty.
    pub initial: InitialSigmas,
    /// Gating probability (e.g. 0.9999), `None` to disable gating.
    pub gate_probability: Option<f64>,
    /// IEKF iterations (1 = plain EKF).
    pub iterations: usize,
    /// Covariance propagation interval [s].
    pub propagation_interval_s: f64,
}

fn param_max(p: &Param) -> f64 {
    p.values().into_iter().fold(0.0f64, |a, v| a.max(v.abs()))
}

impl FilterConfig {
    /// The filter model that matches a scenario's simulation exactly ("correct model"),
    /// with the given initial uncertainty.
    pub fn matching(s: &Scenario, initial: InitialSigmas) -> Self {
        let g = &s.imu.gyro;
        let a = &s.imu.accel;
        let fixed = |v: &Vector3<f64>| v.amax();
        let imu = ImuErrorModel {
            gyro_arw: g.white,
            accel_vrw: a.white,
            gyro_bias_sigma: g.bias_sigma.max(fixed(&g.bias)),
            gyro_gm: (g.gm_sigma, g.gm_tau),
            accel_bias_sigma: a.bias_sigma.max(fixed(&a.bias)),
            accel_gm: (a.gm_sigma, a.gm_tau),
            gyro_scale_sigma: g.scale_sigma.max(fixed(&g.scale)),
            accel_scale_sigma: a.scale_sigma.max(fixed(&a.scale)),
        };
        let sensors = s
            .sensors
            .iter()
            .map(|x| {
                let (bias_sigma, scale_sigma) = match &x.model {
                    AidingModel::Depth { bias_m, .. } | AidingModel::Height { bias_m, .. } => {
                        (param_max(bias_m), 0.0)
                    }
                    AidingModel::Heading { bias_rad, .. } => (param_max(bias_rad), 0.0),
                    AidingModel::Range { bias_m, .. } => (param_max(bias_m), 0.0),
                    AidingModel::Dvl {
                        scale, bias_mps, ..
                    } => (bias_mps.amax(), scale.abs()),
                    _ => (0.0, 0.0),
                };
                SensorModel {
                    info: x.info.clone(),
                    bias_sigma,
                    scale_sigma,
                    sigma_override: None,
                }
            })
            .collect();
        Self {
            imu,
            sensors,
            initial,
            gate_probability: Some(0.9999),
            iterations: 1,
            propagation_interval_s: 0.1,
        }
    }
}

/// Offsets of the error states.
#[derive(Clone, Debug, PartialEq)]
pub struct StateLayout {
    /// Number of states.
    pub n: usize,
    /// Gyro random-constant bias (3).
    pub gyro_bias: Option<usize>,
    /// Gyro Gauss-Markov bias (3).
    pub gyro_gm: Option<usize>,
    /// Accelerometer random-constant bias (3).
    pub accel_bias: Option<usize>,
    /// Accelerometer Gauss-Markov bias (3).
    pub accel_gm: Option<usize>,
    /// Gyro scale factors (3).
    pub gyro_scale: Option<usize>,
    /// Accelerometer scale factors (3).
    pub accel_scale: Option<usize>,
    /// Per sensor: bias state (1, or 3 for a DVL).
    pub sensor_bias: Vec<Option<usize>>,
    /// Per sensor: scale factor state (DVL).
    pub sensor_scale: Vec<Option<usize>>,
}

/// Position error states (3).
pub const POS: usize = 0;
/// Velocity error states (3).
pub const VEL: usize = 3;
/// Attitude error states (3).
pub const ATT: usize = 6;

impl StateLayout {
    /// Assemble the state vector from a configuration.
    pub fn new(cfg: &FilterConfig) -> Self {
        let mut n = 9;
        let mut take = |on: bool, k: usize| {
            on.then(|| {
                n += k;
                n - k
            })
        };
        let m = &cfg.imu;
        let gyro_bias = take(m.gyro_bias_sigma > 0.0, 3);
        let gyro_gm = take(m.gyro_gm.0 > 0.0, 3);
        let accel_bias = take(m.accel_bias_sigma > 0.0, 3);
        let accel_gm = take(m.accel_gm.0 > 0.0, 3);
        let gyro_scale = take(m.gyro_scale_sigma > 0.0, 3);
        let accel_scale = take(m.accel_scale_sigma > 0.0, 3);
        let mut sensor_bias = Vec::new();
        let mut sensor_scale = Vec::new();
        for s in &cfg.sensors {
            let dim = if s.info.kind == SensorKind::Dvl { 3 } else { 1 };
            let has_bias = s.bias_sigma > 0.0
                && matches!(
                    s.info.kind,
                    SensorKind::Dvl
                        | SensorKind::Depth
                        | SensorKind::Height
                        | SensorKind::Heading
                        | SensorKind::Range
                );
            sensor_bias.push(take(has_bias, dim));
            sensor_scale.push(take(
                s.scale_sigma > 0.0 && s.info.kind == SensorKind::Dvl,
                1,
            ));
        }
        Self {
            n,
            gyro_bias,
            gyro_gm,
            accel_bias,
            accel_gm,
            gyro_scale,
            accel_scale,
            sensor_bias,
            sensor_scale,
        }
    }
}

/// The filter: navigation state, IMU/sensor error estimates, covariance.
#[derive(Clone, Debug)]
pub struct Filter {
    cfg: FilterConfig,
    layout: StateLayout,
    strapdown: Strapdown,
    prev: NavState,
    /// Estimates of the non-navigation states (navigation entries unused, zero).
    est: DVector<f64>,
    p: DMatrix<f64>,
    f_sum: DMatrix<f64>,
    f_count: usize,
    t_cov: f64,
    /// Last compensated rates (for the DVL lever arm) [rad/s].
    omega_ib_b: Vector3<f64>,
    /// What the smoother needs, when recording (drained by the owner).
    log: Option<Vec<LogEntry>>,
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

/// The result of one measurement update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateOutcome {
    /// Normalised innovation squared of the first iteration.
    pub nis: f64,
    /// Dimension of the measurement.
    pub dim: usize,
    /// Whether the gate rejected it.
    pub rejected: bool,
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
        let (sg, sa) = (self.gyro_scale, self.accel_scale);
        let dth = Vector3::from_iterator((0..3).map(|k| (1.0 - sg[k]) * inc.dtheta_ib_b.get(k)))
            - self.gyro_bias * dt;
        let dv = Vector3::from_iterator((0..3).map(|k| (1.0 - sa[k]) * inc.dv_ib_b.get(k)))
            - self.accel_bias * dt;
        ImuIncrement {
            dtheta_ib_b: Vec3::from_vector(dth),
            dv_ib_b: Vec3::from_vector(dv),
            dt,
        }
    }
}

impl Filter {
    /// Start at `initial` (the estimate) with the configured initial uncertainty.
    pub fn new(initial: NavState, cfg: FilterConfig) -> Self {
        let layout = StateLayout::new(&cfg);
        let n = layout.n;
        let mut p = DMatrix::zeros(n, n);
        let i = &cfg.initial;
        p[(0, 0)] = i.horizontal_m.powi(2);
        p[(1, 1)] = i.horizontal_m.powi(2);
        p[(2, 2)] = i.vertical_m.powi(2);
        for k in 0..3 {
            p[(VEL + k, VEL + k)] = i.velocity_mps.powi(2);
        }
        // Roll/pitch and heading uncertainty: level axes and the vertical axis of L (the
        // heading error is a rotation about the vertical).
        p[(ATT, ATT)] = i.level_rad.powi(2);
        p[(ATT + 1, ATT + 1)] = i.level_rad.powi(2);
        p[(ATT + 2, ATT + 2)] = i.heading_rad.powi(2);
        let m = &cfg.imu;
        let mut set3 = |o: Option<usize>, s: f64| {
            if let Some(o) = o {
                for k in 0..3 {
                    p[(o + k, o + k)] = s * s;
                }
            }
        };
        set3(layout.gyro_bias, m.gyro_bias_sigma);
        set3(layout.gyro_gm, m.gyro_gm.0);
        set3(layout.accel_bias, m.accel_bias_sigma);
        set3(layout.accel_gm, m.accel_gm.0);
        set3(layout.gyro_scale, m.gyro_scale_sigma);
        set3(layout.accel_scale, m.accel_scale_sigma);
        for (j, s) in cfg.sensors.iter().enumerate() {
            if let Some(o) = layout.sensor_bias[j] {
                let dim = if s.info.kind == SensorKind::Dvl { 3 } else { 1 };
                for k in 0..dim {
                    p[(o + k, o + k)] = s.bias_sigma.powi(2);
                }
            }
            if let Some(o) = layout.sensor_scale[j] {
                p[(o, o)] = s.scale_sigma.powi(2);
            }
        }
        Self {
            est: DVector::zeros(n),
            f_sum: DMatrix::zeros(n, n),
            f_count: 0,
            t_cov: initial.t,
            prev: initial,
            strapdown: Strapdown::new(initial),
            p,
            layout,
            cfg,
            omega_ib_b: Vector3::zeros(),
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
    /// The navigation state before the last IMU step.
    pub fn prev_nav(&self) -> &NavState {
        &self.prev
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

    fn bias3(&self, o: Option<usize>) -> Vector3<f64> {
        o.map_or_else(Vector3::zeros, |o| {
            Vector3::new(self.est[o], self.est[o + 1], self.est[o + 2])
        })
    }

    /// Estimated total gyro bias [rad/s].
    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.bias3(self.layout.gyro_bias) + self.bias3(self.layout.gyro_gm)
    }
    /// Estimated total accelerometer bias [m/s^2].
    pub fn accel_bias(&self) -> Vector3<f64> {
        self.bias3(self.layout.accel_bias) + self.bias3(self.layout.accel_gm)
    }

    /// The IMU error estimates that compensate the raw increments (what a separate strapdown
    /// process needs from the filter).
    pub fn compensation(&self) -> Compensation {
        Compensation {
            gyro_bias: self.gyro_bias(),
            accel_bias: self.accel_bias(),
            gyro_scale: self.bias3(self.layout.gyro_scale),
            accel_scale: self.bias3(self.layout.accel_scale),
        }
    }

    /// Take over IMU error estimates from elsewhere (a restarted filter continuing from a
    /// strapdown process's compensation): totals go into the constant-bias states (the
    /// Gauss-Markov ones where there are none), scale factors into theirs.
    pub fn seed_compensation(&mut self, c: &Compensation) {
        let l = self.layout.clone();
        let mut set = |o: Option<usize>, v: &Vector3<f64>| {
            if let Some(o) = o {
                for k in 0..3 {
                    self.est[o + k] = v[k];
                }
            }
        };
        set(l.gyro_bias.or(l.gyro_gm), &c.gyro_bias);
        set(l.accel_bias.or(l.accel_gm), &c.accel_bias);
        set(l.gyro_scale, &c.gyro_scale);
        set(l.accel_scale, &c.accel_scale);
    }

    /// Integrate one IMU increment (compensated with the estimated IMU errors) and accumulate
    /// the error dynamics; propagates the covariance when the interval is full.
    pub fn propagate(&mut self, inc: &ImuIncrement) -> Result<(), FilterError> {
        let compensated = self.compensation().apply(inc);
        let prev = *self.nav();
        self.strapdown
            .step(&compensated)
            .map_err(|source| FilterError::Strapdown {
                t_s: prev.t,
                source,
            })?;
        self.accept(prev, &compensated)
    }

    /// Take `next`, integrated elsewhere (by a strapdown process) from the current state with
    /// the increment `compensated` (already compensated with [`Filter::compensation`]), and
    /// accumulate the error dynamics as [`Filter::propagate`] does.
    pub fn advance(
        &mut self,
        next: NavState,
        compensated: &ImuIncrement,
    ) -> Result<(), FilterError> {
        let prev = *self.nav();
        self.strapdown.set_state(next);
        self.accept(prev, compensated)
    }

    fn accept(&mut self, prev: NavState, compensated: &ImuIncrement) -> Result<(), FilterError> {
        self.prev = prev;
        let dt = compensated.dt;
        let dth = compensated.dtheta_ib_b.into_vector();
        let dv = compensated.dv_ib_b.into_vector();
        self.omega_ib_b = dth / dt;
        self.add_system_matrix(&(dth / dt), &(dv / dt));
        self.f_count += 1;
        if self.nav().t - self.t_cov >= self.cfg.propagation_interval_s - 1e-9 {
            self.flush_covariance()?;
        }
        Ok(())
    }

    /// Add the continuous-time system matrix at the current state, for rates `omega_b`, `f_b`,
    /// to the running sum over the propagation interval (in place: no allocation per IMU
    /// sample; every block has its own position, so adding equals writing into zeros).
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
        let (gyro_bias, gyro_gm, accel_bias, accel_gm, gyro_scale, accel_scale) = (
            l.gyro_bias,
            l.gyro_gm,
            l.accel_bias,
            l.accel_gm,
            l.gyro_scale,
            l.accel_scale,
        );
        let f = &mut self.f_sum;
        let mut put = |r: usize, c: usize, m: &Matrix3<f64>| {
            let mut v = f.view_mut((r, c), (3, 3));
            v += m;
        };
        put(POS, VEL, &Matrix3::identity());
        put(POS, POS, &(-skew(&omega_el)));
        put(VEL, ATT, &(-skew(&f_l)));
        put(VEL, VEL, &(-skew(&(omega_ie * 2.0 + omega_el))));
        put(
            VEL,
            POS,
            &Matrix3::from_diagonal(&Vector3::new(-ws2, -ws2, 2.0 * ws2)),
        );
        put(ATT, ATT, &(-skew(&(omega_ie + omega_el))));
        if let Some(o) = gyro_bias {
            put(ATT, o, &(-c_lb));
        }
        if let Some(o) = gyro_gm {
            put(ATT, o, &(-c_lb));
            put(o, o, &(-Matrix3::identity() / gyro_tau));
        }
        if let Some(o) = accel_bias {
            put(VEL, o, &(-c_lb));
        }
        if let Some(o) = accel_gm {
            put(VEL, o, &(-c_lb));
            put(o, o, &(-Matrix3::identity() / accel_tau));
        }
        if let Some(o) = gyro_scale {
            put(ATT, o, &(-c_lb * Matrix3::from_diagonal(omega_b)));
        }
        if let Some(o) = accel_scale {
            put(VEL, o, &(-c_lb * Matrix3::from_diagonal(f_b)));
        }
    }

    fn process_noise(&self) -> DMatrix<f64> {
        let n = self.layout.n;
        let m = &self.cfg.imu;
        let mut q = DMatrix::zeros(n, n);
        for k in 0..3 {
            q[(VEL + k, VEL + k)] = m.accel_vrw.powi(2);
            q[(ATT + k, ATT + k)] = m.gyro_arw.powi(2);
        }
        if let Some(o) = self.layout.gyro_gm {
            for k in 0..3 {
                q[(o + k, o + k)] = 2.0 * m.gyro_gm.0.powi(2) / m.gyro_gm.1;
            }
        }
        if let Some(o) = self.layout.accel_gm {
            for k in 0..3 {
                q[(o + k, o + k)] = 2.0 * m.accel_gm.0.powi(2) / m.accel_gm.1;
            }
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
        let n = self.layout.n;
        let fdt = &f * dt;
        let phi = DMatrix::identity(n, n) + &fdt + &fdt * &fdt * 0.5;
        let q = self.process_noise();
        let fq = &f * &q;
        let qd = &q * dt
            + (&fq + fq.transpose()) * (dt * dt / 2.0)
            + &fq * f.transpose() * (dt.powi(3) / 3.0);
        self.p = &phi * &self.p * phi.transpose() + qd;
        symmetrize(&mut self.p);
        if let Some(log) = &mut self.log {
            log.push(LogEntry::Propagated {
                t: t_now,
                phi,
                p_minus: self.p.clone(),
            });
        }
        self.f_sum.fill(0.0);
        self.f_count = 0;
        self.t_cov = t_now;
        Ok(())
    }

    /// The navigation state and estimates after applying a correction `dx` (not committed).
    pub fn corrected(
        &self,
        nav: &NavState,
        est: &DVector<f64>,
        dx: &DVector<f64>,
    ) -> (NavState, DVector<f64>) {
        let mut s = *nav;
        let dp = Vector3::new(dx[POS], dx[POS + 1], dx[POS + 2]);
        let k = curvature_l(&s.c_el, s.h);
        // dtheta = -K (z x dp): (z x dp) = (-dp_y, dp_x).
        let dtheta = -(k * Vector2::new(-dp.y, dp.x));
        s.c_el = Rot::from_matrix_unchecked(
            s.c_el.matrix() * exp_so3(&Vector3::new(dtheta.x, dtheta.y, 0.0)),
        );
        s.h -= dp.z;
        s.v_eb_l += Vec3::new(dx[VEL], dx[VEL + 1], dx[VEL + 2]);
        let psi = Vector3::new(dx[ATT], dx[ATT + 1], dx[ATT + 2]);
        s.c_lb = Rot::from_matrix_unchecked(exp_so3(&psi) * s.c_lb.matrix());
        let mut e = est.clone();
        for i in 9..self.layout.n {
            e[i] += dx[i];
        }
        (s, e)
    }

    /// Measurement update. `model(nav, est)` returns the predicted measurement and its
    /// Jacobian with respect to the error state; `wrap` lists components that are angles
    /// (innovations wrapped to (-pi, pi]). Returns the NIS and whether the gate rejected it.
    pub fn update(
        &mut self,
        z: &DVector<f64>,
        r: &DMatrix<f64>,
        wrap: &[usize],
        model: &MeasurementFn<'_>,
        gate: bool,
    ) -> Result<UpdateOutcome, FilterError> {
        let t = self.nav().t;
        self.flush_covariance()?;
        let n = self.layout.n;
        let m = z.len();
        let nav0 = *self.nav();
        let est0 = self.est.clone();
        let mut dx = DVector::zeros(n);
        let mut first_nis = 0.0;
        let mut kh = None;
        for it in 0..self.cfg.iterations.max(1) {
            let (nav_i, est_i) = if it == 0 {
                (nav0, est0.clone())
            } else {
                self.corrected(&nav0, &est0, &dx)
            };
            let (h, hm) = model(&nav_i, &est_i);
            let mut nu = z - &h;
            for &w in wrap {
                nu[w] = crate::sim::sensors::wrap_pi(nu[w]);
            }
            let s = &hm * &self.p * hm.transpose() + r;
            let Some(chol) = s.clone().cholesky() else {
                return Err(FilterError::NotPositiveDefinite {
                    t_s: t,
                    during: "innovation covariance",
                });
            };
            if it == 0 {
                first_nis = nu.dot(&chol.solve(&nu));
                if gate && let Some(p) = self.cfg.gate_probability {
                    let limit = crate::stats::chi2_quantile(p, m);
                    if first_nis > limit {
                        return Ok(UpdateOutcome {
                            nis: first_nis,
                            dim: m,
                            rejected: true,
                        });
                    }
                }
            }
            // K = P H^T S^-1
            let pht = &self.p * hm.transpose();
            let k = chol.solve(&pht.transpose()).transpose();
            // IEKF: dx_{i+1} = K (nu_i + H_i dx_i)
            let innov = &nu + &hm * &dx;
            dx = &k * innov;
            kh = Some((k, hm));
        }
        let (k, hm) = kh.expect("at least one iteration");
        // Joseph form: P = (I - K H) P (I - K H)^T + K R K^T.
        let ikh = DMatrix::identity(n, n) - &k * &hm;
        self.p = &ikh * &self.p * ikh.transpose() + &k * r * k.transpose();
        symmetrize(&mut self.p);
        if self.p.clone().cholesky().is_none() {
            return Err(FilterError::NotPositiveDefinite {
                t_s: t,
                during: "measurement update",
            });
        }
        let (nav, est) = self.corrected(&nav0, &est0, &dx);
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
        })
    }

    /// 1-sigma of position (north, east, down) [m], velocity (NED) [m/s] and roll, pitch,
    /// heading [rad].
    pub fn nav_sigmas(&self) -> [f64; 9] {
        nav_sigmas(self.nav(), &self.p)
    }

    /// Errors of the estimate against a true navigation state, as error-state components
    /// (`dp`, `dv`, `psi` in the estimate's L): `x_true - x_est`.
    pub fn nav_error(&self, truth: &NavState) -> [Vector3<f64>; 3] {
        nav_error(self.nav(), truth)
    }

    /// Symmetry and positive definiteness of the covariance: (largest |P - P^T|, smallest
    /// eigenvalue).
    pub fn covariance_health(&self) -> (f64, f64) {
        let asym = (&self.p - self.p.transpose()).amax();
        let eig = self.p.clone().symmetric_eigen().eigenvalues.min();
        (asym, eig)
    }
}

/// 1-sigma of position (north, east, down) [m], velocity (NED) [m/s] and roll, pitch, heading
/// [rad] of a state with error covariance `p`.
pub fn nav_sigmas(s: &NavState, p: &DMatrix<f64>) -> [f64; 9] {
    let c_nl = *c_nl_from_c_el(&s.c_el).matrix();
    let block = |o: usize| -> Matrix3<f64> { p.fixed_view::<3, 3>(o, o).into_owned() };
    let pn = c_nl * block(POS) * c_nl.transpose();
    let vn = c_nl * block(VEL) * c_nl.transpose();
    // Euler angle sensitivity to psi, by central differences.
    let mut j = Matrix3::zeros();
    let eps = 1e-6;
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = eps;
        let plus = Euler::from_dcm(&(c_nl * exp_so3(&d) * s.c_lb.matrix()));
        let minus = Euler::from_dcm(&(c_nl * exp_so3(&-d) * s.c_lb.matrix()));
        let diff = |a: f64, b: f64| crate::sim::sensors::wrap_pi(a - b) / (2.0 * eps);
        j[(0, k)] = diff(plus.roll, minus.roll);
        j[(1, k)] = diff(plus.pitch, minus.pitch);
        j[(2, k)] = diff(plus.yaw, minus.yaw);
    }
    let pe = j * block(ATT) * j.transpose();
    [
        pn[(0, 0)].sqrt(),
        pn[(1, 1)].sqrt(),
        pn[(2, 2)].sqrt(),
        vn[(0, 0)].sqrt(),
        vn[(1, 1)].sqrt(),
        vn[(2, 2)].sqrt(),
        pe[(0, 0)].sqrt(),
        pe[(1, 1)].sqrt(),
        pe[(2, 2)].sqrt(),
    ]
}

/// `x_true - x_est` as error-state components (`dp`, `dv`, `psi`) in the estimate's L.
pub fn nav_error(est: &NavState, truth: &NavState) -> [Vector3<f64>; 3] {
    let c_le = est.c_el.transpose();
    // Horizontal: the ECEF difference in the estimate's L (equal to the curvilinear error to
    // second order); vertical: the height difference, as the filter's vertical state is a
    // height error (a Cartesian projection would add the Earth's curvature, d^2 / 2R, at large
    // horizontal errors).
    let dp_e: Vec3<E> = truth.position().ecef() - est.position().ecef();
    let mut dp = (c_le * dp_e).into_vector();
    dp.z = -(truth.h - est.h);
    let v_true_e: Vec3<E> = truth.c_el * truth.v_eb_l;
    let dv = (c_le * v_true_e).into_vector() - est.v_eb_l.vector();
    let c_eb_t: Rot<E, B> = truth.c_el * truth.c_lb;
    let c_eb_e: Rot<E, B> = est.c_el * est.c_lb;
    let psi_e = crate::rotation::log_so3(&(c_eb_t.matrix() * c_eb_e.matrix().transpose()));
    let psi = c_le.matrix() * psi_e;
    [dp, dv, psi]
}

fn symmetrize(p: &mut DMatrix<f64>) {
    let t = p.transpose();
    *p = (&*p + t) * 0.5;
}

/// Perturb a navigation state by an error-state vector (position in L metres, velocity,
/// attitude), e.g. to draw an initial estimate from the initial covariance.
pub fn perturb(
    nav: &NavState,
    dp: &Vector3<f64>,
    dv: &Vector3<f64>,
    psi: &Vector3<f64>,
) -> NavState {
    let mut s = *nav;
    let k = curvature_l(&s.c_el, s.h);
    let dtheta = -(k * Vector2::new(-dp.y, dp.x));
    s.c_el = Rot::from_matrix_unchecked(
        s.c_el.matrix() * exp_so3(&Vector3::new(dtheta.x, dtheta.y, 0.0)),
    );
    s.h -= dp.z;
    s.v_eb_l += Vec3::new(dv.x, dv.y, dv.z);
    s.c_lb = Rot::<L, B>::from_matrix_unchecked(exp_so3(psi) * s.c_lb.matrix());
    s
}

/// An initial error `[dp, dv, psi]` (true minus estimate, in L) drawn from `sigmas` with random
/// stream 1000 of `seed`: the same draw for `aidnav estimate` and the Monte Carlo run of that
/// seed.
pub fn draw_initial_error(seed: u64, sigmas: &InitialSigmas) -> [Vector3<f64>; 3] {
    use rand_distr::{Distribution, StandardNormal};
    let mut r = crate::sim::sensors::rng(seed, 1000);
    let mut draw = |sigma: [f64; 3]| {
        Vector3::from_fn(|i, _| {
            sigma[i] * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut r)
        })
    };
    [
        draw([sigmas.horizontal_m, sigmas.horizontal_m, sigmas.vertical_m]),
        draw([sigmas.velocity_mps; 3]),
        draw([sigmas.level_rad, sigmas.level_rad, sigmas.heading_rad]),
    ]
}

/// Position used by measurement models: the sensor's ECEF position for a lever arm.
pub fn sensor_ecef(nav: &NavState, lever_b: &Vector3<f64>) -> Vec3<E> {
    let pos: Position = nav.position();
    pos.ecef() + (nav.c_el * nav.c_lb) * Vec3::<B>::from_vector(*lever_b)
}
