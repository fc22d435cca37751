//! Little-endian CDR (the ROS 2 wire format, XCDR1) for aidnav's fixed messages, and their
//! `ros2msg` schemas, so that Foxglove and the MCAP tools of other languages decode the files.

use nalgebra::{Matrix3, Vector3};

use crate::dataset::records::{ImuSample, MeasValue, SensorKind, TruthRecord};
use crate::frames::{Rot, Vec3};
use crate::strapdown::ImuIncrement;

/// Schema name and `ros2msg` text of each message.
pub mod schema {
    /// IMU increments.
    pub const IMU: (&str, &str) = (
        "aidnav_msgs/msg/ImuIncrement",
        "# End time of the interval [s]\nfloat64 t\n# Angle increment of B relative to I, in B [rad]\nfloat64[3] dtheta_ib_b\n# Velocity increment (integrated specific force), in B [m/s]\nfloat64[3] dv_ib_b\n# Interval length [s]\nfloat64 dt\n",
    );
    /// Truth.
    pub const TRUTH: (&str, &str) = (
        "aidnav_msgs/msg/Truth",
        "float64 t\n# c_el, row-major (k_e = c_el k_l)\nfloat64[9] c_el\n# Height above WGS-84 [m]\nfloat64 h\n# c_lb, row-major\nfloat64[9] c_lb\n# Velocity relative to E, in L [m/s]\nfloat64[3] v_eb_l\n# Angular rate relative to I, in B [rad/s]\nfloat64[3] omega_ib_b\n# Specific force, in B [m/s^2]\nfloat64[3] f_ib_b\n# True IMU biases: gyro [rad/s], accelerometer [m/s^2]\nfloat64[3] gyro_bias_b\nfloat64[3] accel_bias_b\n",
    );
    /// Dataset header: a TOML document describing the sensors.
    pub const HEADER: (&str, &str) = (
        "aidnav_msgs/msg/DatasetHeader",
        "# TOML: version, imu_rate_hz, [[sensor]] tables, optional scenario text\nstring toml\n",
    );
    /// Position fix.
    pub const POSITION: (&str, &str) = (
        "aidnav_msgs/msg/PositionFix",
        "float64 t\n# n-vector of the sensor, ECEF axes\nfloat64[3] n_e\n# Height above WGS-84 [m] (valid when has_height)\nfloat64 h\n# Sigma of north and of east [m]\nfloat64 sigma_horizontal_m\n# Sigma of the height [m]\nfloat64 sigma_height_m\nbool has_height\n",
    );
    /// Depth.
    pub const DEPTH: (&str, &str) = (
        "aidnav_msgs/msg/Depth",
        "float64 t\nfloat64 depth_m\nfloat64 sigma_m\n",
    );
    /// Height.
    pub const HEIGHT: (&str, &str) = (
        "aidnav_msgs/msg/Height",
        "float64 t\nfloat64 h_m\nfloat64 sigma_m\n",
    );
    /// DVL velocity.
    pub const DVL: (&str, &str) = (
        "aidnav_msgs/msg/DvlVelocity",
        "float64 t\n# Velocity of the sensor over ground, in B [m/s]\nfloat64[3] v_b\nfloat64 sigma_mps\n",
    );
    /// Heading.
    pub const HEADING: (&str, &str) = (
        "aidnav_msgs/msg/Heading",
        "float64 t\n# Heading relative to north [rad]\nfloat64 heading_rad\nfloat64 sigma_rad\n",
    );
    /// ZUPT.
    pub const ZUPT: (&str, &str) = ("aidnav_msgs/msg/Zupt", "float64 t\nfloat64 sigma_mps\n");
    /// Range.
    pub const RANGE: (&str, &str) = (
        "aidnav_msgs/msg/Range",
        "float64 t\nfloat64 range_m\nfloat64 sigma_m\n",
    );

    /// Velocity (GNSS).
    pub const VELOCITY: (&str, &str) = (
        "aidnav_msgs/msg/Velocity",
        "float64 t\n# Velocity of the sensor relative to E, north east down [m/s]\nfloat64[3] v_n\nfloat64 sigma_horizontal_mps\nfloat64 sigma_vertical_mps\n",
    );
    /// Non-holonomic constraint.
    pub const NHC: (&str, &str) = (
        "aidnav_msgs/msg/NonHolonomic",
        "float64 t\n# Sideways and vertical velocity of the point in the vehicle's axes [m/s] (0: the constraint)\nfloat64 lateral_mps\nfloat64 vertical_mps\nfloat64 sigma_mps\n",
    );
    /// Odometer.
    pub const ODOMETER: (&str, &str) = (
        "aidnav_msgs/msg/Odometer",
        "float64 t\n# Forward speed of the point in the vehicle's axes [m/s]\nfloat64 speed_mps\nfloat64 sigma_mps\n",
    );
    /// Zero angular rate.
    pub const ZARU: (&str, &str) = (
        "aidnav_msgs/msg/ZeroAngularRate",
        "float64 t\n# Angular rate relative to E, in B [rad/s] (0: at rest)\nfloat64[3] omega_eb_b\nfloat64 sigma_rad_s\n",
    );

    /// Schema of a sensor kind's measurements.
    pub fn of(kind: crate::dataset::records::SensorKind) -> (&'static str, &'static str) {
        use crate::dataset::records::SensorKind as K;
        match kind {
            K::Position => POSITION,
            K::Depth => DEPTH,
            K::Height => HEIGHT,
            K::Dvl => DVL,
            K::Heading => HEADING,
            K::Zupt => ZUPT,
            K::Range => RANGE,
            K::Velocity => VELOCITY,
            K::Nhc => NHC,
            K::Odometer => ODOMETER,
            K::Zaru => ZARU,
        }
    }
}

/// A CDR decoding error.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CdrError {
    /// The message ended early.
    #[error("CDR message too short: needed {needed} bytes at offset {at}, have {len}")]
    TooShort {
        /// Offset.
        at: usize,
        /// Bytes needed.
        needed: usize,
        /// Length.
        len: usize,
    },
    /// Not little-endian CDR.
    #[error("unsupported CDR encapsulation {0:02x?}")]
    Encapsulation([u8; 4]),
    /// A string is not UTF-8 or not terminated.
    #[error("bad CDR string")]
    BadString,
    /// Bytes after the message's last field.
    #[error("{extra} bytes after the message's last field")]
    Trailing {
        /// How many.
        extra: usize,
    },
}

const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Writes one CDR message.
#[derive(Debug)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// An empty message (with the encapsulation header).
    pub fn new() -> Self {
        Self {
            buf: HEADER_LE.to_vec(),
        }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    /// float64.
    pub fn f64(&mut self, x: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&x.to_le_bytes());
        self
    }
    /// uint64.
    pub fn u64(&mut self, x: u64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&x.to_le_bytes());
        self
    }
    /// float64[N].
    pub fn f64s(&mut self, xs: &[f64]) -> &mut Self {
        for &x in xs {
            self.f64(x);
        }
        self
    }
    /// bool.
    pub fn bool(&mut self, b: bool) -> &mut Self {
        self.buf.push(u8::from(b));
        self
    }
    /// string (uint32 length including the NUL, bytes, NUL).
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.align(4);
        self.buf
            .extend_from_slice(&((s.len() + 1) as u32).to_le_bytes());
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }
    /// The encoded bytes.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one CDR message.
#[derive(Debug)]
pub struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Start reading; checks the encapsulation header.
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        if data.len() < 4 {
            return Err(CdrError::TooShort {
                at: 0,
                needed: 4,
                len: data.len(),
            });
        }
        let h = [data[0], data[1], data[2], data[3]];
        if h != HEADER_LE {
            return Err(CdrError::Encapsulation(h));
        }
        Ok(Self { data, pos: 4 })
    }
    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], CdrError> {
        while !(self.pos - 4).is_multiple_of(align) {
            self.pos += 1;
        }
        if self.pos + n > self.data.len() {
            return Err(CdrError::TooShort {
                at: self.pos,
                needed: n,
                len: self.data.len(),
            });
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    /// float64.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        let b = self.take(8, 8)?;
        Ok(f64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    /// uint64.
    pub fn u64(&mut self) -> Result<u64, CdrError> {
        let b = self.take(8, 8)?;
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    /// float64[N].
    pub fn f64s<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = self.f64()?;
        }
        Ok(out)
    }
    /// bool.
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        Ok(self.take(1, 1)?[0] != 0)
    }
    /// The end of the message: no bytes may follow the last field.
    pub fn end(&self) -> Result<(), CdrError> {
        match self.data.len() - self.pos {
            0 => Ok(()),
            extra => Err(CdrError::Trailing { extra }),
        }
    }
    /// string.
    pub fn string(&mut self) -> Result<String, CdrError> {
        let n = u32::from_le_bytes(self.take(4, 4)?.try_into().expect("4 bytes")) as usize;
        if n == 0 {
            return Err(CdrError::BadString);
        }
        let b = self.take(n, 1)?;
        if b[n - 1] != 0 {
            return Err(CdrError::BadString);
        }
        String::from_utf8(b[..n - 1].to_vec()).map_err(|_| CdrError::BadString)
    }
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

fn from_row_major(a: [f64; 9]) -> Matrix3<f64> {
    Matrix3::new(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8])
}

/// Encode an IMU sample.
pub fn encode_imu(s: &ImuSample) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.f64(s.t)
        .f64s(s.inc.dtheta_ib_b.vector().as_slice())
        .f64s(s.inc.dv_ib_b.vector().as_slice())
        .f64(s.inc.dt);
    w.finish()
}

/// Decode an IMU sample.
pub fn decode_imu(data: &[u8]) -> Result<ImuSample, CdrError> {
    let mut r = CdrReader::new(data)?;
    let t = r.f64()?;
    let dth = r.f64s::<3>()?;
    let dv = r.f64s::<3>()?;
    let dt = r.f64()?;
    r.end()?;
    Ok(ImuSample {
        t,
        inc: ImuIncrement {
            dtheta_ib_b: Vec3::from_vector(Vector3::from(dth)),
            dv_ib_b: Vec3::from_vector(Vector3::from(dv)),
            dt,
        },
    })
}

/// Encode a truth record.
pub fn encode_truth(s: &TruthRecord) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.f64(s.t)
        .f64s(&row_major(s.c_el.matrix()))
        .f64(s.h)
        .f64s(&row_major(s.c_lb.matrix()))
        .f64s(s.v_eb_l.vector().as_slice())
        .f64s(s.omega_ib_b.vector().as_slice())
        .f64s(s.f_ib_b.vector().as_slice())
        .f64s(s.gyro_bias_b.as_slice())
        .f64s(s.accel_bias_b.as_slice());
    w.finish()
}

/// Decode a truth record.
pub fn decode_truth(data: &[u8]) -> Result<TruthRecord, CdrError> {
    let mut r = CdrReader::new(data)?;
    let t = TruthRecord {
        t: r.f64()?,
        c_el: Rot::from_matrix_unchecked(from_row_major(r.f64s()?)),
        h: r.f64()?,
        c_lb: Rot::from_matrix_unchecked(from_row_major(r.f64s()?)),
        v_eb_l: Vec3::from_vector(Vector3::from(r.f64s::<3>()?)),
        omega_ib_b: Vec3::from_vector(Vector3::from(r.f64s::<3>()?)),
        f_ib_b: Vec3::from_vector(Vector3::from(r.f64s::<3>()?)),
        gyro_bias_b: Vector3::from(r.f64s::<3>()?),
        accel_bias_b: Vector3::from(r.f64s::<3>()?),
    };
    r.end()?;
    Ok(t)
}

/// Encode a measurement (its time and value).
pub fn encode_measurement(t: f64, v: &MeasValue) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.f64(t);
    match v {
        MeasValue::Position {
            n_e,
            h,
            sigma_horizontal_m,
            sigma_height_m,
        } => {
            w.f64s(n_e.as_slice())
                .f64(*h)
                .f64(*sigma_horizontal_m)
                .f64(sigma_height_m.unwrap_or(0.0))
                .bool(sigma_height_m.is_some());
        }
        MeasValue::Depth { depth_m, sigma_m } => {
            w.f64(*depth_m).f64(*sigma_m);
        }
        MeasValue::Height { h_m, sigma_m } => {
            w.f64(*h_m).f64(*sigma_m);
        }
        MeasValue::Dvl { v_b, sigma_mps } => {
            w.f64s(v_b.as_slice()).f64(*sigma_mps);
        }
        MeasValue::Heading {
            heading_rad,
            sigma_rad,
        } => {
            w.f64(*heading_rad).f64(*sigma_rad);
        }
        MeasValue::Zupt { sigma_mps } => {
            w.f64(*sigma_mps);
        }
        MeasValue::Range { range_m, sigma_m } => {
            w.f64(*range_m).f64(*sigma_m);
        }
        MeasValue::Velocity {
            v_n,
            sigma_horizontal_mps,
            sigma_vertical_mps,
        } => {
            w.f64s(v_n.as_slice())
                .f64(*sigma_horizontal_mps)
                .f64(*sigma_vertical_mps);
        }
        MeasValue::Nhc {
            lateral_mps,
            vertical_mps,
            sigma_mps,
        } => {
            w.f64(*lateral_mps).f64(*vertical_mps).f64(*sigma_mps);
        }
        MeasValue::Odometer {
            speed_mps,
            sigma_mps,
        } => {
            w.f64(*speed_mps).f64(*sigma_mps);
        }
        MeasValue::Zaru {
            omega_eb_b,
            sigma_rad_s,
        } => {
            w.f64s(omega_eb_b.as_slice()).f64(*sigma_rad_s);
        }
    }
    w.finish()
}

/// Decode a measurement of a sensor of `kind`: its time and value.
pub fn decode_measurement(kind: SensorKind, data: &[u8]) -> Result<(f64, MeasValue), CdrError> {
    let mut r = CdrReader::new(data)?;
    let t = r.f64()?;
    let v = match kind {
        SensorKind::Position => {
            let n_e = Vector3::from(r.f64s::<3>()?);
            let h = r.f64()?;
            let sigma_horizontal_m = r.f64()?;
            let sh = r.f64()?;
            let has = r.bool()?;
            MeasValue::Position {
                n_e,
                h,
                sigma_horizontal_m,
                sigma_height_m: has.then_some(sh),
            }
        }
        SensorKind::Depth => MeasValue::Depth {
            depth_m: r.f64()?,
            sigma_m: r.f64()?,
        },
        SensorKind::Height => MeasValue::Height {
            h_m: r.f64()?,
            sigma_m: r.f64()?,
        },
        SensorKind::Dvl => MeasValue::Dvl {
            v_b: Vector3::from(r.f64s::<3>()?),
            sigma_mps: r.f64()?,
        },
        SensorKind::Heading => MeasValue::Heading {
            heading_rad: r.f64()?,
            sigma_rad: r.f64()?,
        },
        SensorKind::Zupt => MeasValue::Zupt {
            sigma_mps: r.f64()?,
        },
        SensorKind::Range => MeasValue::Range {
            range_m: r.f64()?,
            sigma_m: r.f64()?,
        },
        SensorKind::Velocity => MeasValue::Velocity {
            v_n: Vector3::from(r.f64s::<3>()?),
            sigma_horizontal_mps: r.f64()?,
            sigma_vertical_mps: r.f64()?,
        },
        SensorKind::Nhc => MeasValue::Nhc {
            lateral_mps: r.f64()?,
            vertical_mps: r.f64()?,
            sigma_mps: r.f64()?,
        },
        SensorKind::Odometer => MeasValue::Odometer {
            speed_mps: r.f64()?,
            sigma_mps: r.f64()?,
        },
        SensorKind::Zaru => MeasValue::Zaru {
            omega_eb_b: Vector3::from(r.f64s::<3>()?),
            sigma_rad_s: r.f64()?,
        },
    };
    r.end()?;
    Ok((t, v))
}

/// Encode the dataset header.
pub fn encode_header(toml_text: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.string(toml_text);
    w.finish()
}

/// Decode the dataset header.
pub fn decode_header(data: &[u8]) -> Result<String, CdrError> {
    let mut r = CdrReader::new(data)?;
    let s = r.string()?;
    // The writer pads nothing after the string; a reader of XCDR1 may see up to 3 bytes of
    // alignment padding from other writers.
    if data.len() - r.pos > 3 {
        r.end()?;
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_follows_xcdr1() {
        let mut w = CdrWriter::new();
        w.bool(true).f64(1.5).string("ab").f64(2.0);
        let b = w.finish();
        // header(4) | bool(1) pad(7) | f64(8) | len(4) "ab\0"(3) pad(1) | f64(8)
        assert_eq!(b.len(), 4 + 8 + 8 + 4 + 3 + 1 + 8);
        let mut r = CdrReader::new(&b).unwrap();
        assert!(r.bool().unwrap());
        assert_eq!(r.f64().unwrap(), 1.5);
        assert_eq!(r.string().unwrap(), "ab");
        assert_eq!(r.f64().unwrap(), 2.0);
        assert!(matches!(r.f64(), Err(CdrError::TooShort { .. })));
    }
}
