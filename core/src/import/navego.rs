//! Import of NaveGo's MAT datasets (`imu` struct with `t`, `fb`, `wb` and noise fields; `gnss`
//! struct with `t`, `lat`, `lon`, `h`, `vel`, `larm`, `stdm`), as in
//! `shared/datasets/navego-canada`: IMU samples become increments (rate times interval), the
//! GNSS track becomes position fixes at a chosen rate with the antenna lever arm (optionally
//! with outages); the alignment comes from the data ([`crate::align`]), so that no initial
//! heading is guessed.

use nalgebra::Vector3;

use super::mat::MatValue;
use crate::dataset::records::{ImuSample, MeasValue, Measurement, Record, SensorInfo, SensorKind};
use crate::frames::Vec3;
use crate::nvector::n_from_lat_lon;
use crate::strapdown::ImuIncrement;

/// A field error: which struct and field is missing or wrong.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {what}")]
pub struct ImportError {
    /// File.
    pub file: String,
    /// What is wrong.
    pub what: String,
}

/// The IMU part: samples and NaveGo's noise fields (SI, per axis, first axis used).
#[derive(Clone, Debug)]
pub struct NavegoImu {
    /// Times [s].
    pub t: Vec<f64>,
    /// Specific force, FRD [m/s^2].
    pub fb: Vec<Vector3<f64>>,
    /// Angular rate, FRD [rad/s].
    pub wb: Vec<Vector3<f64>>,
    /// Angle random walk [rad/sqrt(s)].
    pub arw: f64,
    /// Velocity random walk [m/s/sqrt(s)].
    pub vrw: f64,
    /// Static gyro bias magnitude [rad/s] (used as the random-constant bias sigma).
    pub gb_sta: f64,
    /// Static accelerometer bias magnitude [m/s^2].
    pub ab_sta: f64,
    /// Gauss-Markov gyro bias sigma [rad/s] and correlation time [s].
    pub gb_dyn: (f64, f64),
    /// Gauss-Markov accelerometer bias sigma [m/s^2] and correlation time [s].
    pub ab_dyn: (f64, f64),
}

/// The GNSS part.
#[derive(Clone, Debug)]
pub struct NavegoGnss {
    /// Times [s].
    pub t: Vec<f64>,
    /// Latitude, longitude [rad], height [m].
    pub llh: Vec<[f64; 3]>,
    /// NED velocity [m/s].
    pub vel: Vec<[f64; 3]>,
    /// Antenna lever arm in B [m].
    pub larm: Vector3<f64>,
    /// Nominal position sigma [m].
    pub stdm: f64,
}

fn struct_of<'a>(vars: &'a [(String, MatValue)], file: &str) -> Result<&'a MatValue, ImportError> {
    vars.iter()
        .map(|(_, v)| v)
        .find(|v| matches!(v, MatValue::Struct(_)))
        .ok_or_else(|| ImportError {
            file: file.into(),
            what: "no struct variable".into(),
        })
}

fn field<'a>(
    s: &'a MatValue,
    name: &str,
    file: &str,
    rows: Option<usize>,
    cols: usize,
) -> Result<(&'a [usize], &'a [f64]), ImportError> {
    let e = |what: String| ImportError {
        file: file.into(),
        what,
    };
    let (dims, data) = s
        .field(name)
        .and_then(MatValue::numeric)
        .ok_or_else(|| e(format!("field `{name}` is missing or not numeric")))?;
    let ok = dims.len() == 2
        && (dims[1] == cols || (cols == 1 && dims[0] == 1))
        && rows.is_none_or(|r| dims[0] == r || dims[1] == r);
    if !ok {
        return Err(e(format!(
            "field `{name}` has dimensions {dims:?}, expected {}x{cols}",
            rows.map_or("N".into(), |r| r.to_string())
        )));
    }
    if data.iter().any(|x| !x.is_finite()) {
        return Err(e(format!("field `{name}` has non-finite values")));
    }
    Ok((dims, data))
}

fn rows3(dims: &[usize], d: &[f64]) -> Vec<Vector3<f64>> {
    let n = dims[0];
    (0..n)
        .map(|i| Vector3::new(d[i], d[n + i], d[2 * n + i]))
        .collect()
}

/// Read the IMU struct.
pub fn read_imu(vars: &[(String, MatValue)], file: &str) -> Result<NavegoImu, ImportError> {
    let s = struct_of(vars, file)?;
    let (_, t) = field(s, "t", file, None, 1)?;
    let n = t.len();
    let (fd, f) = field(s, "fb", file, Some(n), 3)?;
    let (wd, w) = field(s, "wb", file, Some(n), 3)?;
    if let Some(k) = t.windows(2).position(|w| w[1] <= w[0]) {
        return Err(ImportError {
            file: file.into(),
            what: format!("field `t` does not increase at sample {}", k + 1),
        });
    }
    let first =
        |name: &str| -> Result<f64, ImportError> { Ok(field(s, name, file, None, 3)?.1[0].abs()) };
    Ok(NavegoImu {
        t: t.to_vec(),
        fb: rows3(fd, f),
        wb: rows3(wd, w),
        arw: first("arw")?,
        vrw: first("vrw")?,
        gb_sta: first("gb_sta")?,
        ab_sta: first("ab_sta")?,
        gb_dyn: (first("gb_dyn")?, first("gb_corr")?),
        ab_dyn: (first("ab_dyn")?, first("ab_corr")?),
    })
}

/// Read the GNSS struct.
pub fn read_gnss(vars: &[(String, MatValue)], file: &str) -> Result<NavegoGnss, ImportError> {
    let s = struct_of(vars, file)?;
    let (_, t) = field(s, "t", file, None, 1)?;
    let n = t.len();
    let (_, lat) = field(s, "lat", file, Some(n), 1)?;
    let (_, lon) = field(s, "lon", file, Some(n), 1)?;
    let (_, h) = field(s, "h", file, Some(n), 1)?;
    let (vd, v) = field(s, "vel", file, Some(n), 3)?;
    let (_, larm) = s
        .field("larm")
        .and_then(MatValue::numeric)
        .ok_or_else(|| ImportError {
            file: file.into(),
            what: "field `larm` is missing".into(),
        })?;
    if larm.len() != 3 {
        return Err(ImportError {
            file: file.into(),
            what: "field `larm` must have 3 values".into(),
        });
    }
    let (_, stdm) = field(s, "stdm", file, None, 3)?;
    if let Some(k) = t.windows(2).position(|w| w[1] <= w[0]) {
        return Err(ImportError {
            file: file.into(),
            what: format!("field `t` does not increase at sample {}", k + 1),
        });
    }
    let vel = rows3(vd, v).into_iter().map(|x| [x.x, x.y, x.z]).collect();
    Ok(NavegoGnss {
        t: t.to_vec(),
        llh: (0..n).map(|i| [lat[i], lon[i], h[i]]).collect(),
        vel,
        larm: Vector3::new(larm[0], larm[1], larm[2]),
        stdm: stdm[0],
    })
}

/// How the fixes are taken from the GNSS track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixPlan {
    /// Fix rate [Hz].
    pub rate_hz: f64,
    /// Sigma given to each fix [m].
    pub sigma_m: f64,
    /// Outages: `(period, length)` [s]: no fixes in `[k period + period - length, (k+1) period)`.
    pub outage: Option<(f64, f64)>,
}

impl FixPlan {
    /// Whether `t` falls in an outage.
    pub fn in_outage(&self, t: f64) -> bool {
        self.outage.is_some_and(|(p, l)| t.rem_euclid(p) >= p - l)
    }
}

/// The dataset records (IMU increments and fixes in time order) and the sensor list.
pub fn records(
    imu: &NavegoImu,
    gnss: &NavegoGnss,
    plan: &FixPlan,
) -> (Vec<SensorInfo>, Vec<Record>) {
    let sensors = vec![SensorInfo {
        name: "gnss".into(),
        kind: SensorKind::Position,
        lever_arm_b: gnss.larm,
        transponder_e: None,
    }];
    let mut fixes: Vec<Measurement> = Vec::new();
    let step = 1.0 / plan.rate_hz;
    let mut next = gnss.t[0];
    for (i, &t) in gnss.t.iter().enumerate() {
        if t + 1e-6 < next {
            continue;
        }
        next += step;
        if plan.in_outage(t) {
            continue;
        }
        let [lat, lon, h] = gnss.llh[i];
        fixes.push(Measurement {
            sensor: 0,
            t,
            value: MeasValue::Position {
                n_e: n_from_lat_lon(lat, lon).into_vector(),
                h,
                sigma_horizontal_m: plan.sigma_m,
                sigma_height_m: Some(plan.sigma_m),
            },
        });
    }
    let mut out = Vec::with_capacity(imu.t.len() + fixes.len());
    let mut fi = fixes.into_iter().peekable();
    for k in 1..imu.t.len() {
        let dt = imu.t[k] - imu.t[k - 1];
        // Rate samples times their interval (rectangle rule; NaveGo gives rates, not increments).
        let inc = ImuIncrement {
            dtheta_ib_b: Vec3::from_vector(imu.wb[k] * dt),
            dv_ib_b: Vec3::from_vector(imu.fb[k] * dt),
            dt,
        };
        while fi.peek().is_some_and(|m| m.t < imu.t[k]) {
            out.push(Record::Measurement(fi.next().expect("peeked")));
        }
        out.push(Record::Imu(ImuSample { t: imu.t[k], inc }));
        while fi.peek().is_some_and(|m| m.t <= imu.t[k]) {
            out.push(Record::Measurement(fi.next().expect("peeked")));
        }
    }
    (sensors, out)
}
