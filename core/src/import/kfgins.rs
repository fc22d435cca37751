//! Import of the KF-GINS / i2Nav text formats:
//! - IMU file: 7 whitespace-separated columns per line: time [s], gyro increments x, y, z
//!   [rad], accelerometer increments x, y, z [m/s], body axes forward-right-down;
//! - GNSS file: time [s], latitude [deg], longitude [deg], height [m], sigma north, east, up
//!   (or down) [m];
//! - `.nav` truth file: week, time [s], latitude, longitude [deg], height [m], velocity north,
//!   east, down [m/s], roll, pitch, yaw [deg].
//!
//! Every line is checked: the field count, numbers, finite values and increasing time; an
//! error names the file and the line.

use nalgebra::Vector3;

use crate::dataset::records::{ImuSample, MeasValue, Measurement, Record, SensorInfo, SensorKind};
use crate::frames::Vec3;
use crate::nvector::n_from_lat_lon;
use crate::strapdown::ImuIncrement;

use super::navego::ImportError;

/// Parse the numeric table of a text file: `cols` fields per line (extra columns ignored,
/// `#` comments and blank lines skipped), time (column `time_col`) increasing.
pub fn parse_table(
    text: &str,
    file: &str,
    cols: usize,
    time_col: usize,
) -> Result<Vec<Vec<f64>>, ImportError> {
    let mut out: Vec<Vec<f64>> = Vec::new();
    let err = |line: usize, what: String| ImportError {
        file: format!("{file}:{line}"),
        what,
    };
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .collect();
        if f.len() < cols {
            return Err(err(
                i + 1,
                format!("{} fields, expected {cols} (a truncated line?)", f.len()),
            ));
        }
        let v: Vec<f64> = f[..cols]
            .iter()
            .enumerate()
            .map(|(k, s)| {
                s.parse::<f64>().map_err(|_| {
                    err(
                        i + 1,
                        format!(
                            "field {} `{}` is not a number",
                            k + 1,
                            crate::policy::clip(s)
                        ),
                    )
                })
            })
            .collect::<Result<_, _>>()?;
        if let Some(k) = v.iter().position(|x| !x.is_finite()) {
            return Err(err(i + 1, format!("field {} is not finite", k + 1)));
        }
        if let Some(prev) = out.last()
            && v[time_col] <= prev[time_col]
        {
            return Err(err(
                i + 1,
                format!(
                    "time {} does not increase (previous {})",
                    v[time_col], prev[time_col]
                ),
            ));
        }
        out.push(v);
    }
    if out.is_empty() {
        return Err(ImportError {
            file: file.into(),
            what: "no data lines".into(),
        });
    }
    Ok(out)
}

/// IMU rows: time, dtheta (3), dv (3).
pub fn read_imu(text: &str, file: &str) -> Result<Vec<Vec<f64>>, ImportError> {
    let rows = parse_table(text, file, 7, 0)?;
    // Rates where increments belong is a unit mistake of the file (fatal); an isolated absurd
    // row (at most 1 % of them) is an outlier the estimator refuses, counts and bridges
    // (`crate::policy`).
    let bad: Vec<usize> = (1..rows.len())
        .filter(|&i| rows[i][1..4].iter().any(|x| x.abs() > std::f64::consts::PI))
        .collect();
    if !bad.is_empty() && bad.len() * 100 > rows.len() {
        let i = bad[0];
        return Err(ImportError {
            file: file.into(),
            what: format!(
                "{} of {} data lines have an angle increment above pi rad (rates instead of increments?), the first data line {} at t = {}",
                bad.len(),
                rows.len(),
                i + 1,
                rows[i][0]
            ),
        });
    }
    Ok(rows)
}

/// Smallest sigma of a position fix accepted at import [m]: far below it the filter's update
/// is no longer well conditioned (a sigma of 1e-300 m ended the estimate with a covariance not
/// positive definite); static RTK tools print formal sigmas down to a few 0.1 mm.
pub const MIN_FIX_SIGMA_M: f64 = 1e-4;
/// Largest sigma of a position fix accepted at import [m] (a fix that says nothing).
pub const MAX_FIX_SIGMA_M: f64 = 1e6;

/// A position fix's sigma within [`MIN_FIX_SIGMA_M`] .. [`MAX_FIX_SIGMA_M`].
pub fn fix_sigma_ok(s: f64) -> bool {
    (MIN_FIX_SIGMA_M..=MAX_FIX_SIGMA_M).contains(&s)
}

/// The length of a GNSS row with velocity: time, lat, lon, h, three position sigmas, then
/// v north, east, down [m/s] and its sigma [m/s] (the CSV mapping's velocity columns).
pub const VELOCITY_ROW: usize = 11;

/// GNSS rows: time, lat [deg], lon [deg], h, sigma n, e, vertical.
pub fn read_gnss(text: &str, file: &str) -> Result<Vec<Vec<f64>>, ImportError> {
    let rows = parse_table(text, file, 7, 0)?;
    if let Some(r) = rows.iter().find(|r| {
        r[1].abs() > 90.0 || r[2].abs() > 360.0 || r[4..7].iter().any(|&s| !fix_sigma_ok(s))
    }) {
        return Err(ImportError {
            file: file.into(),
            what: format!(
                "at t = {}: latitude beyond +-90 deg, longitude beyond 360 deg, or a sigma outside {MIN_FIX_SIGMA_M} .. {MAX_FIX_SIGMA_M} m",
                r[0]
            ),
        });
    }
    check_heights(&rows, 3, file)?;
    Ok(rows)
}

/// Truth rows (`.nav`): week, time, lat, lon [deg], h, v n, e, d, roll, pitch, yaw [deg].
pub fn read_nav(text: &str, file: &str) -> Result<Vec<Vec<f64>>, ImportError> {
    let rows = parse_table(text, file, 11, 1)?;
    if let Some(r) = rows
        .iter()
        .find(|r| r[2].abs() > 90.0 || r[3].abs() > 360.0)
    {
        return Err(ImportError {
            file: file.into(),
            what: format!(
                "at t = {}: latitude beyond +-90 deg or longitude beyond 360 deg",
                r[1]
            ),
        });
    }
    check_heights(&rows, 4, file)?;
    Ok(rows)
}

/// Heights (column `col`) within the supported range.
fn check_heights(rows: &[Vec<f64>], col: usize, file: &str) -> Result<(), ImportError> {
    use crate::earth::{MAX_HEIGHT, MIN_HEIGHT};
    if let Some(r) = rows
        .iter()
        .find(|r| !(MIN_HEIGHT..=MAX_HEIGHT).contains(&r[col]))
    {
        return Err(ImportError {
            file: file.into(),
            what: format!(
                "height {} m is outside [{MIN_HEIGHT}, {MAX_HEIGHT}] m",
                r[col]
            ),
        });
    }
    Ok(())
}

/// The dataset records: increments as given, fixes with their own sigmas (horizontal: the
/// larger of north and east), the antenna lever arm given; rows with velocity
/// ([`VELOCITY_ROW`]) add a `gnss-velocity` sensor at the same antenna.
pub fn records(
    imu: &[Vec<f64>],
    gnss: &[Vec<f64>],
    lever_arm_b: Vector3<f64>,
) -> (Vec<SensorInfo>, Vec<Record>) {
    let mut sensors = vec![SensorInfo {
        name: "gnss".into(),
        kind: SensorKind::Position,
        lever_arm_b,
        transponder_e: None,
    }];
    let velocity = gnss.iter().any(|r| r.len() >= VELOCITY_ROW);
    if velocity {
        sensors.push(SensorInfo {
            name: "gnss-velocity".into(),
            kind: SensorKind::Velocity,
            lever_arm_b,
            transponder_e: None,
        });
    }
    let t0 = imu[0][0];
    let mut fixes = gnss.iter().filter(|r| r[0] >= t0).flat_map(|r| {
        let position = Measurement {
            sensor: 0,
            t: r[0] - t0,
            value: MeasValue::Position {
                n_e: n_from_lat_lon(r[1].to_radians(), r[2].to_radians()).into_vector(),
                h: r[3],
                sigma_horizontal_m: r[4].max(r[5]),
                sigma_height_m: Some(r[6]),
            },
        };
        let velocity = (r.len() >= VELOCITY_ROW).then(|| Measurement {
            sensor: 1,
            t: r[0] - t0,
            value: MeasValue::Velocity {
                v_n: Vector3::new(r[7], r[8], r[9]),
                sigma_horizontal_mps: r[10],
                sigma_vertical_mps: r[10],
            },
        });
        std::iter::once(position).chain(velocity)
    });
    let mut pending = fixes.next();
    let mut out = Vec::new();
    for k in 1..imu.len() {
        let t = imu[k][0] - t0;
        while let Some(m) = pending.filter(|m| m.t < t) {
            out.push(Record::Measurement(m));
            pending = fixes.next();
        }
        let dt = imu[k][0] - imu[k - 1][0];
        let inc = ImuIncrement {
            dtheta_ib_b: Vec3::new(imu[k][1], imu[k][2], imu[k][3]),
            dv_ib_b: Vec3::new(imu[k][4], imu[k][5], imu[k][6]),
            dt,
        };
        out.push(Record::Imu(ImuSample { t, inc }));
    }
    if let Some(m) = pending {
        out.push(Record::Measurement(m));
    }
    out.extend(fixes.map(Record::Measurement));
    (sensors, out)
}
