//! Preprocessing of a dataset before estimation (NavLab's "Preproc"): unit conversion, time
//! offsets between sensors, sensor misalignment, lever arms, wild-point removal with robust
//! statistics, and decimation. Every step is logged, and every record a step drops or changes
//! is listed, so that nothing is dropped silently.
//!
//! The steps run in a fixed order (units, time offsets, misalignment, lever arms, wild points,
//! decimation), each only where the configuration asks for it:
//!
//! ```toml
//! [imu]
//! misalignment_deg = [0.0, 0.0, 1.5]   # roll, pitch, yaw of the IMU axes in the body axes
//! decimate = 2                         # sum every 2 increments into one
//! wild_points = { window = 21, threshold = 10.0 }   # replace spikes (off unless given)
//!
//! [[sensor]]
//! name = "depth"                        # a sensor of the dataset
//! unit = "ft"                           # values (and sigmas) were in feet: convert to m
//! time_offset_s = -0.12                 # added to the sensor's time stamps
//! lever_arm_b_m = [0.5, 0.0, 0.2]       # set in the measurement model
//! misalignment_deg = [0.0, 0.0, 45.0]   # DVL: its axes in the body axes
//! wild_points = { window = 11, threshold = 5.0 }
//! min_interval_s = 1.0                  # decimate: keep one measurement per second
//! ```
//!
//! Wild points: each measurement is compared with a robust local line through its neighbours
//! (the `window - 1` nearest in the sensor's series, itself left out): the Theil-Sen slope (the
//! median of pairwise slopes) and the median intercept. It is removed when its residual
//! exceeds `threshold` times the larger of the neighbours' robust spread (1.4826 x the median
//! absolute residual) and its own sigma. Positions are tested in north, east and (when
//! measured) height, headings on the circle. IMU spikes are replaced by the local median rate
//! (an increment cannot be dropped without losing the motion), each listed.

use crate::dataset::DatasetHeader;
use crate::dataset::records::{ImuSample, MeasValue, Record, SensorKind};
use crate::earth::Ellipsoid;
use crate::frames::Vec3;
use crate::nvector::delta_n;
use crate::rotation::Euler;
use crate::sim::sensors::wrap_pi;
use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

/// The preprocessing configuration (TOML; see the module documentation).
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PreprocConfig {
    /// IMU steps.
    #[serde(default)]
    pub imu: ImuSteps,
    /// Per-sensor steps.
    #[serde(default)]
    pub sensor: Vec<SensorSteps>,
}

/// Steps on the IMU stream.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ImuSteps {
    /// Roll, pitch, yaw [deg] of the IMU axes relative to the body axes; the increments are
    /// rotated into the body axes.
    pub misalignment_deg: Option<[f64; 3]>,
    /// Sum every `decimate` increments into one.
    pub decimate: Option<u32>,
    /// Spike replacement.
    pub wild_points: Option<WildPoints>,
}

/// Steps on one aiding sensor.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorSteps {
    /// The dataset's sensor name.
    pub name: String,
    /// The unit the values and sigmas are in (converted to SI): `ft`, `cm`, `mm`, `km` for
    /// lengths and positions' heights, `knot`, `ft/s`, `cm/s` for DVL velocities, `deg` for
    /// headings.
    pub unit: Option<String>,
    /// Added to the time stamps [s].
    pub time_offset_s: Option<f64>,
    /// Lever arm of the sensor in B [m], set in the measurement model.
    pub lever_arm_b_m: Option<[f64; 3]>,
    /// DVL only: roll, pitch, yaw [deg] of the DVL axes relative to the body axes.
    pub misalignment_deg: Option<[f64; 3]>,
    /// Wild-point removal.
    pub wild_points: Option<WildPoints>,
    /// Decimation: keep a measurement only when at least this long after the last kept [s].
    pub min_interval_s: Option<f64>,
}

/// Wild-point test settings.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WildPoints {
    /// Neighbourhood size (odd, at least 5).
    #[serde(default = "default_window")]
    pub window: usize,
    /// Rejection threshold in robust sigmas.
    #[serde(default = "default_threshold")]
    pub threshold: f64,
}

fn default_window() -> usize {
    11
}
fn default_threshold() -> f64 {
    5.0
}

/// A record a step dropped or changed.
#[derive(Clone, Debug, PartialEq)]
pub struct Change {
    /// Time of the record when the step ran (after any time offset) [s].
    pub t: f64,
    /// `imu` or the sensor name.
    pub stream: String,
    /// The step.
    pub step: &'static str,
    /// `removed` or `replaced`.
    pub action: &'static str,
    /// Why (residual and bound, or the decimation).
    pub why: String,
}

/// What preprocessing did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report {
    /// One line per step that ran, with its counts.
    pub steps: Vec<String>,
    /// Every record dropped or changed.
    pub changes: Vec<Change>,
}

/// A configuration error, naming the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: {what}")]
pub struct PreprocError {
    /// The configuration field (e.g. `sensor[1].unit`).
    pub field: String,
    /// What is wrong.
    pub what: String,
}

fn bad(field: impl Into<String>, what: impl Into<String>) -> PreprocError {
    PreprocError {
        field: field.into(),
        what: what.into(),
    }
}

/// Parse a configuration; errors name the line and field.
pub fn parse_config(text: &str, file: &str) -> Result<PreprocConfig, PreprocError> {
    toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        bad(
            match line {
                Some(l) => format!("{file}:{l}"),
                None => file.to_owned(),
            },
            crate::policy::clip(e.message().trim()).into_owned(),
        )
    })
}

fn rot_of(deg: [f64; 3], field: &str) -> Result<Matrix3<f64>, PreprocError> {
    if deg.iter().any(|x| !x.is_finite() || x.abs() > 360.0) {
        return Err(bad(field, "three finite angles within 360 deg expected"));
    }
    Ok(Euler::from_deg(deg[0], deg[1], deg[2]).to_dcm())
}

fn unit_factor(unit: &str, kind: SensorKind, field: &str) -> Result<f64, PreprocError> {
    let length = match unit {
        "m" => Some(1.0),
        "ft" => Some(0.3048),
        "cm" => Some(0.01),
        "mm" => Some(0.001),
        "km" => Some(1000.0),
        _ => None,
    };
    let speed = match unit {
        "m/s" => Some(1.0),
        "knot" => Some(1852.0 / 3600.0),
        "ft/s" => Some(0.3048),
        "cm/s" => Some(0.01),
        _ => None,
    };
    let angle = match unit {
        "rad" => Some(1.0),
        "deg" => Some(std::f64::consts::PI / 180.0),
        _ => None,
    };
    let f = match kind {
        SensorKind::Depth | SensorKind::Height | SensorKind::Range | SensorKind::Position => length,
        SensorKind::Dvl | SensorKind::Velocity | SensorKind::Nhc | SensorKind::Odometer => speed,
        SensorKind::Heading => angle,
        SensorKind::Zupt | SensorKind::Zaru => None,
    };
    f.ok_or_else(|| {
        bad(
            field,
            format!(
                "unit `{unit}` does not apply to a {} sensor (lengths: m, ft, cm, mm, km; DVL, velocity, NHC, odometer: m/s, knot, ft/s, cm/s; heading: rad, deg)",
                kind.name()
            ),
        )
    })
}

/// Run the configured steps over a dataset's header and records (in time order).
pub fn preprocess(
    header: &DatasetHeader,
    mut records: Vec<Record>,
    cfg: &PreprocConfig,
) -> Result<(DatasetHeader, Vec<Record>, Report), PreprocError> {
    let mut header = header.clone();
    let mut report = Report::default();
    // Resolve the sensors first, so that a bad name fails before any work.
    let mut steps: Vec<(usize, &SensorSteps)> = Vec::new();
    for (k, s) in cfg.sensor.iter().enumerate() {
        let i = header
            .sensors
            .iter()
            .position(|x| x.name == s.name)
            .ok_or_else(|| {
                bad(
                    format!("sensor[{k}].name"),
                    format!(
                        "no sensor `{}` in the dataset (it has: {})",
                        s.name,
                        header
                            .sensors
                            .iter()
                            .map(|x| x.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?;
        if steps.iter().any(|(j, _)| *j == i) {
            return Err(bad(
                format!("sensor[{k}].name"),
                format!("`{}` appears twice", s.name),
            ));
        }
        steps.push((i, s));
    }
    let count = |records: &[Record], i: usize| {
        records
            .iter()
            .filter(|r| matches!(r, Record::Measurement(m) if m.sensor as usize == i))
            .count()
    };

    // 1. Units.
    for &(i, s) in &steps {
        let Some(unit) = &s.unit else { continue };
        let kind = header.sensors[i].kind;
        let f = unit_factor(unit, kind, &format!("sensor `{}`.unit", s.name))?;
        for r in records.iter_mut() {
            if let Record::Measurement(m) = r
                && m.sensor as usize == i
            {
                scale_value(&mut m.value, f);
            }
        }
        report.steps.push(format!(
            "units: {} values and sigmas from {unit} to SI (x {f}), {} measurements",
            s.name,
            count(&records, i)
        ));
    }
    // 2. Time offsets (then back into time order; the order within a time is kept).
    let mut shifted = false;
    for &(i, s) in &steps {
        let Some(dt) = s.time_offset_s else { continue };
        if !dt.is_finite() || dt.abs() > 3600.0 {
            return Err(bad(
                format!("sensor `{}`.time_offset_s", s.name),
                "a finite offset within an hour expected",
            ));
        }
        for r in records.iter_mut() {
            if let Record::Measurement(m) = r
                && m.sensor as usize == i
            {
                m.t += dt;
            }
        }
        shifted = true;
        report.steps.push(format!(
            "time offset: {} stamps {dt:+} s, {} measurements",
            s.name,
            count(&records, i)
        ));
    }
    if shifted {
        records.sort_by(|a, b| a.t().total_cmp(&b.t()));
    }
    // 3. Misalignment.
    if let Some(deg) = cfg.imu.misalignment_deg {
        let c_bi = rot_of(deg, "imu.misalignment_deg")?;
        let mut n = 0;
        for r in records.iter_mut() {
            if let Record::Imu(s) = r {
                s.inc.dtheta_ib_b = Vec3::from_vector(c_bi * s.inc.dtheta_ib_b.vector());
                s.inc.dv_ib_b = Vec3::from_vector(c_bi * s.inc.dv_ib_b.vector());
                n += 1;
            }
        }
        report.steps.push(format!(
            "misalignment: IMU increments rotated into the body axes (roll {}, pitch {}, yaw {} deg), {n} samples",
            deg[0], deg[1], deg[2]
        ));
    }
    for &(i, s) in &steps {
        let Some(deg) = s.misalignment_deg else {
            continue;
        };
        let field = format!("sensor `{}`.misalignment_deg", s.name);
        if header.sensors[i].kind != SensorKind::Dvl {
            return Err(bad(field, "applies to a DVL only"));
        }
        let c = rot_of(deg, &field)?;
        for r in records.iter_mut() {
            if let Record::Measurement(m) = r
                && m.sensor as usize == i
                && let MeasValue::Dvl { v_b, .. } = &mut m.value
            {
                *v_b = c * *v_b;
            }
        }
        report.steps.push(format!(
            "misalignment: {} velocities rotated into the body axes (roll {}, pitch {}, yaw {} deg), {} measurements",
            s.name,
            deg[0],
            deg[1],
            deg[2],
            count(&records, i)
        ));
    }
    // 4. Lever arms (in the model: the header's sensor and the stored scenario's).
    for &(i, s) in &steps {
        let Some(l) = s.lever_arm_b_m else { continue };
        let field = format!("sensor `{}`.lever_arm_b_m", s.name);
        if l.iter().any(|x| !x.is_finite() || x.abs() > 1000.0) {
            return Err(bad(field, "three finite lengths within 1 km expected"));
        }
        let old = header.sensors[i].lever_arm_b;
        header.sensors[i].lever_arm_b = Vector3::from(l);
        if let Some(text) = &header.scenario_toml {
            header.scenario_toml = Some(set_scenario_lever_arm(text, &s.name, l, &field)?);
        }
        report.steps.push(format!(
            "lever arm: {} set to [{}, {}, {}] m in the model (was [{}, {}, {}])",
            s.name, l[0], l[1], l[2], old.x, old.y, old.z
        ));
    }
    // 5. Wild points.
    if let Some(w) = cfg.imu.wild_points {
        check_wild(&w, "imu.wild_points")?;
        let n = imu_spikes(&mut records, &w, &mut report.changes);
        report.steps.push(format!(
            "wild points: IMU, window {}, threshold {}: {n} samples replaced by the local median",
            w.window, w.threshold
        ));
    }
    for &(i, s) in &steps {
        let Some(w) = s.wild_points else { continue };
        check_wild(&w, &format!("sensor `{}`.wild_points", s.name))?;
        let before = count(&records, i);
        let drop = wild_measurements(&records, i, &w);
        for &(k, ref why) in &drop {
            report.changes.push(Change {
                t: records[k].t(),
                stream: s.name.clone(),
                step: "wild points",
                action: "removed",
                why: why.clone(),
            });
        }
        let set: std::collections::HashSet<usize> = drop.iter().map(|d| d.0).collect();
        let mut k = 0;
        records.retain(|_| {
            k += 1;
            !set.contains(&(k - 1))
        });
        report.steps.push(format!(
            "wild points: {}, window {}, threshold {}: {} of {before} removed",
            s.name,
            w.window,
            w.threshold,
            drop.len()
        ));
    }
    // 6. Decimation.
    if let Some(n) = cfg.imu.decimate {
        if n == 0 || n > 1000 {
            return Err(bad("imu.decimate", "a factor from 1 to 1000 expected"));
        }
        if n > 1 {
            let before = records
                .iter()
                .filter(|r| matches!(r, Record::Imu(_)))
                .count();
            records = decimate_imu(records, n as usize);
            let after = records
                .iter()
                .filter(|r| matches!(r, Record::Imu(_)))
                .count();
            header.imu_rate_hz /= n as f64;
            if let Some(text) = &header.scenario_toml {
                header.scenario_toml = Some(set_scenario_imu_rate(text, header.imu_rate_hz)?);
            }
            report.steps.push(format!(
                "decimation: IMU by {n}, {before} samples summed into {after} ({} Hz); coning within each sum is not kept",
                header.imu_rate_hz
            ));
        }
    }
    for &(i, s) in &steps {
        let Some(dt) = s.min_interval_s else { continue };
        if !(dt.is_finite() && dt > 0.0) {
            return Err(bad(
                format!("sensor `{}`.min_interval_s", s.name),
                "a positive interval expected",
            ));
        }
        let before = count(&records, i);
        let mut last = f64::NEG_INFINITY;
        let mut changes = Vec::new();
        records.retain(|r| match r {
            Record::Measurement(m) if m.sensor as usize == i => {
                if m.t - last >= dt - 1e-9 {
                    last = m.t;
                    true
                } else {
                    changes.push(Change {
                        t: m.t,
                        stream: s.name.clone(),
                        step: "decimation",
                        action: "removed",
                        why: format!("{:.3} s after the last kept", m.t - last),
                    });
                    false
                }
            }
            _ => true,
        });
        report.steps.push(format!(
            "decimation: {} to at least {dt} s apart, {} of {before} removed",
            s.name,
            changes.len()
        ));
        report.changes.extend(changes);
    }
    Ok((header, records, report))
}

fn check_wild(w: &WildPoints, field: &str) -> Result<(), PreprocError> {
    if w.window < 5 || w.window.is_multiple_of(2) || w.window > 1001 {
        return Err(bad(
            format!("{field}.window"),
            "an odd neighbourhood size from 5 to 1001 expected",
        ));
    }
    if !(w.threshold.is_finite() && w.threshold >= 2.0) {
        return Err(bad(
            format!("{field}.threshold"),
            "a threshold of at least 2 robust sigmas expected",
        ));
    }
    Ok(())
}

fn scale_value(v: &mut MeasValue, f: f64) {
    match v {
        MeasValue::Position {
            h,
            sigma_horizontal_m,
            sigma_height_m,
            ..
        } => {
            // The n-vector has no unit; the height and the sigmas do.
            *h *= f;
            *sigma_horizontal_m *= f;
            if let Some(s) = sigma_height_m {
                *s *= f;
            }
        }
        MeasValue::Depth { depth_m, sigma_m } => {
            *depth_m *= f;
            *sigma_m *= f;
        }
        MeasValue::Height { h_m, sigma_m } => {
            *h_m *= f;
            *sigma_m *= f;
        }
        MeasValue::Range { range_m, sigma_m } => {
            *range_m *= f;
            *sigma_m *= f;
        }
        MeasValue::Dvl { v_b, sigma_mps } => {
            *v_b *= f;
            *sigma_mps *= f;
        }
        MeasValue::Heading {
            heading_rad,
            sigma_rad,
        } => {
            *heading_rad = wrap_pi(*heading_rad * f);
            *sigma_rad *= f;
        }
        MeasValue::Velocity {
            v_n,
            sigma_horizontal_mps,
            sigma_vertical_mps,
        } => {
            *v_n *= f;
            *sigma_horizontal_mps *= f;
            *sigma_vertical_mps *= f;
        }
        MeasValue::Nhc {
            lateral_mps,
            vertical_mps,
            sigma_mps,
        } => {
            *lateral_mps *= f;
            *vertical_mps *= f;
            *sigma_mps *= f;
        }
        MeasValue::Odometer {
            speed_mps,
            sigma_mps,
        } => {
            *speed_mps *= f;
            *sigma_mps *= f;
        }
        MeasValue::Zupt { .. } | MeasValue::Zaru { .. } => {}
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if !n.is_multiple_of(2) {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The neighbours of `k` in a series of `n` (`window - 1` of them, `k` left out).
fn neighbours(k: usize, n: usize, window: usize) -> Vec<usize> {
    let half = window / 2;
    let lo = k.saturating_sub(half).min(n.saturating_sub(window));
    let hi = (lo + window).min(n);
    (lo..hi).filter(|&j| j != k).collect()
}

/// Residual of `y[k]` from the Theil-Sen line through its neighbours, and their robust spread.
fn line_residual(t: &[f64], y: &[f64], k: usize, nb: &[usize]) -> (f64, f64) {
    let mut slopes = Vec::with_capacity(nb.len() * nb.len() / 2);
    for (a, &i) in nb.iter().enumerate() {
        for &j in &nb[a + 1..] {
            if t[j] != t[i] {
                slopes.push((y[j] - y[i]) / (t[j] - t[i]));
            }
        }
    }
    let slope = if slopes.is_empty() {
        0.0
    } else {
        median(&mut slopes)
    };
    let mut icpt: Vec<f64> = nb.iter().map(|&j| y[j] - slope * (t[j] - t[k])).collect();
    let c = median(&mut icpt);
    let mut dev: Vec<f64> = nb
        .iter()
        .map(|&j| (y[j] - c - slope * (t[j] - t[k])).abs())
        .collect();
    (y[k] - c, 1.4826 * median(&mut dev))
}

/// Indices (in `records`) of sensor `i`'s wild points, with the reason.
fn wild_measurements(records: &[Record], i: usize, w: &WildPoints) -> Vec<(usize, String)> {
    let idx: Vec<usize> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| matches!(r, Record::Measurement(m) if m.sensor as usize == i))
        .map(|(k, _)| k)
        .collect();
    if idx.len() < w.window {
        return Vec::new();
    }
    let meas = |k: usize| match &records[idx[k]] {
        Record::Measurement(m) => *m,
        _ => unreachable!("indices of measurements"),
    };
    let t: Vec<f64> = (0..idx.len()).map(|k| meas(k).t).collect();
    // Components, each with its sigma: (name, values, sigmas).
    let first = meas(0).value;
    let mut comps: Vec<(&'static str, Vec<f64>, Vec<f64>)> = Vec::new();
    match first {
        MeasValue::Position { n_e, .. } => {
            let (mut no, mut ea, mut he, mut sh, mut sv) = (vec![], vec![], vec![], vec![], vec![]);
            for k in 0..idx.len() {
                if let MeasValue::Position {
                    n_e: n,
                    h,
                    sigma_horizontal_m,
                    sigma_height_m,
                } = meas(k).value
                {
                    let d = delta_n(
                        &Vec3::from_vector(n_e),
                        0.0,
                        &Vec3::from_vector(n),
                        0.0,
                        &Ellipsoid::WGS84,
                    );
                    no.push(d.get(0));
                    ea.push(d.get(1));
                    he.push(h);
                    sh.push(sigma_horizontal_m);
                    sv.push(sigma_height_m.unwrap_or(f64::INFINITY));
                }
            }
            comps.push(("north", no, sh.clone()));
            comps.push(("east", ea, sh));
            comps.push(("height", he, sv));
        }
        MeasValue::Dvl { .. } => {
            for (a, name) in ["x", "y", "z"].into_iter().enumerate() {
                let (v, s): (Vec<f64>, Vec<f64>) = (0..idx.len())
                    .map(|k| match meas(k).value {
                        MeasValue::Dvl { v_b, sigma_mps } => (v_b[a], sigma_mps),
                        _ => unreachable!("one kind per sensor"),
                    })
                    .unzip();
                comps.push((name, v, s));
            }
        }
        MeasValue::Heading { .. } => {
            // Unwrapped along the series, so that the line fit sees no jumps of 2 pi.
            let mut v = Vec::with_capacity(idx.len());
            let mut s = Vec::with_capacity(idx.len());
            for k in 0..idx.len() {
                if let MeasValue::Heading {
                    heading_rad,
                    sigma_rad,
                } = meas(k).value
                {
                    let x = match v.last() {
                        Some(&p) => p + wrap_pi(heading_rad - p),
                        None => heading_rad,
                    };
                    v.push(x);
                    s.push(sigma_rad);
                }
            }
            comps.push(("heading", v, s));
        }
        MeasValue::Velocity { .. } => {
            for (a, name) in ["north", "east", "down"].into_iter().enumerate() {
                let (v, s): (Vec<f64>, Vec<f64>) = (0..idx.len())
                    .map(|k| match meas(k).value {
                        MeasValue::Velocity {
                            v_n,
                            sigma_horizontal_mps,
                            sigma_vertical_mps,
                        } => (
                            v_n[a],
                            if a < 2 {
                                sigma_horizontal_mps
                            } else {
                                sigma_vertical_mps
                            },
                        ),
                        _ => unreachable!("one kind per sensor"),
                    })
                    .unzip();
                comps.push((name, v, s));
            }
        }
        MeasValue::Depth { .. }
        | MeasValue::Height { .. }
        | MeasValue::Range { .. }
        | MeasValue::Odometer { .. } => {
            let (v, s): (Vec<f64>, Vec<f64>) = (0..idx.len())
                .map(|k| match meas(k).value {
                    MeasValue::Depth { depth_m, sigma_m } => (depth_m, sigma_m),
                    MeasValue::Height { h_m, sigma_m } => (h_m, sigma_m),
                    MeasValue::Range { range_m, sigma_m } => (range_m, sigma_m),
                    MeasValue::Odometer {
                        speed_mps,
                        sigma_mps,
                    } => (speed_mps, sigma_mps),
                    _ => unreachable!("one kind per sensor"),
                })
                .unzip();
            comps.push(("value", v, s));
        }
        // Constraints: nothing to compare with a neighbour.
        MeasValue::Zupt { .. } | MeasValue::Nhc { .. } | MeasValue::Zaru { .. } => {
            return Vec::new();
        }
    }
    let mut out = Vec::new();
    for k in 0..idx.len() {
        let nb = neighbours(k, idx.len(), w.window);
        for (name, y, sig) in &comps {
            if !sig[k].is_finite() {
                continue;
            }
            let (r, spread) = line_residual(&t, y, k, &nb);
            let bound = w.threshold * spread.max(sig[k]);
            if r.abs() > bound {
                out.push((
                    idx[k],
                    format!("{name} residual {r:.4} beyond {bound:.4} (robust spread {spread:.4}, sigma {})", sig[k]),
                ));
                break;
            }
        }
    }
    out
}

/// Replace IMU spikes (per axis of rate and specific force) by the local median.
fn imu_spikes(records: &mut [Record], w: &WildPoints, changes: &mut Vec<Change>) -> usize {
    let idx: Vec<usize> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| matches!(r, Record::Imu(_)))
        .map(|(k, _)| k)
        .collect();
    if idx.len() < w.window {
        return 0;
    }
    let sample = |records: &[Record], k: usize| match &records[idx[k]] {
        Record::Imu(s) => *s,
        _ => unreachable!("indices of IMU samples"),
    };
    let samples: Vec<ImuSample> = (0..idx.len()).map(|k| sample(records, k)).collect();
    let rate = |s: &ImuSample, c: usize| {
        if c < 3 {
            s.inc.dtheta_ib_b.get(c) / s.inc.dt
        } else {
            s.inc.dv_ib_b.get(c - 3) / s.inc.dt
        }
    };
    let mut n = 0;
    for k in 0..idx.len() {
        let nb = neighbours(k, idx.len(), w.window);
        let mut fixed = samples[k];
        let mut why = Vec::new();
        for c in 0..6 {
            let mut v: Vec<f64> = nb.iter().map(|&j| rate(&samples[j], c)).collect();
            let med = median(&mut v);
            let mut dev: Vec<f64> = nb
                .iter()
                .map(|&j| (rate(&samples[j], c) - med).abs())
                .collect();
            // A floor so that quantised, nearly constant data do not turn noise into spikes.
            let spread = (1.4826 * median(&mut dev)).max(1e-9 + 1e-6 * med.abs());
            let x = rate(&samples[k], c);
            if (x - med).abs() > w.threshold * spread {
                let dt = fixed.inc.dt;
                if c < 3 {
                    let mut d = fixed.inc.dtheta_ib_b.into_vector();
                    d[c] = med * dt;
                    fixed.inc.dtheta_ib_b = Vec3::from_vector(d);
                } else {
                    let mut d = fixed.inc.dv_ib_b.into_vector();
                    d[c - 3] = med * dt;
                    fixed.inc.dv_ib_b = Vec3::from_vector(d);
                }
                let axis = [
                    "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z",
                ][c];
                why.push(format!(
                    "{axis} {x:.6} vs median {med:.6} (spread {spread:.3e})"
                ));
            }
        }
        if !why.is_empty() {
            records[idx[k]] = Record::Imu(fixed);
            changes.push(Change {
                t: fixed.t,
                stream: "imu".into(),
                step: "wild points",
                action: "replaced",
                why: why.join("; "),
            });
            n += 1;
        }
    }
    n
}

/// Sum every `n` IMU increments into one (a trailing partial group is summed too); other
/// records keep their place. The records must be in time order.
fn decimate_imu(records: Vec<Record>, n: usize) -> Vec<Record> {
    let mut out = Vec::with_capacity(records.len() / n + 16);
    let mut acc: Option<(ImuSample, usize)> = None;
    for r in records {
        match r {
            Record::Imu(s) => {
                let (a, k) = acc.take().map_or((s, 1), |(mut a, k)| {
                    a.inc.dtheta_ib_b =
                        Vec3::from_vector(a.inc.dtheta_ib_b.vector() + s.inc.dtheta_ib_b.vector());
                    a.inc.dv_ib_b =
                        Vec3::from_vector(a.inc.dv_ib_b.vector() + s.inc.dv_ib_b.vector());
                    a.inc.dt += s.inc.dt;
                    a.t = s.t;
                    (a, k + 1)
                });
                if k == n {
                    out.push(Record::Imu(a));
                } else {
                    acc = Some((a, k));
                }
            }
            // A record inside a group comes out before the group's sum, which ends at the
            // group's last sample: time order is kept.
            other => out.push(other),
        }
    }
    if let Some((a, _)) = acc {
        out.push(Record::Imu(a));
    }
    out
}

fn scenario_table(text: &str) -> Result<toml::Table, PreprocError> {
    text.parse::<toml::Table>()
        .map_err(|e| bad("the dataset's stored scenario", e.message().to_owned()))
}

fn set_scenario_lever_arm(
    text: &str,
    name: &str,
    l: [f64; 3],
    field: &str,
) -> Result<String, PreprocError> {
    let mut t = scenario_table(text)?;
    let sensors = t
        .get_mut("sensor")
        .and_then(|s| s.as_array_mut())
        .ok_or_else(|| bad(field, "the stored scenario has no [[sensor]] list"))?;
    let s = sensors
        .iter_mut()
        .filter_map(|s| s.as_table_mut())
        .find(|s| s.get("name").and_then(|n| n.as_str()) == Some(name))
        .ok_or_else(|| bad(field, format!("the stored scenario has no sensor `{name}`")))?;
    s.insert(
        "lever_arm_b_m".into(),
        toml::Value::Array(l.iter().map(|&x| toml::Value::Float(x)).collect()),
    );
    Ok(toml::to_string(&t).expect("a table serialises"))
}

fn set_scenario_imu_rate(text: &str, rate: f64) -> Result<String, PreprocError> {
    let mut t = scenario_table(text)?;
    if let Some(imu) = t.get_mut("imu").and_then(|s| s.as_table_mut()) {
        imu.insert("rate_hz".into(), toml::Value::Float(rate));
    }
    Ok(toml::to_string(&t).expect("a table serialises"))
}
