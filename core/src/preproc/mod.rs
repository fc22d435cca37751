//! Preprocessing of a dataset before estimation (NavLab's "Preproc"): unit conversion, time
//! offsets between sensors, sensor misalignment, lever arms, wild-point removal with robust
//! statistics, and decimation. Every step is logged, and every record a step drops or changes
//! is listed, so that nothing is dropped silently.
//!
//! The steps run in a fixed order (units, time offsets, misalignment, lever arms, wild points,
//! decimation, standstill detection), each only where the configuration asks for it:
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
//!
//! [rest]                                # detect standstill, add ZARU measurements (see `rest`)
//! odometer = "odometer"                 # optional: its speed must be zero too
//! window_s = 1.0                        # also rate_hz = 10, sigma_deg_per_s = 0.01, name = "rest",
//!                                       # noise_factor = 1, gyro_limit_deg_per_s, accel_limit_mps2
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
use crate::rotation::wrap_pi;
use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

pub mod rest;
mod steps;
mod wild;

use wild::*;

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
    /// Standstill detection, adding a ZARU sensor (off unless given; see [`rest`]).
    pub rest: Option<rest::RestSteps>,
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

/// Run the configured steps over a dataset's header and records (in time order).
pub fn preprocess(
    header: &DatasetHeader,
    records: Vec<Record>,
    cfg: &PreprocConfig,
) -> Result<(DatasetHeader, Vec<Record>, Report), PreprocError> {
    // Resolve the sensors first, so that a bad name fails before any work.
    let sensors = resolve_sensors(header, cfg)?;
    let mut run = Run {
        header: header.clone(),
        records,
        report: Report::default(),
        sensors,
    };
    run.units()?;
    run.time_offsets()?;
    run.misalignment(&cfg.imu)?;
    run.lever_arms()?;
    run.wild_points(&cfg.imu)?;
    run.decimation(&cfg.imu)?;
    run.rest_detection(cfg.rest.as_ref())?;
    Ok((run.header, run.records, run.report))
}

/// One pass of the steps: the dataset as the steps so far have left it, what they did, and the
/// sensors the configuration names with their index in the dataset.
struct Run<'c> {
    header: DatasetHeader,
    records: Vec<Record>,
    report: Report,
    sensors: Vec<(usize, &'c SensorSteps)>,
}

/// The configuration's sensors with their dataset index; an unknown or repeated name is an
/// error naming its field.
fn resolve_sensors<'c>(
    header: &DatasetHeader,
    cfg: &'c PreprocConfig,
) -> Result<Vec<(usize, &'c SensorSteps)>, PreprocError> {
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
                        crate::policy::clip(&s.name),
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
    Ok(steps)
}

/// Measurements of sensor `i` in `records`.
fn count(records: &[Record], i: usize) -> usize {
    records
        .iter()
        .filter(|r| matches!(r, Record::Measurement(m) if m.sensor as usize == i))
        .count()
}
