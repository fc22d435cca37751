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
    /// A heading where heading is undefined (within 10 m of a pole).
    HeadingAtPole,
    /// A north-east-down velocity where north is undefined (within 10 m of a pole).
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
/// mounting misalignment) and its Jacobian rows, before any scale factor: `(v_sensor, v_body,
/// m, H)` with `m = I - [mu x]`.
fn point_velocity(
    at: &LinPoint<'_>,
    lever_b: &Vector3<f64>,
    st: &SensorStates,
) -> (Vector3<f64>, Vector3<f64>, Matrix3<f64>, Jacobian) {
    let nav = &at.nav;
    let est = &at.est;
    let c_bl = nav.c_lb.matrix().transpose();
    let v = nav.v_eb_l.into_vector();
    let w = omega_eb_b(at);
    let lever = lever_of(lever_b, st, est);
    let v_body = c_bl * v + w.cross(&lever);
    let mu = st.mounting.map_or_else(Vector3::zeros, |b| b.get(est));
    let m = Matrix3::identity() - skew(&mu);
    let omega_ie_l = crate::earth::earth_rate_l(&nav.c_el).into_vector();
    let mut h = Jacobian::zeros(3, at.layout);
    h.set3(0, at.layout.vel, &(m * c_bl), 3);
    // The attitude turns the velocity into B, and the Earth's rate that omega_eb_b subtracts.
    h.set3(
        0,
        at.layout.att,
        &(m * (c_bl * skew(&v) + skew(&lever) * c_bl * skew(&omega_ie_l))),
        3,
    );
    if let Some(mb) = st.mounting {
        h.set3(0, mb, &skew(&v_body), 3);
    }
    if let Some(lb) = st.lever {
        h.set3(0, lb, &(m * skew(&w)), 3);
    }
    (m * v_body, v_body, m, h)
}

/// The sensor's ECEF position for a lever arm [m].
pub fn sensor_ecef(nav: &NavState, lever_b: &Vector3<f64>) -> Vec3<E> {
    nav.position().ecef() + nav.c_eb() * Vec3::<B>::from_vector(*lever_b)
}

/// A position fix (GNSS, USBL): horizontal, optionally with height.
#[derive(Clone, Debug)]
pub struct PositionFix {
    /// The fix, ECEF [m].
    pub fix_e: Vec3<E>,
    /// The fix's height [m].
    pub fix_h: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
    /// Horizontal sigma per axis [m].
    pub sigma_horizontal_m: f64,
    /// Height sigma [m], when the height is measured.
    pub sigma_height_m: Option<f64>,
}

impl MeasurementModel for PositionFix {
    fn dim(&self) -> usize {
        if self.sigma_height_m.is_some() { 3 } else { 2 }
    }
    fn noise(&self) -> DMatrix<f64> {
        let s = self.sigma_horizontal_m.powi(2);
        let mut r = DMatrix::from_diagonal_element(self.dim(), self.dim(), s);
        if let Some(v) = self.sigma_height_m {
            r[(2, 2)] = v * v;
        }
        r
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let dim = self.dim();
        let nav = &at.nav;
        let lever = lever_of(&self.lever_b, &self.states, &at.est);
        let cl = nav.c_lb.matrix() * lever;
        let d_l = (nav.c_el.transpose() * (self.fix_e - sensor_ecef(nav, &lever))).into_vector();
        // Vertical: the height difference (down positive), as the error state's dp_z.
        let h_sensor = nav.h - cl.z;
        let nu = [d_l.x, d_l.y, -(self.fix_h - h_sensor)];
        let mut h = Jacobian::zeros(dim, at.layout);
        h.set3(0, at.layout.pos, &Matrix3::identity(), dim);
        h.set3(0, at.layout.att, &(-skew(&cl)), dim);
        if let Some(b) = self.states.lever {
            h.set3(0, b, nav.c_lb.matrix(), dim);
        }
        Linearized {
            innovation: DVector::from_column_slice(&nu[..dim]),
            h: h.into_matrix(),
        }
    }
}

/// Depth below (sign +1) or height above (sign -1) the ellipsoid of the sensor, with bias.
#[derive(Clone, Debug)]
pub struct Vertical {
    /// Measured depth or height [m].
    pub z: f64,
    /// +1 for depth, -1 for height.
    pub sign: f64,
    /// Sigma [m].
    pub sigma_m: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Vertical {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_m.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let cl = nav.c_lb.matrix() * self.lever_b;
        let h_sensor = nav.h - cl.z;
        let pred = -self.sign * h_sensor + bias_scalar(&self.states, &at.est);
        let mut h = Jacobian::zeros(1, at.layout);
        // dp_z is down: the true height is h - dp_z.
        h.set_row3(0, at.layout.pos, &RowVector3::new(0.0, 0.0, self.sign));
        let row = -skew(&cl).row(2) * self.sign;
        h.set_row3(0, at.layout.att, &row);
        if let Some(BiasStates::Scalar(b)) = self.states.bias {
            h.set1(0, b, 1.0);
        }
        Linearized {
            innovation: DVector::from_element(1, self.z - pred),
            h: h.into_matrix(),
        }
    }
}

/// Doppler velocity log: velocity over ground of the sensor in its axes, with scale factor,
/// bias, mounting misalignment and lever arm.
#[derive(Clone, Debug)]
pub struct Dvl {
    /// Measured velocity [m/s].
    pub v: Vector3<f64>,
    /// Sigma per axis [m/s].
    pub sigma_mps: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Dvl {
    fn dim(&self) -> usize {
        3
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::identity(3, 3) * self.sigma_mps.powi(2)
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let st = &self.states;
        let est = &at.est;
        let (v_sensor, _, _, hp) = point_velocity(at, &self.lever_b, st);
        let k = st.scale.map_or(0.0, |s| s.get(est));
        let b = match st.bias {
            Some(BiasStates::Vector(b)) => b.get(est),
            _ => Vector3::zeros(),
        };
        let pred = v_sensor * (1.0 + k) + b;
        let mut h = hp.into_matrix() * (1.0 + k);
        if let Some(s) = st.scale {
            h.column_mut(s.index()).copy_from(&v_sensor);
        }
        if let Some(BiasStates::Vector(bb)) = st.bias {
            h.fixed_view_mut::<3, 3>(0, bb.range().start)
                .copy_from(&Matrix3::identity());
        }
        Linearized {
            innovation: DVector::from_column_slice((self.v - pred).as_slice()),
            h,
        }
    }
}

/// Velocity of the sensor (a GNSS antenna at the lever arm) relative to E, measured in
/// north, east, down and compared in L (the horizontal sigma is the same for north and east,
/// so the noise is unchanged by the wander rotation about the vertical).
#[derive(Clone, Debug)]
pub struct VelocityNed {
    /// Measured velocity [m/s] (N, E, D).
    pub v_n: Vector3<f64>,
    /// Horizontal sigma per axis [m/s].
    pub sigma_horizontal_mps: f64,
    /// Vertical sigma [m/s].
    pub sigma_vertical_mps: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for VelocityNed {
    fn dim(&self) -> usize {
        3
    }
    fn noise(&self) -> DMatrix<f64> {
        let h = self.sigma_horizontal_mps.powi(2);
        DMatrix::from_diagonal(&DVector::from_column_slice(&[
            h,
            h,
            self.sigma_vertical_mps.powi(2),
        ]))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let st = &self.states;
        let c_lb = *nav.c_lb.matrix();
        let w = omega_eb_b(at);
        let lever = lever_of(&self.lever_b, st, &at.est);
        let rot = c_lb * w.cross(&lever);
        let pred_l = nav.v_eb_l.into_vector() + rot;
        let z_l = nav.c_nl().matrix().transpose() * self.v_n;
        // rot = C_lb (omega_ib_b x l) - omega_ie_l x (C_lb l): the first turns with the attitude
        // error, the second through the lever arm alone.
        let omega_ie_l = crate::earth::earth_rate_l(&nav.c_el).into_vector();
        let ib = c_lb * at.omega_ib_b.cross(&lever);
        let mut h = Jacobian::zeros(3, at.layout);
        h.set3(0, at.layout.vel, &Matrix3::identity(), 3);
        h.set3(
            0,
            at.layout.att,
            &(-skew(&ib) + skew(&omega_ie_l) * skew(&(c_lb * lever))),
            3,
        );
        if let Some(lb) = st.lever {
            h.set3(0, lb, &(c_lb * skew(&w)), 3);
        }
        Linearized {
            innovation: DVector::from_column_slice((z_l - pred_l).as_slice()),
            h: h.into_matrix(),
        }
    }
}

/// The non-holonomic constraint of a land vehicle: the body point at the lever arm (a rear
/// axle's centre) has no sideways and no vertical velocity in the vehicle's axes (B turned by
/// the mounting misalignment). The constraint breaks in skids; the sigma is widened with the
/// lateral acceleration, `sigma^2 + (slip_s * |omega_z v_x|)^2` (a tyre's slip velocity grows
/// with the lateral acceleration it carries), and the gate rejects what is left.
#[derive(Clone, Debug)]
pub struct Nhc {
    /// Measured sideways and vertical velocity (zero on real data) [m/s].
    pub z: [f64; 2],
    /// Sigma of each [m/s].
    pub sigma_mps: f64,
    /// Slip velocity per lateral acceleration [s] (0: no widening).
    pub slip_s: f64,
    /// Lateral acceleration at the linearisation point where the model was built [m/s^2].
    pub lateral_accel: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Nhc {
    fn dim(&self) -> usize {
        2
    }
    fn noise(&self) -> DMatrix<f64> {
        let v = self.sigma_mps.powi(2) + (self.slip_s * self.lateral_accel).powi(2);
        DMatrix::identity(2, 2) * v
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let (v_sensor, _, _, hp) = point_velocity(at, &self.lever_b, &self.states);
        let h = hp.into_matrix().rows(1, 2).into_owned();
        Linearized {
            innovation: DVector::from_column_slice(&[
                self.z[0] - v_sensor.y,
                self.z[1] - v_sensor.z,
            ]),
            h,
        }
    }
}

/// Odometer or wheel speed: the forward speed of the body point at the lever arm (the wheel)
/// in the vehicle's axes, times `1 + k` with `k` the scale-factor error state.
#[derive(Clone, Debug)]
pub struct Odometer {
    /// Measured speed [m/s].
    pub speed_mps: f64,
    /// Sigma [m/s].
    pub sigma_mps: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Odometer {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_mps.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let st = &self.states;
        let (v_sensor, _, _, hp) = point_velocity(at, &self.lever_b, st);
        let k = st.scale.map_or(0.0, |s| s.get(&at.est));
        let mut h = hp.into_matrix().rows(0, 1).into_owned() * (1.0 + k);
        if let Some(s) = st.scale {
            h[(0, s.index())] = v_sensor.x;
        }
        Linearized {
            innovation: DVector::from_element(1, self.speed_mps - (1.0 + k) * v_sensor.x),
            h,
        }
    }
}

/// Zero angular rate (at rest): the body does not turn relative to E, so the compensated gyro
/// rate minus the Earth's rate is the gyro error. The rate compared is the raw mean gyro rate
/// since the previous zero-angular-rate update ([`Filter::rate_window`]; each update uses its
/// own samples, so their noises are independent), or over the last IMU step alone when that
/// window is longer than [`ZARU_MAX_WINDOW_S`] (it may hold motion from before the stop). It is
/// compensated at the linearisation point's estimates (so that iterations see their own bias
/// estimates); its white noise `N^2 / T` (`N` the configured angle random walk, `T` the window)
/// is added to the sigma.
#[derive(Clone, Debug)]
pub struct Zaru {
    /// Measured angular rate relative to E (zero on real data) [rad/s].
    pub omega: Vector3<f64>,
    /// Sigma per axis [rad/s].
    pub sigma_rad_s: f64,
    /// The gyro white noise variance over the last step [rad^2/s^2].
    pub step_noise_var: f64,
    /// The raw (uncompensated) mean gyro rate over the last step [rad/s].
    pub raw_rate: Vector3<f64>,
}

/// Longest gyro window a zero-angular-rate update averages [s].
pub const ZARU_MAX_WINDOW_S: f64 = 1.0;

impl MeasurementModel for Zaru {
    fn dim(&self) -> usize {
        3
    }
    fn takes_rate_window(&self) -> bool {
        true
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::identity(3, 3) * (self.sigma_rad_s.powi(2) + self.step_noise_var)
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let l = at.layout;
        let c_bl = at.nav.c_lb.matrix().transpose();
        let omega_ie_l = crate::earth::earth_rate_l(&at.nav.c_el).into_vector();
        let scale = l.get_or_zero(l.gyro_scale, &at.est);
        let omega_ib = (Vector3::repeat(1.0) - scale).component_mul(&self.raw_rate)
            - l.gyro_bias_total(&at.est);
        let pred = omega_ib - c_bl * omega_ie_l;
        let mut h = Jacobian::zeros(3, l);
        h.set3(0, l.att, &(-c_bl * skew(&omega_ie_l)), 3);
        for b in [l.gyro_bias, l.gyro_gm].into_iter().flatten() {
            h.set3(0, b, &(-Matrix3::identity()), 3);
        }
        if let Some(b) = l.gyro_scale {
            h.set3(0, b, &(-Matrix3::from_diagonal(&self.raw_rate)), 3);
        }
        Linearized {
            innovation: DVector::from_column_slice((self.omega - pred).as_slice()),
            h: h.into_matrix(),
        }
    }
}

/// Heading of B relative to north, with bias.
#[derive(Clone, Debug)]
pub struct Heading {
    /// Measured heading [rad].
    pub heading_rad: f64,
    /// Sigma [rad].
    pub sigma_rad: f64,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Heading {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_rad.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let c_nl = *nav.c_nl().matrix();
        let yaw =
            |psi: &Vector3<f64>| Euler::from_dcm(&(c_nl * exp_so3(psi) * nav.c_lb.matrix())).yaw;
        let pred = yaw(&Vector3::zeros()) + bias_scalar(&self.states, &at.est);
        let mut h = Jacobian::zeros(1, at.layout);
        let eps = 1e-6;
        let mut row = RowVector3::zeros();
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = eps;
            row[j] = crate::sim::sensors::wrap_pi(yaw(&d) - yaw(&-d)) / (2.0 * eps);
        }
        h.set_row3(0, at.layout.att, &row);
        if let Some(BiasStates::Scalar(b)) = self.states.bias {
            h.set1(0, b, 1.0);
        }
        Linearized {
            innovation: DVector::from_element(
                1,
                crate::sim::sensors::wrap_pi(self.heading_rad - pred),
            ),
            h: h.into_matrix(),
        }
    }
}

/// Zero velocity: the vehicle is at rest.
#[derive(Clone, Debug)]
pub struct Zupt {
    /// Sigma per axis [m/s].
    pub sigma_mps: f64,
}

impl MeasurementModel for Zupt {
    fn dim(&self) -> usize {
        3
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::identity(3, 3) * self.sigma_mps.powi(2)
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let mut h = Jacobian::zeros(3, at.layout);
        h.set3(0, at.layout.vel, &Matrix3::identity(), 3);
        Linearized {
            innovation: DVector::from_column_slice((-at.nav.v_eb_l.into_vector()).as_slice()),
            h: h.into_matrix(),
        }
    }
}

/// Range from the sensor to a transponder at a known position, with bias.
#[derive(Clone, Debug)]
pub struct Range {
    /// Measured range [m].
    pub range_m: f64,
    /// Sigma [m].
    pub sigma_m: f64,
    /// Transponder, ECEF [m].
    pub transponder_e: Vec3<E>,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Range {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_m.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let lever = lever_of(&self.lever_b, &self.states, &at.est);
        let d_e = self.transponder_e - sensor_ecef(nav, &lever);
        let range = d_e.norm();
        let u_l = (nav.c_el.transpose() * d_e).into_vector() / range.max(1e-9);
        let cl = nav.c_lb.matrix() * lever;
        let mut h = Jacobian::zeros(1, at.layout);
        h.set_row3(0, at.layout.pos, &(-u_l.transpose()));
        // d range / d psi = -u^T (-[cl x]) = u^T [cl x]
        h.set_row3(0, at.layout.att, &(u_l.transpose() * skew(&cl)));
        if let Some(b) = self.states.lever {
            h.set_row3(0, b, &(-u_l.transpose() * nav.c_lb.matrix()));
        }
        if let Some(BiasStates::Scalar(b)) = self.states.bias {
            h.set1(0, b, 1.0);
        }
        let pred = range + bias_scalar(&self.states, &at.est);
        Linearized {
            innovation: DVector::from_element(1, self.range_m - pred),
            h: h.into_matrix(),
        }
    }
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
            // Heading is undefined at the poles: refuse within 10 m of one.
            let nz = crate::nvector::n_from_c_el(&filter.nav().c_el).get(2);
            if (1.0 - nz.abs()) * 6.4e6 < 10.0 {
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
            let nz = crate::nvector::n_from_c_el(&filter.nav().c_el).get(2);
            if (1.0 - nz.abs()) * 6.4e6 < 10.0 {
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
