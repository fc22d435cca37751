//! The live streams as CDR messages with `ros2msg` schemas: what the archive stores on its
//! `/live/...` topics and what the Foxglove live view serves, one encoding for both (a user
//! opens the archive and the live view with the same panels).
//!
//! Every field of the shared-memory message is kept, and the navigation state gets the
//! readable ones beside its matrices (latitude, longitude, north-east-down velocity, roll,
//! pitch, heading), computed from them; where the state cannot be read (a waiting strapdown's
//! empty state), those are NaN.

use aidnav_core::dataset::cdr::{CdrError, CdrReader, CdrWriter};
use aidnav_ipc as m;

use crate::convert;

/// Schema name and `ros2msg` text of each live message.
pub mod schema {
    /// The strapdown's navigation state.
    pub const NAV_STATE: (&str, &str) = (
        "aidnav_msgs/msg/NavigationState",
        "# Mission time [s] and the stream's sequence number\nfloat64 t\nuint64 seq\n\
# IMU sample that ended the epoch; last correction applied; NAV_* flags (1 degraded, 2 reintegrated, 4 waiting)\n\
uint64 imu_seq\nuint64 correction_id\nuint64 flags\n\
# Readable state (NaN when the state is not set)\n\
float64 latitude_deg\nfloat64 longitude_deg\nfloat64 height_m\nfloat64[3] v_eb_n_mps\n\
float64 roll_deg\nfloat64 pitch_deg\nfloat64 heading_deg\n\
# The state as integrated: c_el and c_lb row-major, velocity in L [m/s]\n\
float64[9] c_el\nfloat64[9] c_lb\nfloat64[3] v_eb_l\n\
# Compensated increments of the epoch [rad], [m/s], interval [s]\n\
float64[3] dtheta_ib_b\nfloat64[3] dv_ib_b\nfloat64 dt\n\
# Compensation in use: biases [rad/s], [m/s^2], scale-factor errors\n\
float64[3] gyro_bias\nfloat64[3] accel_bias\nfloat64[3] gyro_scale\nfloat64[3] accel_scale\n\
# CLOCK_MONOTONIC stamps [ns]: IMU received, correction applied, IMU sent, state published\n\
uint64 imu_received_ns\nuint64 correction_applied_ns\nuint64 imu_sent_ns\nuint64 published_ns\n",
    );
    /// The filter's status.
    pub const FILTER_STATUS: (&str, &str) = (
        "aidnav_msgs/msg/FilterStatus",
        "float64 t\nuint64 seq\nuint64 last_imu_seq\nuint64 measurements_consumed\nuint64 used\n\
uint64 gated\nuint64 refused\nuint64 nav_refused\nuint64 imu_refused\nuint64 lost\nuint64 resyncs\n\
uint64 last_correction_id\nuint64 run_id\n# STATUS_* flags (1 ready, 2 restarted, 4 finished)\nuint64 flags\n\
# 1-sigma: north, east, down [m], velocity north, east, down [m/s], roll, pitch, heading [deg]\n\
float64[9] sigmas\n",
    );
    /// One measurement's outcome in the filter.
    pub const INNOVATION: (&str, &str) = (
        "aidnav_msgs/msg/FilterInnovation",
        "float64 t\nuint64 seq\nuint64 sensor\n# 0 used, 1 rejected by the gate, 2 refused before the filter\n\
uint64 outcome\nuint64 dim\n# Normalised innovation squared (NaN when refused)\nfloat64 nis\n\
# Refusal code (0: not refused)\nuint64 refusal\n# Gate-recovery inflation started here (0: none)\nfloat64 inflation\n\
# 1: applied again in the replay after a late measurement (published before), 0: first time\nuint64 replayed\n",
    );
}

/// The readable part of a navigation state: latitude, longitude [deg], height [m], velocity
/// north-east-down [m/s], roll, pitch, heading [deg]; NaN where the state cannot be read (the
/// height is the message's own, always).
pub fn readable(f: &m::NavFields) -> [f64; 9] {
    match convert::nav_state(f) {
        Ok(s) => {
            let (lat, lon) = s.position().lat_lon();
            let v = s.v_eb_n().into_vector();
            let e = s.euler_nb();
            [
                lat.to_degrees(),
                lon.to_degrees(),
                f.h_m,
                v.x,
                v.y,
                v.z,
                e.roll.to_degrees(),
                e.pitch.to_degrees(),
                e.yaw.to_degrees(),
            ]
        }
        Err(_) => {
            let mut r = [f64::NAN; 9];
            r[2] = f.h_m;
            r
        }
    }
}

/// CDR of a navigation state ([`schema::NAV_STATE`]).
pub fn encode_nav(n: &m::NavigationState) -> Vec<u8> {
    encode_nav_with(n, &readable(&n.nav))
}

/// [`encode_nav`] with the state's [`readable`] fields already computed (a caller that needs
/// them too computes them once).
pub fn encode_nav_with(n: &m::NavigationState, r: &[f64; 9]) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.f64(n.nav.t_s)
        .u64(n.header.seq)
        .u64(n.imu_seq)
        .u64(n.correction_id)
        .u64(n.flags)
        .f64s(&r[..3])
        .f64s(&r[3..6])
        .f64s(&r[6..])
        .f64s(&n.nav.c_el)
        .f64s(&n.nav.c_lb)
        .f64s(&n.nav.v_eb_l)
        .f64s(&n.dtheta_ib_b)
        .f64s(&n.dv_ib_b)
        .f64(n.dt_s)
        .f64s(&n.compensation.gyro_bias)
        .f64s(&n.compensation.accel_bias)
        .f64s(&n.compensation.gyro_scale)
        .f64s(&n.compensation.accel_scale)
        .u64(n.imu_received_ns)
        .u64(n.correction_applied_ns)
        .u64(n.imu_sent_ns)
        .u64(n.published_ns);
    w.finish()
}

/// A decoded [`schema::NAV_STATE`] message (what a viewer reads; the test's decoder).
#[derive(Clone, Debug, PartialEq)]
pub struct NavView {
    /// Mission time [s].
    pub t: f64,
    /// The stream's sequence number.
    pub seq: u64,
    /// The IMU sample that ended the epoch.
    pub imu_seq: u64,
    /// Last correction applied.
    pub correction_id: u64,
    /// `NAV_*` flags.
    pub flags: u64,
    /// Latitude, longitude [deg], height [m], v north, east, down [m/s], roll, pitch,
    /// heading [deg].
    pub readable: [f64; 9],
    /// The whole shared-memory message, rebuilt.
    pub msg: m::NavigationState,
}

/// Decode a [`schema::NAV_STATE`] message (every byte: a trailing one is an error).
pub fn decode_nav(data: &[u8]) -> Result<NavView, CdrError> {
    let mut r = CdrReader::new(data)?;
    let mut n = m::NavigationState::default();
    n.nav.t_s = r.f64()?;
    n.header.seq = r.u64()?;
    n.header.t_ns = m::t_ns(n.nav.t_s);
    n.imu_seq = r.u64()?;
    n.correction_id = r.u64()?;
    n.flags = r.u64()?;
    let readable = r.f64s::<9>()?;
    n.nav.c_el = r.f64s()?;
    n.nav.c_lb = r.f64s()?;
    n.nav.v_eb_l = r.f64s()?;
    n.dtheta_ib_b = r.f64s()?;
    n.dv_ib_b = r.f64s()?;
    n.dt_s = r.f64()?;
    n.compensation.gyro_bias = r.f64s()?;
    n.compensation.accel_bias = r.f64s()?;
    n.compensation.gyro_scale = r.f64s()?;
    n.compensation.accel_scale = r.f64s()?;
    n.imu_received_ns = r.u64()?;
    n.correction_applied_ns = r.u64()?;
    n.imu_sent_ns = r.u64()?;
    n.published_ns = r.u64()?;
    r.end()?;
    // The height is the message's own (see `readable`).
    n.nav.h_m = readable[2];
    Ok(NavView {
        t: n.nav.t_s,
        seq: n.header.seq,
        imu_seq: n.imu_seq,
        correction_id: n.correction_id,
        flags: n.flags,
        readable,
        msg: n,
    })
}

/// CDR of a filter status ([`schema::FILTER_STATUS`]); sigmas of the attitude in degrees.
pub fn encode_status(s: &m::FilterStatus) -> Vec<u8> {
    let mut sig = s.sigmas;
    for a in &mut sig[6..] {
        *a = a.to_degrees();
    }
    let mut w = CdrWriter::new();
    w.f64(s.header.t_ns as f64 * 1e-9)
        .u64(s.header.seq)
        .u64(s.last_imu_seq)
        .u64(s.measurements_consumed)
        .u64(s.used)
        .u64(s.gated)
        .u64(s.refused)
        .u64(s.nav_refused)
        .u64(s.imu_refused)
        .u64(s.lost)
        .u64(s.resyncs)
        .u64(s.last_correction_id)
        .u64(s.run_id)
        .u64(s.flags)
        .f64s(&sig);
    w.finish()
}

/// Decode a [`schema::FILTER_STATUS`] message: the sequence number, the counters from
/// `last_imu_seq` to `flags` in schema order, and the sigmas (attitude in degrees).
pub fn decode_status(data: &[u8]) -> Result<(f64, u64, [u64; 12], [f64; 9]), CdrError> {
    let mut r = CdrReader::new(data)?;
    let t = r.f64()?;
    let seq = r.u64()?;
    let mut c = [0u64; 12];
    for x in &mut c {
        *x = r.u64()?;
    }
    let sig = r.f64s::<9>()?;
    r.end()?;
    Ok((t, seq, c, sig))
}

/// CDR of a measurement's outcome ([`schema::INNOVATION`]).
pub fn encode_innovation(i: &m::FilterInnovation) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.f64(i.t_s)
        .u64(i.header.seq)
        .u64(i.sensor)
        .u64(i.outcome)
        .u64(i.dim)
        .f64(i.nis)
        .u64(i.refusal)
        .f64(i.inflation)
        .u64(i.replayed);
    w.finish()
}

/// Decode a [`schema::INNOVATION`] message.
pub fn decode_innovation(data: &[u8]) -> Result<m::FilterInnovation, CdrError> {
    let mut r = CdrReader::new(data)?;
    let mut i = m::FilterInnovation {
        t_s: r.f64()?,
        ..Default::default()
    };
    i.header.seq = r.u64()?;
    i.header.t_ns = m::t_ns(i.t_s);
    i.sensor = r.u64()?;
    i.outcome = r.u64()?;
    i.dim = r.u64()?;
    i.nis = r.f64()?;
    i.refusal = r.u64()?;
    i.inflation = r.f64()?;
    i.replayed = r.u64()?;
    r.end()?;
    Ok(i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use aidnav_core::frames::Vec3;
    use aidnav_core::nvector::Position;
    use aidnav_core::rotation::Euler;
    use aidnav_core::strapdown::NavState;

    /// A state across the date line, heading 200 deg: the readable fields are the state's own,
    /// and every field of the shared-memory message comes back.
    #[test]
    fn a_navigation_state_round_trips_with_its_readable_fields() {
        let s = NavState::new(
            12.5,
            Position::from_lat_lon((-33.0f64).to_radians(), 179.999f64.to_radians(), -42.0)
                .unwrap(),
            Vec3::new(1.5, -0.5, 0.25),
            Euler {
                roll: 0.1,
                pitch: -0.05,
                yaw: 200f64.to_radians(),
            },
            0.3,
        );
        let mut n = m::NavigationState {
            imu_seq: 1250,
            correction_id: 17,
            flags: m::NAV_REINTEGRATED,
            nav: convert::nav_fields(&s),
            dtheta_ib_b: [1e-4, -2e-4, 3e-4],
            dv_ib_b: [0.01, 0.02, -0.098],
            dt_s: 0.01,
            imu_received_ns: 11,
            correction_applied_ns: 12,
            imu_sent_ns: 13,
            published_ns: 14,
            ..Default::default()
        };
        n.header.seq = 1249;
        n.header.t_ns = m::t_ns(12.5);
        n.compensation.gyro_bias = [1e-6, 2e-6, 3e-6];
        n.compensation.accel_scale = [1e-4, 0.0, -1e-4];
        let v = decode_nav(&encode_nav(&n)).unwrap();
        assert_eq!(v.msg, n);
        assert_eq!((v.seq, v.imu_seq, v.correction_id), (1249, 1250, 17));
        let r = v.readable;
        assert!(
            (r[0] + 33.0).abs() < 1e-9 && (r[1] - 179.999).abs() < 1e-9,
            "{r:?}"
        );
        assert!((r[2] + 42.0).abs() < 1e-9);
        assert!((r[3] - 1.5).abs() < 1e-9 && (r[4] + 0.5).abs() < 1e-9);
        assert!((r[5] - 0.25).abs() < 1e-9);
        assert!((r[6] - 0.1f64.to_degrees()).abs() < 1e-9);
        assert!((r[7] + 0.05f64.to_degrees()).abs() < 1e-9);
        // Heading 200 deg comes back as -160 deg (the same direction).
        assert!(
            ((r[8] + 160.0 + 180.0).rem_euclid(360.0) - 180.0).abs() < 1e-9,
            "{r:?}"
        );
        // A waiting strapdown's empty state: readable fields NaN but the height, the message
        // as sent.
        let w = m::NavigationState {
            flags: m::NAV_WAITING,
            ..Default::default()
        };
        let v = decode_nav(&encode_nav(&w)).unwrap();
        assert!(
            v.readable
                .iter()
                .enumerate()
                .all(|(k, x)| (k == 2) != x.is_nan())
        );
        assert_eq!(v.msg, w);
        // One byte more or less is refused.
        let mut b = encode_nav(&n);
        b.push(0);
        assert!(decode_nav(&b).is_err());
        b.truncate(b.len() - 2);
        assert!(decode_nav(&b).is_err());
    }

    #[test]
    fn status_and_innovation_round_trip() {
        let mut s = m::FilterStatus {
            last_imu_seq: 5,
            measurements_consumed: 6,
            used: 7,
            gated: 8,
            refused: 9,
            nav_refused: 10,
            imu_refused: 11,
            lost: 12,
            resyncs: 13,
            last_correction_id: 14,
            run_id: 15,
            flags: m::STATUS_FINISHED,
            sigmas: [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03],
            ..Default::default()
        };
        s.header.seq = 4;
        s.header.t_ns = 2_500_000_000;
        let (t, seq, c, sig) = decode_status(&encode_status(&s)).unwrap();
        assert_eq!((t, seq), (2.5, 4));
        assert_eq!(
            c,
            [5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, m::STATUS_FINISHED]
        );
        assert_eq!(sig[..6], s.sigmas[..6]);
        assert!((sig[8] - 0.03f64.to_degrees()).abs() < 1e-12);
        let mut i = m::FilterInnovation {
            t_s: 3.25,
            sensor: 2,
            outcome: m::INNOVATION_GATED,
            dim: 3,
            nis: 41.5,
            refusal: 0,
            inflation: 2.0,
            replayed: 1,
            ..Default::default()
        };
        i.header.seq = 99;
        i.header.t_ns = m::t_ns(3.25);
        assert_eq!(decode_innovation(&encode_innovation(&i)).unwrap(), i);
    }
}
