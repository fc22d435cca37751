//! Conversions between `aidnav-core` types and `aidnav-ipc` messages. Every conversion from a
//! message checks what it reads: non-finite numbers, rotation matrices that are not rotations,
//! and values far outside the physical range are refused with the field named, so that they
//! never reach the filter or the strapdown state.

use aidnav_core::dataset::records::{ImuSample, MeasValue, Measurement, TruthRecord};
use aidnav_core::filter::Compensation;
use aidnav_core::frames::{Rot, Vec3};
pub use aidnav_core::policy::MAX_SPEED_MPS;
use aidnav_core::strapdown::{ImuIncrement, NavState};
use aidnav_ipc as m;
use nalgebra::{Matrix3, Vector3};

/// Why a message was refused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum Bad {
    /// A field is NaN or infinite.
    #[error("{0} is not finite")]
    NotFinite(&'static str),
    /// A field is outside what is physically possible.
    #[error("{0} = {1} is outside the physical range")]
    OutOfRange(&'static str, f64),
    /// A matrix field is not a rotation.
    #[error("{0} is not a rotation matrix")]
    NotRotation(&'static str),
    /// An unknown kind code.
    #[error("unknown measurement kind {0}")]
    UnknownKind(u64),
    /// The IMU increment fails the strapdown's checks.
    #[error("IMU increment: {0}")]
    Imu(#[from] aidnav_core::strapdown::StrapdownError),
}

/// Lowest and highest accepted height [m] (the deepest ocean; beyond geostationary orbit).
pub const HEIGHT_RANGE_M: (f64, f64) = (-12_000.0, 40_000_000.0);
/// Largest accepted sigma of a measurement (in its unit).
pub const MAX_SIGMA: f64 = 1.0e7;

fn finite(name: &'static str, v: f64) -> Result<f64, Bad> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(Bad::NotFinite(name))
    }
}

fn within(name: &'static str, v: f64, lo: f64, hi: f64) -> Result<f64, Bad> {
    let v = finite(name, v)?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(Bad::OutOfRange(name, v))
    }
}

fn sigma(name: &'static str, v: f64) -> Result<f64, Bad> {
    let v = finite(name, v)?;
    if v > 0.0 && v <= MAX_SIGMA {
        Ok(v)
    } else {
        Err(Bad::OutOfRange(name, v))
    }
}

fn vec3(name: &'static str, a: &[f64; 3]) -> Result<Vector3<f64>, Bad> {
    for v in a {
        finite(name, *v)?;
    }
    Ok(Vector3::from_column_slice(a))
}

fn mat3(name: &'static str, a: &[f64; 9]) -> Result<Matrix3<f64>, Bad> {
    for v in a {
        finite(name, *v)?;
    }
    let c = Matrix3::from_row_slice(a);
    let err = (c.transpose() * c - Matrix3::identity()).amax();
    if err > 1e-6 || c.determinant() < 0.0 {
        return Err(Bad::NotRotation(name));
    }
    Ok(c)
}

fn rows(c: &Matrix3<f64>) -> [f64; 9] {
    let mut a = [0.0; 9];
    for r in 0..3 {
        for k in 0..3 {
            a[3 * r + k] = c[(r, k)];
        }
    }
    a
}

fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// A navigation state as message fields.
pub fn nav_fields(s: &NavState) -> m::NavFields {
    let mut f = m::NavFields::default();
    write_nav_fields(&mut f, s);
    f
}

/// Write a navigation state into message fields in place (a loaned sample).
pub fn write_nav_fields(f: &mut m::NavFields, s: &NavState) {
    f.t_s = s.t;
    f.c_el = rows(s.c_el.matrix());
    f.h_m = s.h;
    f.v_eb_l = arr(&s.v_eb_l.into_vector());
    f.c_lb = rows(s.c_lb.matrix());
}

/// A navigation state from message fields, checked.
pub fn nav_state(f: &m::NavFields) -> Result<NavState, Bad> {
    let t = finite("t_s", f.t_s)?;
    let c_el = mat3("c_el", &f.c_el)?;
    let h = within("h_m", f.h_m, HEIGHT_RANGE_M.0, HEIGHT_RANGE_M.1)?;
    let v = vec3("v_eb_l", &f.v_eb_l)?;
    if v.norm() > MAX_SPEED_MPS {
        return Err(Bad::OutOfRange("|v_eb_l|", v.norm()));
    }
    let c_lb = mat3("c_lb", &f.c_lb)?;
    Ok(NavState {
        t,
        c_el: Rot::from_matrix_unchecked(c_el),
        h,
        v_eb_l: Vec3::from_vector(v),
        c_lb: Rot::from_matrix_unchecked(c_lb),
    })
}

/// Compensation as message fields.
pub fn compensation_fields(c: &Compensation) -> m::CompensationFields {
    m::CompensationFields {
        gyro_bias: arr(&c.gyro_bias),
        accel_bias: arr(&c.accel_bias),
        gyro_scale: arr(&c.gyro_scale),
        accel_scale: arr(&c.accel_scale),
    }
}

/// Compensation from message fields, checked (biases below 1 rad/s and 100 m/s^2, scale
/// factors below 50 %).
pub fn compensation(f: &m::CompensationFields) -> Result<Compensation, Bad> {
    let c = Compensation {
        gyro_bias: vec3("gyro_bias", &f.gyro_bias)?,
        accel_bias: vec3("accel_bias", &f.accel_bias)?,
        gyro_scale: vec3("gyro_scale", &f.gyro_scale)?,
        accel_scale: vec3("accel_scale", &f.accel_scale)?,
    };
    for (name, v, lim) in [
        ("gyro_bias", c.gyro_bias, 1.0),
        ("accel_bias", c.accel_bias, 100.0),
        ("gyro_scale", c.gyro_scale, 0.5),
        ("accel_scale", c.accel_scale, 0.5),
    ] {
        if v.amax() > lim {
            return Err(Bad::OutOfRange(name, v.amax()));
        }
    }
    Ok(c)
}

/// An IMU record as a message (no send time, order unknown).
pub fn imu_msg(s: &ImuSample) -> m::ImuSample {
    let mut msg = m::ImuSample {
        meas_next_seq: [m::ORDER_UNKNOWN; 3],
        ..Default::default()
    };
    write_imu(&mut msg, s);
    msg
}

/// Write an IMU record into a message in place (header time and payload; the send time and
/// the order fields are the publisher's).
pub fn write_imu(msg: &mut m::ImuSample, s: &ImuSample) {
    msg.header.t_ns = m::t_ns(s.t);
    msg.t_s = s.t;
    msg.dtheta_ib_b = arr(&s.inc.dtheta_ib_b.into_vector());
    msg.dv_ib_b = arr(&s.inc.dv_ib_b.into_vector());
    msg.dt_s = s.inc.dt;
}

/// An IMU record from a message, checked as the strapdown checks an increment.
pub fn imu_sample(msg: &m::ImuSample) -> Result<ImuSample, Bad> {
    let inc = increment(&msg.dtheta_ib_b, &msg.dv_ib_b, msg.dt_s)?;
    Ok(ImuSample {
        t: finite("t_s", msg.t_s)?,
        inc,
    })
}

/// An increment from message arrays, checked.
pub fn increment(dtheta: &[f64; 3], dv: &[f64; 3], dt: f64) -> Result<ImuIncrement, Bad> {
    let inc = ImuIncrement {
        dtheta_ib_b: Vec3::from_vector(vec3("dtheta_ib_b", dtheta)?),
        dv_ib_b: Vec3::from_vector(vec3("dv_ib_b", dv)?),
        dt: finite("dt_s", dt)?,
    };
    aidnav_core::strapdown::validate(&inc)?;
    Ok(inc)
}

/// A measurement as one of the measurement messages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MeasMsg {
    /// Position fix.
    Position(m::PositionFix),
    /// Scalar measurement.
    Scalar(m::ScalarMeasurement),
    /// Vector measurement (DVL, GNSS velocity, NHC, ZARU).
    Vector(m::VectorMeasurement),
}

/// A measurement record as a message.
pub fn meas_msg(r: &Measurement) -> MeasMsg {
    let header = m::Header {
        seq: 0,
        t_ns: m::t_ns(r.t),
    };
    let sensor = u64::from(r.sensor);
    // The scalar and the vector message have the same fields but for the type of the value
    // and the sigma: one closure for each, from one text.
    macro_rules! message {
        ($variant:ident, $ty:ident) => {
            |kind, value, sigma| {
                MeasMsg::$variant(m::$ty {
                    header,
                    t_s: r.t,
                    sensor,
                    kind,
                    value,
                    sigma,
                })
            }
        };
    }
    let scalar = message!(Scalar, ScalarMeasurement);
    let vector = message!(Vector, VectorMeasurement);
    match r.value {
        MeasValue::Position {
            n_e,
            h,
            sigma_horizontal_m,
            sigma_height_m,
        } => MeasMsg::Position(m::PositionFix {
            header,
            t_s: r.t,
            sensor,
            n_e: arr(&n_e),
            h_m: h,
            sigma_horizontal_m,
            sigma_height_m: sigma_height_m.unwrap_or(f64::NAN),
        }),
        MeasValue::Depth { depth_m, sigma_m } => scalar(m::SCALAR_DEPTH, depth_m, sigma_m),
        MeasValue::Height { h_m, sigma_m } => scalar(m::SCALAR_HEIGHT, h_m, sigma_m),
        MeasValue::Heading {
            heading_rad,
            sigma_rad,
        } => scalar(m::SCALAR_HEADING, heading_rad, sigma_rad),
        MeasValue::Zupt { sigma_mps } => scalar(m::SCALAR_ZUPT, 0.0, sigma_mps),
        MeasValue::Range { range_m, sigma_m } => scalar(m::SCALAR_RANGE, range_m, sigma_m),
        MeasValue::Odometer {
            speed_mps,
            sigma_mps,
        } => scalar(m::SCALAR_ODOMETER, speed_mps, sigma_mps),
        MeasValue::Dvl { v_b, sigma_mps } => vector(m::VECTOR_DVL, arr(&v_b), [sigma_mps; 3]),
        MeasValue::Velocity {
            v_n,
            sigma_horizontal_mps: h,
            sigma_vertical_mps: v,
        } => vector(m::VECTOR_VELOCITY, arr(&v_n), [h, h, v]),
        MeasValue::Nhc {
            lateral_mps,
            vertical_mps,
            sigma_mps,
        } => vector(
            m::VECTOR_NHC,
            [lateral_mps, vertical_mps, 0.0],
            [sigma_mps, sigma_mps, 0.0],
        ),
        MeasValue::Zaru {
            omega_eb_b,
            sigma_rad_s,
        } => vector(m::VECTOR_ZARU, arr(&omega_eb_b), [sigma_rad_s; 3]),
    }
}

fn sensor_index(s: u64) -> Result<u16, Bad> {
    u16::try_from(s).map_err(|_| Bad::OutOfRange("sensor", s as f64))
}

/// A position fix from its message, checked.
pub fn position(msg: &m::PositionFix) -> Result<Measurement, Bad> {
    let n_e = vec3("n_e", &msg.n_e)?;
    if (n_e.norm() - 1.0).abs() > 1e-6 {
        return Err(Bad::OutOfRange("|n_e|", n_e.norm()));
    }
    let sigma_height_m = if msg.sigma_height_m.is_nan() {
        None
    } else {
        Some(sigma("sigma_height_m", msg.sigma_height_m)?)
    };
    Ok(Measurement {
        sensor: sensor_index(msg.sensor)?,
        t: finite("t_s", msg.t_s)?,
        value: MeasValue::Position {
            n_e,
            h: within("h_m", msg.h_m, HEIGHT_RANGE_M.0, HEIGHT_RANGE_M.1)?,
            sigma_horizontal_m: sigma("sigma_horizontal_m", msg.sigma_horizontal_m)?,
            sigma_height_m,
        },
    })
}

/// A scalar measurement from its message, checked.
pub fn scalar(msg: &m::ScalarMeasurement) -> Result<Measurement, Bad> {
    let v = msg.value;
    let s = sigma("sigma", msg.sigma)?;
    let value = match msg.kind {
        m::SCALAR_DEPTH => MeasValue::Depth {
            depth_m: within("depth_m", v, -HEIGHT_RANGE_M.1, -HEIGHT_RANGE_M.0)?,
            sigma_m: s,
        },
        m::SCALAR_HEIGHT => MeasValue::Height {
            h_m: within("h_m", v, HEIGHT_RANGE_M.0, HEIGHT_RANGE_M.1)?,
            sigma_m: s,
        },
        m::SCALAR_HEADING => MeasValue::Heading {
            heading_rad: within(
                "heading_rad",
                v,
                -2.0 * std::f64::consts::PI,
                2.0 * std::f64::consts::PI,
            )?,
            sigma_rad: s,
        },
        m::SCALAR_ZUPT => MeasValue::Zupt { sigma_mps: s },
        m::SCALAR_RANGE => MeasValue::Range {
            range_m: within("range_m", v, 0.0, 1.0e8)?,
            sigma_m: s,
        },
        m::SCALAR_ODOMETER => MeasValue::Odometer {
            speed_mps: within("speed_mps", v, -MAX_SPEED_MPS, MAX_SPEED_MPS)?,
            sigma_mps: s,
        },
        k => return Err(Bad::UnknownKind(k)),
    };
    Ok(Measurement {
        sensor: sensor_index(msg.sensor)?,
        t: finite("t_s", msg.t_s)?,
        value,
    })
}

/// A vector measurement from its message, checked (a DVL speed at most 100 m/s, any other
/// velocity at most [`MAX_SPEED_MPS`], an angular rate at most 10 rad/s).
pub fn vector(msg: &m::VectorMeasurement) -> Result<Measurement, Bad> {
    let v = vec3("value", &msg.value)?;
    let sig = |k: usize| sigma("sigma", msg.sigma[k]);
    let speed = |max: f64| {
        if v.norm() > max {
            Err(Bad::OutOfRange("|value|", v.norm()))
        } else {
            Ok(v)
        }
    };
    let value = match msg.kind {
        m::VECTOR_DVL => MeasValue::Dvl {
            v_b: speed(100.0)?,
            sigma_mps: sig(0)?,
        },
        m::VECTOR_VELOCITY => MeasValue::Velocity {
            v_n: speed(MAX_SPEED_MPS)?,
            sigma_horizontal_mps: sig(0)?,
            sigma_vertical_mps: sig(2)?,
        },
        m::VECTOR_NHC => {
            let v = speed(MAX_SPEED_MPS)?;
            MeasValue::Nhc {
                lateral_mps: v.x,
                vertical_mps: v.y,
                sigma_mps: sig(0)?,
            }
        }
        m::VECTOR_ZARU => MeasValue::Zaru {
            omega_eb_b: speed(10.0)?,
            sigma_rad_s: sig(0)?,
        },
        k => return Err(Bad::UnknownKind(k)),
    };
    Ok(Measurement {
        sensor: sensor_index(msg.sensor)?,
        t: finite("t_s", msg.t_s)?,
        value,
    })
}

/// A truth record as a message.
pub fn truth_msg(t: &TruthRecord) -> m::Truth {
    let mut msg = m::Truth::default();
    write_truth(&mut msg, t);
    msg
}

/// Write a truth record into a message in place.
pub fn write_truth(msg: &mut m::Truth, t: &TruthRecord) {
    msg.header.t_ns = m::t_ns(t.t);
    write_nav_fields(&mut msg.nav, &t.nav_state());
    msg.omega_ib_b = arr(&t.omega_ib_b.into_vector());
    msg.f_ib_b = arr(&t.f_ib_b.into_vector());
    msg.gyro_bias_b = arr(&t.gyro_bias_b);
    msg.accel_bias_b = arr(&t.accel_bias_b);
}

/// A truth record from its message, checked.
pub fn truth(msg: &m::Truth) -> Result<TruthRecord, Bad> {
    let s = nav_state(&msg.nav)?;
    Ok(TruthRecord {
        t: s.t,
        c_el: s.c_el,
        h: s.h,
        c_lb: s.c_lb,
        v_eb_l: s.v_eb_l,
        omega_ib_b: Vec3::from_vector(vec3("omega_ib_b", &msg.omega_ib_b)?),
        f_ib_b: Vec3::from_vector(vec3("f_ib_b", &msg.f_ib_b)?),
        gyro_bias_b: vec3("gyro_bias_b", &msg.gyro_bias_b)?,
        accel_bias_b: vec3("accel_bias_b", &msg.accel_bias_b)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use aidnav_core::nvector::Position;
    use aidnav_core::rotation::Euler;

    fn state() -> NavState {
        NavState::new(
            12.5,
            Position::from_lat_lon(89.9999f64.to_radians(), 179.9f64.to_radians(), -40.0).unwrap(),
            Vec3::new(1.0, -2.0, 0.1),
            Euler {
                roll: 0.1,
                pitch: -0.2,
                yaw: 3.0,
            },
            0.7,
        )
    }

    #[test]
    fn a_navigation_state_survives_the_message_exactly() {
        let s = state();
        let back = nav_state(&nav_fields(&s)).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn bad_navigation_states_are_refused_with_the_field_named() {
        let good = nav_fields(&state());
        let mut f = good;
        f.h_m = f64::NAN;
        assert_eq!(nav_state(&f), Err(Bad::NotFinite("h_m")));
        let mut f = good;
        f.c_lb[0] = 2.0;
        assert_eq!(nav_state(&f), Err(Bad::NotRotation("c_lb")));
        let mut f = good;
        f.v_eb_l = [1e6, 0.0, 0.0];
        assert!(matches!(nav_state(&f), Err(Bad::OutOfRange("|v_eb_l|", _))));
        let mut f = good;
        f.c_el[4] = f64::INFINITY;
        assert_eq!(nav_state(&f), Err(Bad::NotFinite("c_el")));
    }

    #[test]
    fn bad_measurements_are_refused() {
        let ok = m::ScalarMeasurement {
            t_s: 1.0,
            sensor: 0,
            kind: m::SCALAR_DEPTH,
            value: 30.0,
            sigma: 0.1,
            ..Default::default()
        };
        assert!(scalar(&ok).is_ok());
        let mut b = ok;
        b.value = f64::NAN;
        assert_eq!(scalar(&b), Err(Bad::NotFinite("depth_m")));
        let mut b = ok;
        b.value = 1e9;
        assert!(matches!(scalar(&b), Err(Bad::OutOfRange("depth_m", _))));
        let mut b = ok;
        b.sigma = -1.0;
        assert!(matches!(scalar(&b), Err(Bad::OutOfRange("sigma", _))));
        let mut b = ok;
        b.kind = 99;
        assert_eq!(scalar(&b), Err(Bad::UnknownKind(99)));
        let p = m::PositionFix {
            t_s: 1.0,
            n_e: [2.0, 0.0, 0.0],
            h_m: 0.0,
            sigma_horizontal_m: 1.0,
            sigma_height_m: f64::NAN,
            ..Default::default()
        };
        assert!(matches!(position(&p), Err(Bad::OutOfRange("|n_e|", _))));
        let d = m::VectorMeasurement {
            t_s: 1.0,
            kind: m::VECTOR_DVL,
            value: [f64::INFINITY, 0.0, 0.0],
            sigma: [0.01; 3],
            ..Default::default()
        };
        assert_eq!(vector(&d), Err(Bad::NotFinite("value")));
        let mut d = d;
        d.value = [0.0; 3];
        d.kind = 77;
        assert_eq!(vector(&d), Err(Bad::UnknownKind(77)));
    }

    #[test]
    fn bad_imu_samples_are_refused() {
        let ok = m::ImuSample {
            t_s: 1.0,
            dtheta_ib_b: [0.0, 0.0, 1e-5],
            dv_ib_b: [0.0, 0.0, -0.098],
            dt_s: 0.01,
            ..Default::default()
        };
        assert!(imu_sample(&ok).is_ok());
        let mut b = ok;
        b.dv_ib_b[1] = f64::NAN;
        assert_eq!(imu_sample(&b).unwrap_err(), Bad::NotFinite("dv_ib_b"));
        let mut b = ok;
        b.dv_ib_b[1] = 1e6;
        assert!(matches!(imu_sample(&b), Err(Bad::Imu(_))));
        let mut b = ok;
        b.dt_s = 0.0;
        assert!(matches!(imu_sample(&b), Err(Bad::Imu(_))));
    }
}
