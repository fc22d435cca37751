//! What flows through the system: IMU increments, aiding measurements (each with the sigma it
//! was made with), and the truth.

use nalgebra::Vector3;

use crate::frames::{B, E, L, Rot, Vec3};
use crate::strapdown::ImuIncrement;

/// Kinds of aiding sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SensorKind {
    /// Horizontal (optionally 3-D) position fix: GNSS, USBL, LBL, terrain fix.
    Position,
    /// Depth below the ellipsoid (pressure sensor) [m].
    Depth,
    /// Height above the ellipsoid (barometer, altimeter) [m].
    Height,
    /// Velocity over ground in body axes (Doppler velocity log).
    Dvl,
    /// Heading relative to north (compass, gyrocompass).
    Heading,
    /// Zero velocity update.
    Zupt,
    /// Range to a transponder at a known position.
    Range,
    /// Velocity of the sensor (a GNSS antenna) relative to E, in north, east, down.
    Velocity,
    /// Non-holonomic constraint of a land vehicle: no sideways and no vertical velocity of a
    /// body point (the sensor's reference point), in the vehicle's axes.
    Nhc,
    /// Odometer or wheel speed: the forward speed of a body point in the vehicle's axes.
    Odometer,
    /// Zero angular rate update: the vehicle does not turn relative to the Earth (at rest).
    Zaru,
}

impl SensorKind {
    /// Name used in files and topics.
    pub fn name(&self) -> &'static str {
        match self {
            SensorKind::Position => "position",
            SensorKind::Depth => "depth",
            SensorKind::Height => "height",
            SensorKind::Dvl => "dvl",
            SensorKind::Heading => "heading",
            SensorKind::Zupt => "zupt",
            SensorKind::Range => "range",
            SensorKind::Velocity => "velocity",
            SensorKind::Nhc => "nhc",
            SensorKind::Odometer => "odometer",
            SensorKind::Zaru => "zaru",
        }
    }
    /// A constraint, not a sensor: a declared property of the motion (at rest; no sideways
    /// or vertical speed) whose sigma bounds how far the vehicle departs from it, rather than
    /// a measurement with a noise. A ZUPT's declared zero carries no noise at all.
    pub fn is_constraint(&self) -> bool {
        matches!(self, SensorKind::Zupt | SensorKind::Zaru | SensorKind::Nhc)
    }
    /// Parse a name written by [`SensorKind::name`].
    pub fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "position" => SensorKind::Position,
            "depth" => SensorKind::Depth,
            "height" => SensorKind::Height,
            "dvl" => SensorKind::Dvl,
            "heading" => SensorKind::Heading,
            "zupt" => SensorKind::Zupt,
            "range" => SensorKind::Range,
            "velocity" => SensorKind::Velocity,
            "nhc" => SensorKind::Nhc,
            "odometer" => SensorKind::Odometer,
            "zaru" => SensorKind::Zaru,
            _ => return None,
        })
    }
    /// All kinds.
    pub const ALL: [SensorKind; 11] = [
        SensorKind::Position,
        SensorKind::Depth,
        SensorKind::Height,
        SensorKind::Dvl,
        SensorKind::Heading,
        SensorKind::Zupt,
        SensorKind::Range,
        SensorKind::Velocity,
        SensorKind::Nhc,
        SensorKind::Odometer,
        SensorKind::Zaru,
    ];
}

/// The fixed properties of an aiding sensor that the estimator needs (stored with the data).
#[derive(Clone, Debug, PartialEq)]
pub struct SensorInfo {
    /// Unique name (also the last part of its topic).
    pub name: String,
    /// Kind.
    pub kind: SensorKind,
    /// Position of the sensor's reference point relative to B's origin, in B [m].
    pub lever_arm_b: Vector3<f64>,
    /// ECEF position of the transponder, for range sensors [m].
    pub transponder_e: Option<Vector3<f64>>,
}

/// One aiding measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Index of the sensor in the dataset's sensor list.
    pub sensor: u16,
    /// Time of validity [s].
    pub t: f64,
    /// The measured value and its sigma.
    pub value: MeasValue,
}

/// Measured values; every one carries the standard deviation it was generated with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MeasValue {
    /// Position of the sensor: n-vector and height, horizontal sigma per axis [m], and the
    /// height's sigma if the height is measured.
    Position {
        /// n-vector, unit length.
        n_e: Vector3<f64>,
        /// Height [m] (meaningful only when `sigma_height_m` is set).
        h: f64,
        /// Sigma of north and of east [m].
        sigma_horizontal_m: f64,
        /// Sigma of the height [m], `None` for a horizontal-only fix.
        sigma_height_m: Option<f64>,
    },
    /// Depth of the sensor below the ellipsoid [m].
    Depth {
        /// Depth [m].
        depth_m: f64,
        /// Sigma [m].
        sigma_m: f64,
    },
    /// Height of the sensor above the ellipsoid [m].
    Height {
        /// Height [m].
        h_m: f64,
        /// Sigma [m].
        sigma_m: f64,
    },
    /// Velocity of the sensor relative to E (the sea floor), decomposed in B [m/s].
    Dvl {
        /// Velocity [m/s].
        v_b: Vector3<f64>,
        /// Sigma per axis [m/s].
        sigma_mps: f64,
    },
    /// Heading of B relative to north [rad].
    Heading {
        /// Heading in (-pi, pi] [rad].
        heading_rad: f64,
        /// Sigma [rad].
        sigma_rad: f64,
    },
    /// The vehicle is at rest.
    Zupt {
        /// Sigma per axis of the zero velocity [m/s].
        sigma_mps: f64,
    },
    /// Range from the sensor to the transponder [m].
    Range {
        /// Range [m].
        range_m: f64,
        /// Sigma [m].
        sigma_m: f64,
    },
    /// Velocity of the sensor relative to E in north, east, down [m/s].
    Velocity {
        /// Velocity [m/s].
        v_n: Vector3<f64>,
        /// Sigma of north and of east [m/s].
        sigma_horizontal_mps: f64,
        /// Sigma of down [m/s].
        sigma_vertical_mps: f64,
    },
    /// The non-holonomic constraint: the measured sideways and vertical velocity of the
    /// sensor's point in the vehicle's axes (zero for real data: the constraint itself; a
    /// simulator draws them from `sigma_mps`) [m/s].
    Nhc {
        /// Sideways velocity [m/s].
        lateral_mps: f64,
        /// Vertical (down) velocity [m/s].
        vertical_mps: f64,
        /// Sigma of each [m/s].
        sigma_mps: f64,
    },
    /// Forward speed of the sensor's point in the vehicle's axes [m/s].
    Odometer {
        /// Speed [m/s] (negative when reversing).
        speed_mps: f64,
        /// Sigma [m/s].
        sigma_mps: f64,
    },
    /// The measured angular rate of the body relative to E, in B, while it does not turn
    /// (zero for real data; a simulator draws it from `sigma_rad_s`) [rad/s].
    Zaru {
        /// Angular rate [rad/s].
        omega_eb_b: Vector3<f64>,
        /// Sigma per axis [rad/s].
        sigma_rad_s: f64,
    },
}

impl MeasValue {
    /// The kind of sensor that produces this value.
    pub fn kind(&self) -> SensorKind {
        match self {
            MeasValue::Position { .. } => SensorKind::Position,
            MeasValue::Depth { .. } => SensorKind::Depth,
            MeasValue::Height { .. } => SensorKind::Height,
            MeasValue::Dvl { .. } => SensorKind::Dvl,
            MeasValue::Heading { .. } => SensorKind::Heading,
            MeasValue::Zupt { .. } => SensorKind::Zupt,
            MeasValue::Range { .. } => SensorKind::Range,
            MeasValue::Velocity { .. } => SensorKind::Velocity,
            MeasValue::Nhc { .. } => SensorKind::Nhc,
            MeasValue::Odometer { .. } => SensorKind::Odometer,
            MeasValue::Zaru { .. } => SensorKind::Zaru,
        }
    }
}

/// An IMU output at the end of its interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// End of the interval [s].
    pub t: f64,
    /// The increments.
    pub inc: ImuIncrement,
}

/// The stored truth (what a dataset keeps of the simulator's `Truth`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthRecord {
    /// Time [s].
    pub t: f64,
    /// Orientation of L relative to E.
    pub c_el: Rot<E, L>,
    /// Height [m].
    pub h: f64,
    /// Attitude.
    pub c_lb: Rot<L, B>,
    /// Velocity relative to E decomposed in L [m/s].
    pub v_eb_l: Vec3<L>,
    /// Angular rate relative to I decomposed in B [rad/s].
    pub omega_ib_b: Vec3<B>,
    /// Specific force decomposed in B [m/s^2].
    pub f_ib_b: Vec3<B>,
    /// The IMU's true gyro bias (constant plus Gauss-Markov) [rad/s], zero where unknown.
    pub gyro_bias_b: Vector3<f64>,
    /// The IMU's true accelerometer bias [m/s^2], zero where unknown.
    pub accel_bias_b: Vector3<f64>,
}

impl TruthRecord {
    /// The navigation state of this truth.
    pub fn nav_state(&self) -> crate::strapdown::NavState {
        crate::strapdown::NavState {
            t: self.t,
            c_el: self.c_el,
            h: self.h,
            v_eb_l: self.v_eb_l,
            c_lb: self.c_lb,
        }
    }
}

/// One record of a dataset.
// Records stream by value at IMU rate; boxing the larger truth variant would allocate per
// sample for nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Record {
    /// IMU output.
    Imu(ImuSample),
    /// Aiding measurement.
    Measurement(Measurement),
    /// Truth.
    Truth(TruthRecord),
}

impl Record {
    /// Time of the record [s].
    pub fn t(&self) -> f64 {
        match self {
            Record::Imu(s) => s.t,
            Record::Measurement(m) => m.t,
            Record::Truth(t) => t.t,
        }
    }
}
