//! aidnav-ipc: the fixed-size messages that aidnav's real-time processes exchange through
//! iceoryx2 shared memory, and the one place where each service's quality of service is
//! defined.
//!
//! Every payload is `#[repr(C)]`, pointer-free and `Copy`, starts with a [`Header`] (sequence
//! number and timestamp), carries an explicit versioned type name (`aidnav.<Name>.v<N>`, the
//! name iceoryx2 compares across processes), and has its size checked at compile time so that
//! a layout change is a deliberate, versioned act. Matrices are row-major `[f64; 9]`, vectors
//! `[f64; 3]`; times are the core's f64 seconds (`t_s`, exact) beside the header's integer
//! nanoseconds. Conversions to and from `aidnav-core` types live outside this crate (in the
//! services' common crate), so that the message layout does not depend on the navigation core.
//!
//! Every stream implements [`Stream`]: its service name and its [`Qos`] are constants of the
//! type, and [`open`] is the only way the services open a stream, so that every opener asks for
//! exactly what the creator set (iceoryx2 refuses a mismatch, see the pitfalls in the README).
//!
//! Zero-copy: [`loan_in_place`] hands the publisher's loaned shared-memory sample to a closure
//! that writes the message where the subscribers will read it (no message is built on the stack
//! and copied in), and subscribers read the received sample in place.
//!
//! This is also the one crate allowed `unsafe` (the ZeroCopySend derive, the in-place loan, and
//! the few operating-system calls of [`os`] that no safe crate offers), so that the rest of the
//! workspace can forbid it.

pub mod os;

use iceoryx2::node::Node;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::{event, publish_subscribe};

/// Common header of every message.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("aidnav.Header.v1")]
pub struct Header {
    /// Per-stream sequence number, starting at 0 and increasing by one per message; a
    /// subscriber that sees a jump knows how many messages it lost.
    pub seq: u64,
    /// Time of validity of the payload [ns] on the mission clock.
    pub t_ns: i64,
}

const _: () = assert!(core::mem::size_of::<Header>() == 16);

impl Header {
    /// Number of messages missing between `self` and the next received header `next`
    /// (0 when `next` follows directly; `None` when `next` is not later than `self`).
    pub fn gap_to(&self, next: &Header) -> Option<u64> {
        next.seq.checked_sub(self.seq)?.checked_sub(1)
    }
}

/// Nanoseconds of a time in seconds (rounded; for the header only, the payload keeps `t_s`).
pub fn t_ns(t_s: f64) -> i64 {
    (t_s * 1e9).round() as i64
}

/// One IMU output: angle and velocity increments in the body frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.ImuSample.v2")]
pub struct ImuSample {
    /// Header.
    pub header: Header,
    /// End of the interval [s].
    pub t_s: f64,
    /// Angle increment, body frame [rad].
    pub dtheta_ib_b: [f64; 3],
    /// Velocity increment, body frame [m/s].
    pub dv_ib_b: [f64; 3],
    /// Interval [s].
    pub dt_s: f64,
    /// CLOCK_MONOTONIC [ns] at which the source published the sample (pipeline latency).
    pub sent_ns: u64,
    /// The next sequence number of each measurement stream (position, scalar, DVL) when this
    /// sample was published: every measurement the source published before this sample has a
    /// lower number. A consumer that takes the measurements below these numbers before the
    /// sample sees the source's order exactly, whatever the streams' relative delays.
    /// [`ORDER_UNKNOWN`] when the source does not know (a sensor driver on its own).
    pub meas_next_seq: [u64; 3],
}
const _: () = assert!(core::mem::size_of::<ImuSample>() == 112);

/// [`ImuSample::meas_next_seq`] of a source that does not order its streams.
pub const ORDER_UNKNOWN: u64 = u64::MAX;

/// Position fix: n-vector and height.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.PositionFix.v1")]
pub struct PositionFix {
    /// Header.
    pub header: Header,
    /// Time of validity [s].
    pub t_s: f64,
    /// Sensor index (as in the scenario).
    pub sensor: u64,
    /// n-vector in E.
    pub n_e: [f64; 3],
    /// Ellipsoidal height [m].
    pub h_m: f64,
    /// Horizontal sigma [m].
    pub sigma_horizontal_m: f64,
    /// Height sigma [m]; NaN when the fix has no height.
    pub sigma_height_m: f64,
}
const _: () = assert!(core::mem::size_of::<PositionFix>() == 80);

/// A scalar measurement (depth, height, heading, range, or a zero-velocity update where the
/// value is unused), with its kind.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.ScalarMeasurement.v1")]
pub struct ScalarMeasurement {
    /// Header.
    pub header: Header,
    /// Time of validity [s].
    pub t_s: f64,
    /// Sensor index (as in the scenario).
    pub sensor: u64,
    /// Which kind: one of the `SCALAR_*` constants.
    pub kind: u64,
    /// Depth [m], height [m], heading [rad], range [m], speed [m/s]; unused for a ZUPT.
    pub value: f64,
    /// Sigma in the value's unit (m/s for a ZUPT).
    pub sigma: f64,
}
const _: () = assert!(core::mem::size_of::<ScalarMeasurement>() == 56);

/// [`ScalarMeasurement::kind`]: depth below the ellipsoid [m].
pub const SCALAR_DEPTH: u64 = 1;
/// [`ScalarMeasurement::kind`]: ellipsoidal height [m].
pub const SCALAR_HEIGHT: u64 = 2;
/// [`ScalarMeasurement::kind`]: heading [rad].
pub const SCALAR_HEADING: u64 = 3;
/// [`ScalarMeasurement::kind`]: zero-velocity update (sigma [m/s]).
pub const SCALAR_ZUPT: u64 = 4;
/// [`ScalarMeasurement::kind`]: range to a transponder [m].
pub const SCALAR_RANGE: u64 = 5;
/// [`ScalarMeasurement::kind`]: odometer forward speed [m/s].
pub const SCALAR_ODOMETER: u64 = 6;

/// A three-component measurement with its kind: DVL velocity over ground in the sensor axes,
/// GNSS velocity in north-east-down, the non-holonomic constraint (sideways, vertical, unused)
/// or a zero-angular-rate update (rate relative to E in the body axes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.VectorMeasurement.v1")]
pub struct VectorMeasurement {
    /// Header.
    pub header: Header,
    /// Time of validity [s].
    pub t_s: f64,
    /// Sensor index (as in the scenario).
    pub sensor: u64,
    /// Which kind: one of the `VECTOR_*` constants.
    pub kind: u64,
    /// The value [m/s, rad/s by kind].
    pub value: [f64; 3],
    /// Sigma per component in the value's unit (unused components 0).
    pub sigma: [f64; 3],
}
const _: () = assert!(core::mem::size_of::<VectorMeasurement>() == 88);

/// [`VectorMeasurement::kind`]: DVL velocity over ground in the sensor axes [m/s].
pub const VECTOR_DVL: u64 = 1;
/// [`VectorMeasurement::kind`]: GNSS velocity in north, east, down [m/s].
pub const VECTOR_VELOCITY: u64 = 2;
/// [`VectorMeasurement::kind`]: non-holonomic constraint, sideways and vertical [m/s].
pub const VECTOR_NHC: u64 = 3;
/// [`VectorMeasurement::kind`]: zero angular rate relative to E, body axes [rad/s].
pub const VECTOR_ZARU: u64 = 4;

/// A navigation state: position as `c_el` + height, velocity in L, attitude `c_lb`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct NavFields {
    /// Time [s].
    pub t_s: f64,
    /// `c_el`, row-major.
    pub c_el: [f64; 9],
    /// Height [m].
    pub h_m: f64,
    /// Velocity of B relative to E in L [m/s].
    pub v_eb_l: [f64; 3],
    /// `c_lb`, row-major.
    pub c_lb: [f64; 9],
}
const _: () = assert!(core::mem::size_of::<NavFields>() == 184);

/// The IMU error estimates a strapdown process compensates the raw increments with.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct CompensationFields {
    /// Total gyro bias [rad/s].
    pub gyro_bias: [f64; 3],
    /// Total accelerometer bias [m/s^2].
    pub accel_bias: [f64; 3],
    /// Gyro scale-factor errors.
    pub gyro_scale: [f64; 3],
    /// Accelerometer scale-factor errors.
    pub accel_scale: [f64; 3],
}
const _: () = assert!(core::mem::size_of::<CompensationFields>() == 96);

/// The strapdown output at one IMU epoch.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.NavigationState.v2")]
pub struct NavigationState {
    /// Header (its `t_ns` is the epoch's time).
    pub header: Header,
    /// Sequence number of the IMU sample that ended this epoch.
    pub imu_seq: u64,
    /// Id of the last filter correction applied before this epoch was integrated.
    pub correction_id: u64,
    /// `NAV_*` flags.
    pub flags: u64,
    /// The state.
    pub nav: NavFields,
    /// The compensated increment that led here (what the filter's error model needs).
    pub dtheta_ib_b: [f64; 3],
    /// Compensated velocity increment [m/s].
    pub dv_ib_b: [f64; 3],
    /// Interval integrated (the whole gap after lost samples) [s].
    pub dt_s: f64,
    /// Compensation in use.
    pub compensation: CompensationFields,
    /// CLOCK_MONOTONIC [ns] at which the strapdown process received the IMU sample of this
    /// epoch (latency measurements).
    pub imu_received_ns: u64,
    /// CLOCK_MONOTONIC [ns] at which the correction `correction_id` was applied.
    pub correction_applied_ns: u64,
    /// CLOCK_MONOTONIC [ns] at which the source published the IMU sample of this epoch (its
    /// [`ImuSample::sent_ns`]).
    pub imu_sent_ns: u64,
    /// CLOCK_MONOTONIC [ns] at which this state was written: `published_ns - imu_sent_ns` is the
    /// pipeline's IMU-to-state latency as the processes themselves measured it.
    pub published_ns: u64,
}
const _: () = assert!(core::mem::size_of::<NavigationState>() == 408);

/// [`NavigationState::flags`]: the IMU stream stalled past its deadline; the state was not
/// advanced and is getting old.
pub const NAV_DEGRADED: u64 = 1;
/// [`NavigationState::flags`]: the epoch was integrated again after a late correction.
pub const NAV_REINTEGRATED: u64 = 2;
/// [`NavigationState::flags`]: the strapdown process waits for its initial state (from the
/// filter); the state fields are not set. Published while waiting, so that a filter process
/// that starts can tell a fresh mission (a waiting strapdown) from a running one (a strapdown
/// that integrates) by the strapdown's state rather than by a timer.
pub const NAV_WAITING: u64 = 4;

/// A filter correction: the corrected navigation state at one IMU epoch and the IMU error
/// estimates from then on. A strapdown process that is already past the epoch goes back to
/// it and integrates the kept samples again.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.FilterCorrection.v1")]
pub struct FilterCorrection {
    /// Header.
    pub header: Header,
    /// Id, increasing by one per correction of one filter run (0 = the initial state).
    pub id: u64,
    /// IMU sequence number of the epoch the state is valid for; [`EPOCH_INITIAL`] for the
    /// initial state before the first sample.
    pub epoch_imu_seq: u64,
    /// `CORRECTION_*` kind.
    pub kind: u64,
    /// Identifies the filter run (changes when the aiding process restarts).
    pub run_id: u64,
    /// The corrected state.
    pub nav: NavFields,
    /// The IMU error estimates.
    pub compensation: CompensationFields,
    /// CLOCK_MONOTONIC [ns] at which the filter received the navigation state of that epoch.
    pub nav_received_ns: u64,
}
const _: () = assert!(core::mem::size_of::<FilterCorrection>() == 336);

/// [`FilterCorrection::epoch_imu_seq`] of the initial state.
pub const EPOCH_INITIAL: u64 = u64::MAX;
/// [`FilterCorrection::kind`]: the initial state of a mission.
pub const CORRECTION_INITIAL: u64 = 0;
/// [`FilterCorrection::kind`]: a measurement update.
pub const CORRECTION_UPDATE: u64 = 1;
/// [`FilterCorrection::kind`]: a restarted filter taking over the strapdown's state.
pub const CORRECTION_RESTART: u64 = 2;
/// [`FilterCorrection::kind`]: the filter's current state sent again because the strapdown's
/// states kept an older correction id (a correction it refused or never got).
pub const CORRECTION_RESYNC: u64 = 3;

/// Filter status, published after every processed epoch and measurement.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.FilterStatus.v2")]
pub struct FilterStatus {
    /// Header.
    pub header: Header,
    /// Last IMU sequence number whose navigation state the filter took (u64::MAX: none).
    pub last_imu_seq: u64,
    /// Measurement messages consumed (used, rejected or refused), all kinds.
    pub measurements_consumed: u64,
    /// Measurements used.
    pub used: u64,
    /// Rejected by the innovation gate.
    pub gated: u64,
    /// Refused before the filter (bad input: not finite, out of order, out of range).
    pub refused: u64,
    /// Navigation-state messages refused (bad values, out of order).
    pub nav_refused: u64,
    /// IMU samples refused by the filter (bad values, out of order).
    pub imu_refused: u64,
    /// Messages lost on the filter's input streams (sequence gaps).
    pub lost: u64,
    /// Corrections sent again because the strapdown kept an older correction id.
    pub resyncs: u64,
    /// Id of the last correction published.
    pub last_correction_id: u64,
    /// Filter run id (as in the corrections).
    pub run_id: u64,
    /// `STATUS_*` flags.
    pub flags: u64,
    /// 1-sigma: north, east, down [m], velocity NED [m/s], roll, pitch, heading [rad].
    pub sigmas: [f64; 9],
}
const _: () = assert!(core::mem::size_of::<FilterStatus>() == 184);

/// One measurement's outcome in the filter: used, rejected by the innovation gate, or refused
/// before it (the live counterpart of a row of `innovations.csv`), published by the aiding
/// process for every measurement it consumes (also those of a replay after a late one).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.FilterInnovation.v1")]
pub struct FilterInnovation {
    /// Header (its `t_ns` is the measurement's time).
    pub header: Header,
    /// Measurement time [s].
    pub t_s: f64,
    /// Sensor index (in the scenario's sensor list).
    pub sensor: u64,
    /// `INNOVATION_*` outcome.
    pub outcome: u64,
    /// Measurement dimension (0 when refused before the filter).
    pub dim: u64,
    /// Normalised innovation squared of the first iteration (NaN when refused).
    pub nis: f64,
    /// The refusal's code (the core's `Refusal` in declaration order, from 1; 0: not refused).
    pub refusal: u64,
    /// Covariance inflation of a gate recovery this update started (0: none).
    pub inflation: f64,
    /// 1: a measurement applied again in the replay after a late one (its first outcome was
    /// published before); 0: the first time.
    pub replayed: u64,
}
const _: () = assert!(core::mem::size_of::<FilterInnovation>() == 80);

/// [`FilterInnovation::outcome`]: used.
pub const INNOVATION_USED: u64 = 0;
/// [`FilterInnovation::outcome`]: rejected by the innovation gate.
pub const INNOVATION_GATED: u64 = 1;
/// [`FilterInnovation::outcome`]: refused before the filter (bad value or bad timing).
pub const INNOVATION_REFUSED: u64 = 2;

/// The filter's acknowledgement of what it consumed: what a lock-step source waits for, and
/// how it learns that the filter is ready. Only the newest matters, so this stream overwrites
/// (it never holds its publisher back, which keeps the lossless streams free of a cycle
/// through the source).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.FilterAck.v1")]
pub struct FilterAck {
    /// Header.
    pub header: Header,
    /// Filter run id (as in the corrections).
    pub run_id: u64,
    /// Last IMU sequence number the filter took (u64::MAX: none).
    pub last_imu_seq: u64,
    /// Measurement messages consumed (used, rejected or refused), all kinds.
    pub measurements_consumed: u64,
    /// `STATUS_*` flags.
    pub flags: u64,
}
const _: () = assert!(core::mem::size_of::<FilterAck>() == 48);

impl From<&FilterStatus> for FilterAck {
    /// The acknowledgement that goes with a status: the same progress, the same header time.
    fn from(s: &FilterStatus) -> Self {
        Self {
            header: s.header,
            run_id: s.run_id,
            last_imu_seq: s.last_imu_seq,
            measurements_consumed: s.measurements_consumed,
            flags: s.flags,
        }
    }
}

/// [`FilterStatus::flags`]: the filter is set up and has published its initial state.
pub const STATUS_READY: u64 = 1;
/// [`FilterStatus::flags`]: the filter restarted mid-mission (inflated covariance).
pub const STATUS_RESTARTED: u64 = 2;
/// [`FilterStatus::flags`]: the mission ended and the filter has processed everything.
pub const STATUS_FINISHED: u64 = 4;

/// The simulator's truth at one IMU epoch.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.Truth.v1")]
pub struct Truth {
    /// Header.
    pub header: Header,
    /// The true state.
    pub nav: NavFields,
    /// True angular rate [rad/s].
    pub omega_ib_b: [f64; 3],
    /// True specific force [m/s^2].
    pub f_ib_b: [f64; 3],
    /// True gyro bias [rad/s].
    pub gyro_bias_b: [f64; 3],
    /// True accelerometer bias [m/s^2].
    pub accel_bias_b: [f64; 3],
}
const _: () = assert!(core::mem::size_of::<Truth>() == 296);

/// Mission control: start, end, shutdown.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("aidnav.MissionControl.v1")]
pub struct MissionControl {
    /// Header.
    pub header: Header,
    /// `MISSION_*` command.
    pub command: u64,
    /// Identifies the simulator process that sent it (the same in its START and END; a
    /// simulator resuming a mission after a restart sends no START and has its own id).
    pub mission_id: u64,
    /// With [`MISSION_END`]: IMU samples published in all.
    pub imu_published: u64,
    /// With [`MISSION_END`]: measurements published in all.
    pub measurements_published: u64,
    /// Nominal IMU rate [Hz].
    pub imu_rate_hz: f64,
}
const _: () = assert!(core::mem::size_of::<MissionControl>() == 56);

/// [`MissionControl::command`]: streaming starts.
pub const MISSION_START: u64 = 1;
/// [`MissionControl::command`]: the last sample was published.
pub const MISSION_END: u64 = 2;
/// [`MissionControl::command`]: every process should stop now.
pub const MISSION_SHUTDOWN: u64 = 3;

/// Quality of service of one stream: what the creator sets and every opener asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Publishers (dead ones count until cleaned up, so there is room for restarts).
    pub max_publishers: usize,
    /// Subscribers.
    pub max_subscribers: usize,
    /// Samples a new subscriber receives from before it connected.
    pub history: usize,
    /// Subscriber buffer (samples).
    pub buffer: usize,
    /// Overflow policy: `true` overwrites the oldest sample of a full buffer (the publisher
    /// never waits; only for streams where just the newest sample matters), `false` leaves
    /// the choice to the publisher's back-pressure strategy: wait until the subscriber has
    /// room (lossless; `--back-pressure`), or drop the sample for that subscriber and count
    /// it (real time, where a sensor cannot wait). Either way a lost sample shows as a
    /// sequence gap.
    pub safe_overflow: bool,
    /// Nodes that may use the service.
    pub max_nodes: usize,
}

mod sealed {
    /// Only the message types of this crate are streams: [`super::as_bytes`] and
    /// [`super::loan_in_place`] rely on their layout (8-byte numeric fields only).
    pub trait Sealed {}
}

/// A message stream: its payload type, service name and QoS. Implemented only by this
/// crate's messages, each `#[repr(C)]` and made only of `u64`, `i64` and `f64` fields and
/// arrays of them (no padding; every bit pattern, all zeros included, is a valid value).
pub trait Stream:
    sealed::Sealed + ZeroCopySend + Copy + Default + core::fmt::Debug + 'static
{
    /// Service name, below the run's prefix (`<prefix>/<SERVICE>`).
    const SERVICE: &'static str;
    /// The one QoS of this stream.
    const QOS: Qos;
    /// The header.
    fn header(&self) -> &Header;
    /// The header, mutable.
    fn header_mut(&mut self) -> &mut Header;
}

/// A fast stream at IMU rate: ten seconds of buffer at 100 Hz, no overwrite (the publisher
/// waits or counts a drop, see [`Qos::safe_overflow`]), and history so that a restarted
/// consumer can go back to an earlier epoch.
const FAST: Qos = Qos {
    max_publishers: 4,
    max_subscribers: 8,
    history: 512,
    buffer: 1024,
    safe_overflow: false,
    max_nodes: 16,
};

/// A sparse stream (measurements, truth): history as deep as the buffer, so that a
/// subscriber whose connection is only set up at its first receive after the publisher
/// appeared still gets the first samples (a restarted consumer refuses what is older than its
/// start).
const SPARSE: Qos = Qos {
    history: 512,
    buffer: 512,
    ..FAST
};

/// A "latest value" stream: a late subscriber gets the newest sample; lossless like the others.
const LATEST: Qos = Qos {
    history: 1,
    buffer: 512,
    ..FAST
};

/// An overwriting "latest value" stream: only the newest sample matters to its readers.
const OVERWRITE: Qos = Qos {
    history: 1,
    buffer: 4,
    safe_overflow: true,
    ..FAST
};

macro_rules! stream {
    ($t:ty, $name:literal, $qos:expr) => {
        impl sealed::Sealed for $t {}
        impl Stream for $t {
            const SERVICE: &'static str = $name;
            const QOS: Qos = $qos;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
}

stream!(ImuSample, "imu", FAST);
stream!(PositionFix, "aiding/position", SPARSE);
stream!(ScalarMeasurement, "aiding/scalar", SPARSE);
stream!(VectorMeasurement, "aiding/vector", SPARSE);
stream!(NavigationState, "nav/state", LATEST);
stream!(FilterCorrection, "filter/correction", LATEST);
stream!(FilterStatus, "filter/status", LATEST);
stream!(FilterAck, "filter/ack", OVERWRITE);
stream!(FilterInnovation, "filter/innovation", SPARSE);
stream!(Truth, "truth", SPARSE);
stream!(
    MissionControl,
    "mission/control",
    Qos {
        history: 4,
        buffer: 64,
        ..FAST
    }
);

/// The bytes of a message, as archived on the `/live/...` topics.
#[allow(unsafe_code)]
pub fn as_bytes<T: Stream>(msg: &T) -> &[u8] {
    // SAFETY: every stream type is `#[repr(C)]` and made only of 8-byte fields (u64, i64,
    // f64 and arrays of them), so it has no padding and every byte is initialised; the slice
    // borrows `msg` and has its exact size.
    unsafe {
        core::slice::from_raw_parts((msg as *const T).cast::<u8>(), core::mem::size_of::<T>())
    }
}

/// Loan a sample of `publisher`, zero it in place and let `write` fill in the message where
/// the subscribers will read it (no copy of the message); the sample is then ready to send.
#[allow(unsafe_code)]
pub fn loan_in_place<T: Stream>(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    write: impl FnOnce(&mut T),
) -> Result<iceoryx2::sample_mut::SampleMut<ipc::Service, T, ()>, iceoryx2::port::LoanError> {
    let mut sample = publisher.loan_uninit()?;
    let slot = sample.payload_mut();
    // SAFETY: `T` is one of this crate's messages (the trait is sealed): `#[repr(C)]` and
    // made only of u64, i64 and f64 fields, for which the all-zero bit pattern is a valid
    // value, so after zeroing every byte the slot holds an initialised `T`.
    let msg = unsafe {
        core::ptr::write_bytes(slot.as_mut_ptr(), 0, 1);
        slot.assume_init_mut()
    };
    write(msg);
    // SAFETY: the payload was initialised above.
    Ok(unsafe { sample.assume_init() })
}

/// The explicit type name of a stream's message (what iceoryx2 compares across processes).
#[allow(unsafe_code)]
pub fn type_name<T: Stream>() -> &'static str {
    // SAFETY: `type_name` is unsafe to implement (a wrong name would let processes map
    // different types); calling it only reads the name the derive wrote.
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// A process's wake-up event service: whoever publishes something a process waits for
/// notifies that process's event (one listener per process, so that its WaitSet has one
/// attachment).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// The simulator (waits for the filter status in lock-step).
    Simulator,
    /// The strapdown process (IMU samples, corrections).
    Strapdown,
    /// The aiding process (navigation states, measurements).
    Aiding,
    /// The archiver (everything).
    Smoother,
}

impl Wake {
    /// Event service name below the prefix.
    pub fn service(self) -> &'static str {
        match self {
            Wake::Simulator => "wake/simulator",
            Wake::Strapdown => "wake/strapdown",
            Wake::Aiding => "wake/aiding",
            Wake::Smoother => "wake/smoother",
        }
    }
}

/// Failure to open a service.
#[derive(Debug)]
pub struct OpenError(pub String);

impl core::fmt::Display for OpenError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for OpenError {}

/// Full service name of `service` in the run named `run`.
pub fn service_name(run: &str, service: &str) -> Result<iceoryx2::prelude::ServiceName, OpenError> {
    let name = format!("aidnav/{run}/{service}");
    name.as_str()
        .try_into()
        .map_err(|e| OpenError(format!("service name {name}: {e:?}")))
}

/// Open (or create) the stream `T` of run `run` with its QoS.
pub fn open<T: Stream>(
    node: &Node<ipc::Service>,
    run: &str,
) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, OpenError> {
    let q = T::QOS;
    node.service_builder(&service_name(run, T::SERVICE)?)
        .publish_subscribe::<T>()
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .enable_safe_overflow(q.safe_overflow)
        .max_nodes(q.max_nodes)
        .open_or_create()
        .map_err(|e| OpenError(format!("opening {}: {e:?}", T::SERVICE)))
}

/// Open (or create) the wake-up event of `who` in run `run`.
pub fn open_wake(
    node: &Node<ipc::Service>,
    run: &str,
    who: Wake,
) -> Result<event::PortFactory<ipc::Service>, OpenError> {
    node.service_builder(&service_name(run, who.service())?)
        .event()
        .max_notifiers(16)
        .max_listeners(4)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| OpenError(format!("opening {}: {e:?}", who.service())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_counted() {
        let h = |seq| Header { seq, t_ns: 0 };
        assert_eq!(h(4).gap_to(&h(5)), Some(0));
        assert_eq!(h(4).gap_to(&h(9)), Some(4));
        assert_eq!(h(4).gap_to(&h(4)), None);
        assert_eq!(h(4).gap_to(&h(2)), None);
    }

    #[test]
    fn type_names_are_explicit_and_versioned() {
        let names = [
            type_name::<ImuSample>(),
            type_name::<PositionFix>(),
            type_name::<ScalarMeasurement>(),
            type_name::<VectorMeasurement>(),
            type_name::<NavigationState>(),
            type_name::<FilterCorrection>(),
            type_name::<FilterStatus>(),
            type_name::<Truth>(),
            type_name::<MissionControl>(),
            type_name::<FilterAck>(),
            type_name::<FilterInnovation>(),
        ];
        for n in names {
            assert!(n.starts_with("aidnav.") && n.contains(".v"), "{n}");
        }
    }

    #[test]
    fn streams_open_with_matching_qos_in_one_process() {
        let node = iceoryx2::prelude::NodeBuilder::new()
            .create::<ipc::Service>()
            .unwrap();
        let run = format!("ipc-test-{}", std::process::id());
        let a = open::<ImuSample>(&node, &run).unwrap();
        let b = open::<ImuSample>(&node, &run).unwrap();
        let publisher = a.publisher_builder().create().unwrap();
        let subscriber = b.subscriber_builder().create().unwrap();
        let mut s = ImuSample::default();
        s.header.seq = 7;
        s.dt_s = 0.01;
        publisher.send_copy(s).unwrap();
        let got = subscriber.receive().unwrap().unwrap();
        assert_eq!(*got, s);
    }

    #[test]
    fn a_message_written_in_place_arrives_whole_and_zeroed_elsewhere() {
        let node = iceoryx2::prelude::NodeBuilder::new()
            .create::<ipc::Service>()
            .unwrap();
        let run = format!("ipc-test-inplace-{}", std::process::id());
        let f = open::<NavigationState>(&node, &run).unwrap();
        let publisher = f.publisher_builder().create().unwrap();
        let subscriber = f.subscriber_builder().create().unwrap();
        // Dirty the shared memory first: a later in-place message must not show these bytes.
        let dirty = NavigationState {
            imu_seq: 99,
            flags: 7,
            dt_s: 1.5,
            nav: NavFields {
                h_m: -3.0,
                ..Default::default()
            },
            ..Default::default()
        };
        for _ in 0..4 {
            publisher.send_copy(dirty).unwrap();
            drop(subscriber.receive().unwrap().unwrap());
        }
        let sample = loan_in_place(&publisher, |m| {
            m.imu_seq = 5;
            m.nav.c_lb[8] = 1.0;
        })
        .unwrap();
        sample.send().unwrap();
        let got = subscriber.receive().unwrap().unwrap();
        let want = NavigationState {
            imu_seq: 5,
            nav: NavFields {
                c_lb: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            },
            ..Default::default()
        };
        assert_eq!(*got, want);
    }
}
