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
    /// NED velocity [m/s] (`vel`, when the file has it: only GNSS velocity aiding and a
    /// reference track's truth velocity need it).
    pub vel: Option<Vec<[f64; 3]>>,
    /// Antenna lever arm in B [m].
    pub larm: Vector3<f64>,
    /// Nominal position sigma [m].
    pub stdm: f64,
    /// Nominal velocity sigma [m/s] (`stdv`, when the file has it).
    pub stdv: Option<f64>,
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

/// A numeric field of `rows` x `cols` values (`rows` `None`: any count of at least 1; a
/// vector may be stored as a row or a column; an N x 3 field also as 3 x N), checked for
/// finite values, as rows of `cols` values each.
fn field(
    s: &MatValue,
    name: &str,
    file: &str,
    rows: Option<usize>,
    cols: usize,
) -> Result<Vec<Vec<f64>>, ImportError> {
    let e = |what: String| ImportError {
        file: file.into(),
        what: format!("field `{name}` {what}"),
    };
    let (dims, data) = s
        .field(name)
        .and_then(MatValue::numeric)
        .ok_or_else(|| e("is missing or not numeric".into()))?;
    if dims.len() != 2 || data.len() != dims[0] * dims[1] {
        return Err(e(format!(
            "has dimensions {dims:?} and {} values",
            data.len()
        )));
    }
    if data.is_empty() {
        return Err(e("is empty".into()));
    }
    let (r, c) = (dims[0], dims[1]);
    // Column-major: element (i, j) is data[i + r j].
    let out: Vec<Vec<f64>> = if c == cols {
        (0..r)
            .map(|i| (0..c).map(|j| data[i + r * j]).collect())
            .collect()
    } else if r == cols {
        // Stored transposed (cols x N, or a row vector).
        (0..c)
            .map(|j| (0..r).map(|i| data[i + r * j]).collect())
            .collect()
    } else {
        return Err(e(format!(
            "has dimensions {dims:?}, expected {}x{cols}",
            rows.map_or("N".into(), |r| r.to_string())
        )));
    };
    if let Some(n) = rows
        && out.len() != n
    {
        return Err(e(format!(
            "has {} rows of {cols}, the time field has {n} samples",
            out.len()
        )));
    }
    if out.iter().flatten().any(|x| !x.is_finite()) {
        return Err(e("has non-finite values".into()));
    }
    Ok(out)
}

fn vec3(rows: &[Vec<f64>]) -> Vec<Vector3<f64>> {
    rows.iter()
        .map(|r| Vector3::new(r[0], r[1], r[2]))
        .collect()
}

fn column(rows: Vec<Vec<f64>>) -> Vec<f64> {
    rows.into_iter().map(|r| r[0]).collect()
}

fn increasing(t: &[f64], file: &str) -> Result<(), ImportError> {
    if t.len() < 2 {
        return Err(ImportError {
            file: file.into(),
            what: format!("field `t` has {} samples, at least 2 are needed", t.len()),
        });
    }
    if let Some(k) = t.windows(2).position(|w| w[1] <= w[0]) {
        return Err(ImportError {
            file: file.into(),
            what: format!("field `t` does not increase at sample {}", k + 1),
        });
    }
    Ok(())
}

/// Largest angular rate accepted [rad/s] (2000 deg/s is the largest MEMS gyro range; a rate
/// in deg/s where NaveGo has rad/s exceeds it for any real motion).
pub const MAX_RATE_RAD_S: f64 = 40.0;

/// Read the IMU struct.
pub fn read_imu(vars: &[(String, MatValue)], file: &str) -> Result<NavegoImu, ImportError> {
    let s = struct_of(vars, file)?;
    let t = column(field(s, "t", file, None, 1)?);
    increasing(&t, file)?;
    let n = t.len();
    let fb = vec3(&field(s, "fb", file, Some(n), 3)?);
    let wb = vec3(&field(s, "wb", file, Some(n), 3)?);
    // A column in the wrong unit (deg/s where NaveGo has rad/s, g where it has m/s^2) is
    // structural and fatal; a few absurd samples in a stream are outliers, kept for the
    // estimator to refuse, count and bridge (the one bad-value policy, `crate::policy`).
    // How many samples lie beyond `limit` and the first of them, when more than 1 % do.
    let structural = |v: &[Vector3<f64>], limit: f64| -> Option<(usize, usize)> {
        let bad: Vec<usize> = (0..n).filter(|&k| v[k].norm() > limit).collect();
        (!bad.is_empty() && bad.len() * 100 > n).then(|| (bad.len(), bad[0]))
    };
    let refuse = |what: String| ImportError {
        file: file.into(),
        what,
    };
    if let Some((count, k)) = structural(&wb, MAX_RATE_RAD_S) {
        return Err(refuse(format!(
            "field `wb`: {count} of {n} samples beyond {MAX_RATE_RAD_S} rad/s, the first {k} at {:.1} rad/s (deg/s where NaveGo has rad/s?)",
            wb[k].norm()
        )));
    }
    if let Some((count, k)) = structural(&fb, crate::strapdown::MAX_SPECIFIC_FORCE) {
        return Err(refuse(format!(
            "field `fb`: {count} of {n} samples beyond 1000 g, the first {k} at {:.1} m/s^2",
            fb[k].norm()
        )));
    }
    let first = |name: &str| -> Result<f64, ImportError> {
        let v = field(s, name, file, None, 3)?;
        Ok(v[0][0].abs())
    };
    Ok(NavegoImu {
        t,
        fb,
        wb,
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
    let t = column(field(s, "t", file, None, 1)?);
    increasing(&t, file)?;
    let n = t.len();
    let lat = column(field(s, "lat", file, Some(n), 1)?);
    let lon = column(field(s, "lon", file, Some(n), 1)?);
    let h = column(field(s, "h", file, Some(n), 1)?);
    let vel = match s.field("vel") {
        None => None,
        Some(_) => Some(field(s, "vel", file, Some(n), 3)?),
    };
    let bad = |what: String| ImportError {
        file: file.into(),
        what,
    };
    if let Some(k) = lat
        .iter()
        .position(|x| x.abs() > core::f64::consts::FRAC_PI_2)
    {
        return Err(bad(format!(
            "field `lat` sample {k}: {} is beyond pi/2 (degrees where NaveGo has radians?)",
            lat[k]
        )));
    }
    if let Some(k) = lon
        .iter()
        .position(|x| x.abs() > 2.0 * core::f64::consts::PI)
    {
        return Err(bad(format!(
            "field `lon` sample {k}: {} is beyond 2 pi (degrees where NaveGo has radians?)",
            lon[k]
        )));
    }
    use crate::earth::{MAX_HEIGHT, MIN_HEIGHT};
    if let Some(k) = h
        .iter()
        .position(|x| !(MIN_HEIGHT..=MAX_HEIGHT).contains(x))
    {
        return Err(bad(format!(
            "field `h` sample {k}: {} m is outside [{MIN_HEIGHT}, {MAX_HEIGHT}] m",
            h[k]
        )));
    }
    let larm = s
        .field("larm")
        .and_then(MatValue::numeric)
        .map(|(_, d)| d.to_vec())
        .ok_or_else(|| bad("field `larm` is missing".into()))?;
    if larm.len() != 3 || !crate::policy::lever_arm_ok(&[larm[0], larm[1], larm[2]]) {
        return Err(bad(format!(
            "field `larm` must be 3 finite values within {} m",
            crate::policy::MAX_LEVER_ARM_M
        )));
    }
    let stdm = field(s, "stdm", file, None, 3)?[0][0];
    if stdm <= 0.0 {
        return Err(bad(format!("field `stdm` {stdm} is not a positive sigma")));
    }
    let stdv = match s.field("stdv") {
        None => None,
        Some(_) => {
            let v = field(s, "stdv", file, None, 3)?[0][0];
            // Only a sign or a NaN here: its range is checked where it is used
            // (`--gnss-velocity`), so a file whose velocity is not used imports.
            if !(v > 0.0 && v.is_finite()) {
                return Err(bad(format!(
                    "field `stdv` {} is not a positive sigma [m/s]",
                    crate::policy::show_number(v)
                )));
            }
            Some(v)
        }
    };
    if let Some(k) = vel
        .iter()
        .flatten()
        .position(|r| r.iter().map(|x| x * x).sum::<f64>().sqrt() > crate::policy::MAX_SPEED_MPS)
    {
        return Err(bad(format!(
            "field `vel` sample {k}: a speed beyond {} m/s",
            crate::policy::MAX_SPEED_MPS
        )));
    }
    Ok(NavegoGnss {
        t,
        llh: (0..n).map(|i| [lat[i], lon[i], h[i]]).collect(),
        vel: vel.map(|v| v.iter().map(|r| [r[0], r[1], r[2]]).collect()),
        larm: Vector3::new(larm[0], larm[1], larm[2]),
        stdm,
        stdv,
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
    /// GNSS velocity (the track's `vel`, NED) as a second sensor with this sigma [m/s], at the
    /// fixes' epochs; `None`: positions only.
    pub velocity_sigma_mps: Option<f64>,
}

impl FixPlan {
    /// Whether `t` falls in an outage.
    pub fn in_outage(&self, t: f64) -> bool {
        self.outage.is_some_and(|(p, l)| t.rem_euclid(p) >= p - l)
    }
}

/// The dataset records (IMU increments and fixes in time order) and the sensor list.
///
/// Fixes are taken from the track at most `rate_hz`: a sample is taken when at least one
/// period (less half the track's median interval, for stamps that jitter) has passed since
/// the last one taken, so after a gap in the track the first sample after it is taken and
/// the period restarts there (a 20 Hz track gives 1 Hz fixes on both sides of a gap, not a
/// burst of every sample).
pub fn records(
    imu: &NavegoImu,
    gnss: &NavegoGnss,
    plan: &FixPlan,
) -> (Vec<SensorInfo>, Vec<Record>) {
    let mut sensors = vec![SensorInfo {
        name: "gnss".into(),
        kind: SensorKind::Position,
        lever_arm_b: gnss.larm,
        transponder_e: None,
    }];
    // GNSS velocity when asked for and the file has it (the importer refuses the one without
    // the other).
    let velocity = plan.velocity_sigma_mps.zip(gnss.vel.as_ref());
    if velocity.is_some() {
        sensors.push(SensorInfo {
            name: "gnss-velocity".into(),
            kind: SensorKind::Velocity,
            lever_arm_b: gnss.larm,
            transponder_e: None,
        });
    }
    let mut fixes: Vec<Measurement> = Vec::new();
    let step = 1.0 / plan.rate_hz;
    // Half the track's median interval (at most half a period): a track whose stamps jitter
    // by less than that keeps one fix per period.
    let mut dts: Vec<f64> = gnss.t.windows(2).map(|w| w[1] - w[0]).collect();
    dts.sort_by(f64::total_cmp);
    let tol = dts
        .get(dts.len() / 2)
        .map_or(1e-6, |d| (0.5 * d).min(0.5 * step).max(1e-6));
    let mut last = f64::NEG_INFINITY;
    for (i, &t) in gnss.t.iter().enumerate() {
        if t - last < step - tol {
            continue;
        }
        last = t;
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
        if let Some((sv, vel)) = velocity {
            fixes.push(Measurement {
                sensor: 1,
                t,
                value: MeasValue::Velocity {
                    v_n: Vector3::new(vel[i][0], vel[i][1], vel[i][2]),
                    sigma_horizontal_mps: sv,
                    sigma_vertical_mps: sv,
                },
            });
        }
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
    // Fixes after the last IMU sample stay in the dataset (the caller counts and reports
    // them; the estimator refuses them as beyond its data).
    out.extend(fi.map(Record::Measurement));
    (sensors, out)
}

/// Add `offset_s` to every time of the track (a GNSS clock that differs from the IMU's).
pub fn shift_times(gnss: &mut NavegoGnss, offset_s: f64) {
    for t in &mut gnss.t {
        *t += offset_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(t: Vec<f64>) -> NavegoGnss {
        let n = t.len();
        NavegoGnss {
            t,
            llh: vec![[0.8, -1.3, 20.0]; n],
            vel: Some(vec![[0.0; 3]; n]),
            larm: Vector3::zeros(),
            stdm: 1.0,
            stdv: None,
        }
    }

    fn fix_times(g: &NavegoGnss) -> Vec<f64> {
        let imu = NavegoImu {
            t: vec![-1.0, 100.0],
            fb: vec![Vector3::new(0.0, 0.0, -9.8); 2],
            wb: vec![Vector3::zeros(); 2],
            arw: 0.0,
            vrw: 0.0,
            gb_sta: 0.0,
            ab_sta: 0.0,
            gb_dyn: (0.0, 0.0),
            ab_dyn: (0.0, 0.0),
        };
        let plan = FixPlan {
            rate_hz: 1.0,
            sigma_m: 1.0,
            outage: None,
            velocity_sigma_mps: None,
        };
        records(&imu, g, &plan)
            .1
            .iter()
            .filter_map(|r| match r {
                Record::Measurement(m) => Some(m.t),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn one_fix_per_period_after_a_gap_and_with_jittering_stamps() {
        // 20 Hz, 0-10 s and 20-30 s: 11 + 11 fixes at 1 Hz, the second run from 20 s.
        let t: Vec<f64> = (0..=200)
            .chain(400..=600)
            .map(|k| k as f64 * 0.05)
            .collect();
        let f = fix_times(&track(t));
        assert_eq!(f.len(), 22, "{f:?}");
        assert_eq!(f[11], 20.0);
        // The same track with +-3 ms of jitter on every stamp: still one fix per second.
        let t: Vec<f64> = (0..=600)
            .map(|k| k as f64 * 0.05 + ((k * 37) % 7) as f64 * 1e-3 - 3e-3)
            .collect();
        let f = fix_times(&track(t));
        assert_eq!(f.len(), 31, "{f:?}");
        assert!(f.windows(2).all(|w| w[1] - w[0] > 0.9), "{f:?}");
    }
}
