//! The filter's configuration, validated and in SI units: the IMU and sensor error models it
//! assumes, the initial uncertainty, gating and iteration, and the timing options of the
//! record-stream driver (replay window, lead tolerance, IMU gaps).

use nalgebra::Vector3;

use crate::dataset::records::{SensorInfo, SensorKind};
use crate::sim::scenario::Scenario;
use crate::sim::sensors::{AidingModel, Param};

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
    /// Sigma of a random-constant scale factor state (DVL, odometer; 0: none) [-].
    pub scale_sigma: f64,
    /// Sigma of the mounting-misalignment states per axis (0: none) [rad].
    pub mounting_sigma_rad: f64,
    /// Sigma of the lever-arm error states per axis (0: none) [m].
    pub lever_arm_sigma_m: f64,
    /// If set, this sigma replaces the one each measurement carries [m, m/s, rad by kind].
    pub sigma_override: Option<f64>,
    /// Non-holonomic constraint: the slip velocity allowed per lateral acceleration, widening
    /// the sigma in turns (see [`crate::filter::models::Nhc`]) [s].
    pub slip_s: f64,
}

/// Default [`SensorModel::slip_s`]: a car's body slip angle grows about 1 deg per 0.1 g of
/// lateral acceleration at 10-20 m/s, a slip velocity of about 0.1 s times the acceleration.
pub const DEFAULT_SLIP_S: f64 = 0.1;

impl SensorModel {
    /// A sensor with no error states and its measurements' own sigmas.
    pub fn plain(info: SensorInfo) -> Self {
        let kind = info.kind;
        Self {
            info,
            bias_sigma: 0.0,
            scale_sigma: 0.0,
            mounting_sigma_rad: 0.0,
            lever_arm_sigma_m: 0.0,
            sigma_override: None,
            slip_s: if kind == SensorKind::Nhc {
                DEFAULT_SLIP_S
            } else {
                0.0
            },
        }
    }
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

impl InitialSigmas {
    /// Every sigma times `k` (a restarted filter's inflated start).
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            horizontal_m: self.horizontal_m * k,
            vertical_m: self.vertical_m * k,
            velocity_mps: self.velocity_mps * k,
            level_rad: self.level_rad * k,
            heading_rad: self.heading_rad * k,
        }
    }
}

/// How the record-stream driver treats real timing (see [`crate::filter::estimator`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimingOptions {
    /// How far back a late measurement is still processed exactly, by replaying the filter
    /// from the kept state before it [s]; older ones are refused. 0 disables the replay of
    /// late measurements (state is still kept for `recovery_window_s`).
    pub replay_window_s: f64,
    /// How far back a gate recovery may re-run the filter [s]: after `gate_recover_after`
    /// consecutive rejections of a sensor, the filter is run again from the first of them with
    /// that sensor's gate open (see the estimator's recovery), when it is at most this old;
    /// otherwise, or with 0, the recovery inflates the covariance at once. State is kept for
    /// the longer of this and `replay_window_s` (memory: a checkpoint of the whole filter every
    /// propagation interval, and the final stream held back as long), and a recovery re-runs
    /// the IMU samples since its first rejected measurement inside one `feed` (about 0.07 ms
    /// per 100 Hz sample for 27 states). At most 600 s.
    pub recovery_window_s: f64,
    /// How far ahead of the newest IMU time a measurement may be stamped and still wait for
    /// the IMU [s]; later ones are refused as future-stamped.
    pub lead_tolerance_s: f64,
    /// Most measurements waiting for the IMU at once; beyond, they are refused.
    pub max_pending: usize,
    /// Longest IMU gap that is bridged [s]; a longer one ends the run with an error.
    pub max_imu_gap_s: f64,
    /// Random-walk intensity of the angular rate that the bridging of an IMU gap allows for
    /// (a vehicle parameter: how fast its turn rate can change) [rad/s/sqrt(s)].
    pub gap_rate_walk: f64,
    /// Random-walk intensity of the specific force allowed for across an IMU gap (how fast
    /// the vehicle's acceleration can change) [m/s^2/sqrt(s)].
    pub gap_accel_walk: f64,
}

impl Default for TimingOptions {
    fn default() -> Self {
        Self {
            replay_window_s: 5.0,
            recovery_window_s: 60.0,
            lead_tolerance_s: 1.0,
            max_pending: 10_000,
            max_imu_gap_s: 60.0,
            gap_rate_walk: 1f64.to_radians(),
            gap_accel_walk: 0.5,
        }
    }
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
    /// After this many consecutive gate rejections of one sensor, its next measurement that is
    /// itself above the gate starts a recovery: the filter is run again from the first
    /// rejected one with the sensor's gate open (within `timing.recovery_window_s`), and that
    /// measurement, if still above the gate after them, or else at once, inflates the
    /// covariance (a fading-memory step) until its NIS equals its dimension and is then used;
    /// the recovery is counted. 0 disables the recovery.
    pub gate_recover_after: usize,
    /// IEKF iterations (1 = plain EKF).
    pub iterations: usize,
    /// Covariance propagation interval [s].
    pub propagation_interval_s: f64,
    /// Real-timing options of the record-stream driver.
    pub timing: TimingOptions,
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
                    AidingModel::Odometer { scale, .. } => (0.0, scale.abs()),
                    _ => (0.0, 0.0),
                };
                // The simulated constraint holds exactly up to its noise (a skid is in the
                // truth, which the constraint does not know): no widening in the matching model.
                SensorModel {
                    bias_sigma,
                    scale_sigma,
                    slip_s: 0.0,
                    ..SensorModel::plain(x.info.clone())
                }
            })
            .collect();
        Self {
            imu,
            sensors,
            initial,
            gate_probability: Some(0.9999),
            gate_recover_after: 3,
            iterations: 1,
            propagation_interval_s: 0.1,
            timing: TimingOptions::default(),
        }
    }
}

impl SensorKind {
    /// Whether a bias state is defined for this kind.
    pub fn has_bias_state(&self) -> bool {
        matches!(
            self,
            SensorKind::Dvl
                | SensorKind::Depth
                | SensorKind::Height
                | SensorKind::Heading
                | SensorKind::Range
        )
    }
    /// Whether a scale-factor state is defined for this kind.
    pub fn has_scale_state(&self) -> bool {
        matches!(self, SensorKind::Dvl | SensorKind::Odometer)
    }
    /// Whether a mounting-misalignment state is defined for this kind (sensors that measure
    /// a direction in their own axes).
    pub fn has_mounting_state(&self) -> bool {
        matches!(
            self,
            SensorKind::Dvl | SensorKind::Nhc | SensorKind::Odometer
        )
    }
    /// Whether the sensor has a lever arm whose error can be estimated.
    pub fn has_lever_arm(&self) -> bool {
        matches!(
            self,
            SensorKind::Position
                | SensorKind::Dvl
                | SensorKind::Range
                | SensorKind::Velocity
                | SensorKind::Nhc
                | SensorKind::Odometer
        )
    }
}
