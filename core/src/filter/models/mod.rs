//! Measurement models: for each sensor kind, the innovation `z - h(x)` and the Jacobian
//! `H = dh/d(dx)` with respect to the error state ([`super::error_state`]), both at an explicit
//! linearisation point ([`LinPoint`]). The filter borrows a model for one update and may
//! relinearise it at its iterates (IEKF).
//!
//! Lever arms: a sensor at `l_b` (configured plus the estimated lever-arm error) is at
//! `r + C_eb l_b`; with `C_lb_true = (I + [psi x]) C_lb` its position error is
//! `dp - [(C_lb l_b) x] psi + C_lb dl_b`.
//!
//! Mounting misalignment (DVL, non-holonomic constraint, odometer): the sensor's axes S are B
//! turned by the small rotation `mu`, so a vector in B reads `(I - [mu x]) v_b` in S, and
//! `d/d mu ((I - [mu x]) v) = [v x]`. This is the one misalignment/lever-arm state of the
//! filter ([`super::layout::SensorStates`]); calibration reuses it.
//!
//! Velocity of a body point (DVL, non-holonomic constraint, odometer): the point at `l_b` moves
//! with `v_b = C_bl v + omega_eb_b x l_b`; with `C_bl_true = C_bl (I - [psi x])` its error is
//! `C_bl dv + C_bl ([v x] + C_lb [l_b x] C_bl [omega_ie x]) psi + [omega_eb_b x] dl_b` (the
//! second attitude term: the Earth's rate that `omega_eb_b` subtracts turns with the attitude;
//! the gyro error's effect through the lever arm is below the velocity noise and left out).

use std::borrow::Cow;

use nalgebra::{DMatrix, DVector, Matrix3, RowVector3, Vector3};

use super::engine::Filter;
use super::layout::{BiasStates, Jacobian, SensorStates, StateLayout};
use crate::dataset::records::{MeasValue, SensorKind};
use crate::frames::{B, E, Vec3};
use crate::nvector::Position;
use crate::rotation::{Euler, exp_so3, skew};
use crate::strapdown::NavState;

mod fixes;
mod velocity;

pub use fixes::*;
pub use velocity::*;

/// Why a measurement was refused before it reached the filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Refusal {
    /// A value is NaN or infinite.
    NotFinite,
    /// A sigma is zero or negative.
    BadSigma,
    /// The value is physically absurd (e.g. a DVL speed of 1 km/s, a non-unit n-vector).
    Absurd,
    /// The same sensor at the same time again.
    Duplicate,
    /// Before the estimator's start.
    BeforeStart,
    /// Older than the replay window behind the newest IMU time.
    TooLate,
    /// Stamped later than the newest IMU time plus the lead tolerance.
    Future,
    /// Too many measurements already wait for the IMU.
    PendingFull,
    /// A range sensor without a known transponder position.
    UnknownTransponder,
    /// The sensor index is not in the dataset's sensor list.
    UnknownSensor,
    /// A heading near a pole (within [`NEAR_POLE_M`]), where the heading model fails.
    HeadingAtPole,
    /// A north-east-down velocity near a pole (within [`NEAR_POLE_M`]).
    NorthAtPole,
    /// A zero-angular-rate update before the first IMU step (no rate to compare with).
    NoRateYet,
    /// Rejected by the innovation gate.
    Gated,
}

impl Refusal {
    /// Short name for summaries.
    pub fn name(&self) -> &'static str {
        match self {
            Refusal::NotFinite => "not finite",
            Refusal::BadSigma => "sigma <= 0",
            Refusal::Absurd => "absurd value",
            Refusal::Duplicate => "duplicate time",
            Refusal::BeforeStart => "before the start",
            Refusal::TooLate => "older than the replay window",
            Refusal::Future => "stamped in the future",
            Refusal::PendingFull => "too many waiting for the IMU",
            Refusal::UnknownTransponder => "unknown transponder",
            Refusal::UnknownSensor => "unknown sensor",
            Refusal::HeadingAtPole => "heading at a pole",
            Refusal::NorthAtPole => "north velocity at a pole",
            Refusal::NoRateYet => "no IMU rate yet",
            Refusal::Gated => "wild point (gate)",
        }
    }
}

/// Where a model is linearised: a navigation state, the IMU and sensor error estimates, the
/// compensated angular rate, and the layout that locates the estimates.
#[derive(Clone, Debug)]
pub struct LinPoint<'a> {
    /// Navigation state.
    pub nav: NavState,
    /// IMU and sensor error estimates (navigation entries zero).
    pub est: Cow<'a, DVector<f64>>,
    /// Compensated angular rate of B relative to I, in B [rad/s].
    pub omega_ib_b: Vector3<f64>,
    /// The layout of the error state.
    pub layout: &'a StateLayout,
    /// Whether a zero-velocity or zero-angular-rate update declared the vehicle at rest just
    /// before ([`Filter::at_rest`]): the velocity sensors then take their Jacobians' speed and
    /// turn rate at the truth they declared, zero, not at the estimate (whose velocity at rest
    /// is its own error; a coefficient taken from it claims heading information that the
    /// standing vehicle does not give).
    pub at_rest: bool,
}

/// A model linearised at a point.
#[derive(Clone, Debug, PartialEq)]
pub struct Linearized {
    /// `z - h(x)`, angles wrapped to (-pi, pi].
    pub innovation: DVector<f64>,
    /// `dh / d(dx)`.
    pub h: DMatrix<f64>,
}

/// A measurement with its model: the predicted measurement and Jacobian at a linearisation
/// point, and the noise covariance.
pub trait MeasurementModel: std::fmt::Debug {
    /// Number of components.
    fn dim(&self) -> usize;
    /// Noise covariance `R`.
    fn noise(&self) -> DMatrix<f64>;
    /// Innovation and Jacobian at `at`.
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized;
    /// Whether the update consumes the filter's gyro window
    /// ([`Filter::rate_window`], restarted by the update).
    fn takes_rate_window(&self) -> bool {
        false
    }
    /// Whether the measurement says the vehicle is at rest (a ZUPT or ZARU): once applied,
    /// it holds for the velocity sensors' linearisation until the next is due
    /// ([`Filter::at_rest`]).
    fn declares_rest(&self) -> bool {
        false
    }
}

fn bias_scalar(states: &SensorStates, est: &DVector<f64>) -> f64 {
    match states.bias {
        Some(BiasStates::Scalar(b)) => b.get(est),
        _ => 0.0,
    }
}

fn lever_of(lever_b: &Vector3<f64>, states: &SensorStates, est: &DVector<f64>) -> Vector3<f64> {
    lever_b + states.lever.map_or_else(Vector3::zeros, |b| b.get(est))
}

/// Angular rate of B relative to E in B at a linearisation point [rad/s].
fn omega_eb_b(at: &LinPoint<'_>) -> Vector3<f64> {
    let c_bl = at.nav.c_lb.matrix().transpose();
    at.omega_ib_b - c_bl * crate::earth::earth_rate_l(&at.nav.c_el).into_vector()
}

/// The velocity of the body point at `lever` in the sensor axes (turned by the estimated
/// mounting misalignment), the velocity that the Jacobian's coefficients take, and its
/// Jacobian rows, before any scale factor: `(v_sensor, v_coef, H)`. The coefficients take
/// the estimate's velocity and turn rate, or zero for both when the vehicle is declared at
/// rest (`at.at_rest`): at rest the true velocity is zero and the estimate's is only its
/// error, and a coefficient made of that error claims attitude, mounting and scale
/// information in proportion to its square (README, land vehicles: "At rest, the velocity
/// sensors claim the heading"). The prediction always takes the estimate.
fn point_velocity(
    at: &LinPoint<'_>,
    lever_b: &Vector3<f64>,
    st: &SensorStates,
) -> (Vector3<f64>, Vector3<f64>, Jacobian) {
    let nav = &at.nav;
    let est = &at.est;
    let c_bl = nav.c_lb.matrix().transpose();
    let v = nav.v_eb_l.into_vector();
    let w = omega_eb_b(at);
    let lever = lever_of(lever_b, st, est);
    let v_body = c_bl * v + w.cross(&lever);
    let (v_c, w_c) = if at.at_rest {
        (Vector3::zeros(), Vector3::zeros())
    } else {
        (v, w)
    };
    let v_body_c = c_bl * v_c + w_c.cross(&lever);
    let mu = st.mounting.map_or_else(Vector3::zeros, |b| b.get(est));
    let m = Matrix3::identity() - skew(&mu);
    let omega_ie_l = crate::earth::earth_rate_l(&nav.c_el).into_vector();
    let mut h = Jacobian::zeros(3, at.layout);
    h.set3(0, at.layout.vel, &(m * c_bl), 3);
    // The attitude turns the velocity into B, and the Earth's rate that omega_eb_b subtracts
    // (that term does not vanish at rest: it is how the estimated rate depends on the
    // attitude, whatever the true rate).
    h.set3(
        0,
        at.layout.att,
        &(m * (c_bl * skew(&v_c) + skew(&lever) * c_bl * skew(&omega_ie_l))),
        3,
    );
    if let Some(mb) = st.mounting {
        h.set3(0, mb, &skew(&v_body_c), 3);
    }
    if let Some(lb) = st.lever {
        h.set3(0, lb, &(m * skew(&w_c)), 3);
    }
    (m * v_body, m * v_body_c, h)
}

/// Distance from a pole within which the filter refuses a heading and a north-east-down
/// velocity [m] (counted as "heading at a pole", "north velocity at a pole"). North is
/// undefined only at the pole itself, but these models are not consistent close to it: the car
/// with GNSS velocity alone had 99.9 % of its errors within 3 sigma 11 km from the North Pole,
/// 95.8 % at 1.1 km and 68 % at 110 m (measured with the limit at 10 m, 2026-12-24; adding the
/// position's turn of north to their noise did not mend it: 69 %; the cause is not found).
/// The limit was meant as 10 m and, written on `1 - |n_z|`, was 11.3 km by accident.
pub const NEAR_POLE_M: f64 = 10_000.0;

/// The sensor's ECEF position for a lever arm [m].
pub fn sensor_ecef(nav: &NavState, lever_b: &Vector3<f64>) -> Vec3<E> {
    nav.position().ecef() + nav.c_eb() * Vec3::<B>::from_vector(*lever_b)
}

/// Validate a measurement and build its model. `sensor` indexes the filter's sensor list.
pub fn prepare(
    filter: &Filter,
    sensor: usize,
    value: &MeasValue,
) -> Result<Box<dyn MeasurementModel>, Refusal> {
    let cfg = filter.config();
    let sm = cfg.sensors.get(sensor).ok_or(Refusal::UnknownSensor)?;
    let states = filter.layout().sensors[sensor];
    let lever_b = sm.info.lever_arm_b;
    let sigma = |s: f64| -> Result<f64, Refusal> {
        if !s.is_finite() {
            return Err(Refusal::NotFinite);
        }
        if s <= 0.0 {
            return Err(Refusal::BadSigma);
        }
        Ok(sm.sigma_override.unwrap_or(s))
    };
    let finite = |x: &[f64]| x.iter().all(|v| v.is_finite());
    Ok(match *value {
        MeasValue::Position {
            n_e,
            h,
            sigma_horizontal_m,
            sigma_height_m,
        } => {
            if !finite(n_e.as_slice()) || !h.is_finite() {
                return Err(Refusal::NotFinite);
            }
            if (n_e.norm() - 1.0).abs() > 1e-6 {
                return Err(Refusal::Absurd);
            }
            let fix = Position::from_n(n_e, h).map_err(|_| Refusal::Absurd)?;
            Box::new(PositionFix {
                fix_e: fix.ecef(),
                fix_h: fix.h,
                lever_b,
                states,
                sigma_horizontal_m: sigma(sigma_horizontal_m)?,
                sigma_height_m: sigma_height_m.map(sigma).transpose()?,
            })
        }
        MeasValue::Depth { depth_m, sigma_m }
        | MeasValue::Height {
            h_m: depth_m,
            sigma_m,
        } => {
            if !depth_m.is_finite() {
                return Err(Refusal::NotFinite);
            }
            if depth_m.abs() > 1e8 {
                return Err(Refusal::Absurd);
            }
            Box::new(Vertical {
                z: depth_m,
                sign: if value.kind() == SensorKind::Depth {
                    1.0
                } else {
                    -1.0
                },
                sigma_m: sigma(sigma_m)?,
                lever_b,
                states,
            })
        }
        MeasValue::Dvl { v_b, sigma_mps } => {
            if !finite(v_b.as_slice()) {
                return Err(Refusal::NotFinite);
            }
            if v_b.norm() > 100.0 {
                return Err(Refusal::Absurd);
            }
            Box::new(Dvl {
                v: v_b,
                sigma_mps: sigma(sigma_mps)?,
                lever_b,
                states,
            })
        }
        MeasValue::Heading {
            heading_rad,
            sigma_rad,
        } => {
            if !heading_rad.is_finite() {
                return Err(Refusal::NotFinite);
            }
            let s = sigma(sigma_rad)?;
            // Heading is undefined at the poles: refuse near one (see `NEAR_POLE_M`).
            let n = crate::nvector::n_from_c_el(&filter.nav().c_el);
            if crate::nvector::pole_distance_m(&n) < NEAR_POLE_M {
                return Err(Refusal::HeadingAtPole);
            }
            Box::new(Heading {
                heading_rad,
                sigma_rad: s,
                states,
            })
        }
        MeasValue::Zupt { sigma_mps } => Box::new(Zupt {
            sigma_mps: sigma(sigma_mps)?,
        }),
        MeasValue::Velocity {
            v_n,
            sigma_horizontal_mps,
            sigma_vertical_mps,
        } => {
            if !finite(v_n.as_slice()) {
                return Err(Refusal::NotFinite);
            }
            if v_n.norm() > crate::policy::MAX_SPEED_MPS {
                return Err(Refusal::Absurd);
            }
            let (sh, sv) = (sigma(sigma_horizontal_mps)?, sigma(sigma_vertical_mps)?);
            let n = crate::nvector::n_from_c_el(&filter.nav().c_el);
            if crate::nvector::pole_distance_m(&n) < NEAR_POLE_M {
                return Err(Refusal::NorthAtPole);
            }
            Box::new(VelocityNed {
                v_n,
                sigma_horizontal_mps: sh,
                sigma_vertical_mps: sv,
                lever_b,
                states,
            })
        }
        MeasValue::Nhc {
            lateral_mps,
            vertical_mps,
            sigma_mps,
        } => {
            if !(lateral_mps.is_finite() && vertical_mps.is_finite()) {
                return Err(Refusal::NotFinite);
            }
            if lateral_mps.abs().max(vertical_mps.abs()) > crate::policy::MAX_SPEED_MPS {
                return Err(Refusal::Absurd);
            }
            let nav = filter.nav();
            let v_b = nav.c_lb.matrix().transpose() * nav.v_eb_l.into_vector();
            Box::new(Nhc {
                z: [lateral_mps, vertical_mps],
                sigma_mps: sigma(sigma_mps)?,
                slip_s: sm.slip_s,
                lateral_accel: filter.omega_ib_b().z * v_b.x,
                lever_b,
                states,
            })
        }
        MeasValue::Odometer {
            speed_mps,
            sigma_mps,
        } => {
            if !speed_mps.is_finite() {
                return Err(Refusal::NotFinite);
            }
            if speed_mps.abs() > crate::policy::MAX_SPEED_MPS {
                return Err(Refusal::Absurd);
            }
            Box::new(Odometer {
                speed_mps,
                sigma_mps: sigma(sigma_mps)?,
                lever_b,
                states,
            })
        }
        MeasValue::Zaru {
            omega_eb_b,
            sigma_rad_s,
        } => {
            if !finite(omega_eb_b.as_slice()) {
                return Err(Refusal::NotFinite);
            }
            if omega_eb_b.amax() > 10.0 {
                return Err(Refusal::Absurd);
            }
            let s = sigma(sigma_rad_s)?;
            let l = filter.layout();
            let est = filter.estimates();
            let scale = l.get_or_zero(l.gyro_scale, est);
            let (window, span) = filter.rate_window();
            let (raw_rate, dt) = if span > 0.0 && span <= ZARU_MAX_WINDOW_S {
                (window / span, span)
            } else {
                let dt = filter.step_dt();
                if dt <= 0.0 {
                    return Err(Refusal::NoRateYet);
                }
                let raw = (filter.omega_ib_b() + l.gyro_bias_total(est))
                    .component_div(&(Vector3::repeat(1.0) - scale));
                (raw, dt)
            };
            Box::new(Zaru {
                omega: omega_eb_b,
                sigma_rad_s: s,
                step_noise_var: cfg.imu.gyro_arw.powi(2) / dt,
                raw_rate,
            })
        }
        MeasValue::Range { range_m, sigma_m } => {
            if !range_m.is_finite() {
                return Err(Refusal::NotFinite);
            }
            if !(0.0..1e8).contains(&range_m) {
                return Err(Refusal::Absurd);
            }
            let s = sigma(sigma_m)?;
            let transponder = sm.info.transponder_e.ok_or(Refusal::UnknownTransponder)?;
            Box::new(Range {
                range_m,
                sigma_m: s,
                transponder_e: Vec3::from_vector(transponder),
                lever_b,
                states,
            })
        }
    })
}
