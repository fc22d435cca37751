//! Scenario files: TOML read into raw structs (`deny_unknown_fields`, unit-named keys, every
//! validated value with its location), merged with a ready-made sensor specification where a
//! sensor names one (`spec = "dvl-600khz"`: the scenario's own keys win), then validated into
//! SI types. Every error names the file, the line and the key.
//!
//! An absent error term means that error is absent (zero); the keys that a sensor kind needs
//! (its sigma, its timing) must be given. The format is described, with every key, in
//! `config/scenarios/README.md`.

use std::collections::HashSet;
use std::fmt;

use nalgebra::Vector3;
use serde::Deserialize;
use toml::Spanned;

use crate::dataset::DatasetHeader;
use crate::dataset::records::{SensorInfo, SensorKind};
use crate::earth::{MAX_HEIGHT, MIN_HEIGHT};
use crate::nvector::Position;
use crate::rotation::Euler;
use crate::sim::sensors::{AidingModel, AidingSpec, ImuModel, Param, TriadErrors, WildPoint};
use crate::sim::timing::{RateInterval, Timing};
use crate::sim::trajectory::{Profile, Segment, TrajectorySpec};

mod checks;
mod raw;
mod sensors;

use checks::*;
pub(crate) use raw::SCENARIO_KEYS;
use raw::*;
use sensors::*;

/// Most measurement or IMU epochs a scenario may ask for in total (about 10 GB of records).
pub const MAX_EPOCHS: f64 = 1e9;
/// Highest rate a sensor or the IMU may have [Hz].
pub const MAX_RATE_HZ: f64 = crate::policy::MAX_RATE_HZ;
/// How far inside the supported height range a scenario must start [m]: the estimator's free
/// vertical channel drifts, and a state outside the range is refused.
pub const HEIGHT_MARGIN_M: f64 = 10_000.0;

const DEG_PER_H: f64 = core::f64::consts::PI / 180.0 / 3600.0;
const MG: f64 = 9.806_65e-3;

/// A scenario error, located in a file.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioError {
    /// The file the error is in.
    pub file: String,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// The key (dotted path) the error concerns.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(l) => write!(f, "{}:{}: `{}`: {}", self.file, l, self.key, self.message),
            None => write!(f, "{}: `{}`: {}", self.file, self.key, self.message),
        }
    }
}

impl std::error::Error for ScenarioError {}

/// A validated scenario, in SI units.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// Seed of every random stream.
    pub seed: u64,
    /// The trajectory.
    pub trajectory: TrajectorySpec,
    /// IMU rate [Hz].
    pub imu_rate_hz: f64,
    /// IMU error model.
    pub imu: ImuModel,
    /// Aiding sensors.
    pub sensors: Vec<AidingSpec>,
    /// Rate of `truth.csv` rows [Hz].
    pub truth_csv_rate_hz: f64,
    /// Largest RK4 step of the truth integration [s].
    pub max_substep_s: f64,
    /// IMU samples lost in delivery (the truth goes on; the estimator sees gaps).
    pub imu_loss: ImuLoss,
}

/// IMU samples the simulator leaves out of the record stream.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImuLoss {
    /// Runs of lost samples: the first sample at or after `t_s` [s] and the `samples` after
    /// it.
    pub dropouts: Vec<(f64, u64)>,
    /// Probability that any other sample is lost (independently, seeded) [-].
    pub loss_rate: f64,
}

/// A source text and its name, for locating errors.
#[derive(Clone, Copy, Debug)]
pub struct Source<'a> {
    /// Name shown in errors (a path, or `builtin:name`).
    pub file: &'a str,
    /// The TOML text.
    pub text: &'a str,
}

impl<'a> Source<'a> {
    /// The text `text`, named `file` in errors.
    pub fn new(file: &'a str, text: &'a str) -> Self {
        Self { file, text }
    }

    pub(crate) fn line(&self, span: core::ops::Range<usize>) -> usize {
        self.text[..span.start.min(self.text.len())]
            .bytes()
            .filter(|&b| b == b'\n')
            .count()
            + 1
    }
    /// The dotted key set on 1-based `line` (`key = value`), with the table whose header
    /// stands last before it (`[a.b]` then `c = 1` gives `a.b.c`); a header line gives its
    /// table. None past the end or on a line that is neither.
    pub(crate) fn key_at(&self, line: usize) -> Option<String> {
        let lines: Vec<&str> = self.text.lines().collect();
        let here = lines.get(line.checked_sub(1)?)?.trim();
        let header = |l: &str| {
            let l = l.trim();
            l.starts_with('[').then(|| {
                let name = l.split(']').next().unwrap_or("").trim_matches(['[', ' ']);
                name.to_owned()
            })
        };
        if let Some(h) = header(here) {
            return Some(h);
        }
        let (key, _) = here.split_once('=')?;
        let key = key.trim().trim_matches(['"', '\'']);
        if key.is_empty() || key.starts_with('#') {
            return None;
        }
        let table = lines[..line - 1].iter().rev().find_map(|l| header(l));
        Some(match table {
            Some(t) if !t.is_empty() => format!("{t}.{key}"),
            _ => key.to_owned(),
        })
    }

    fn loc(&self, span: core::ops::Range<usize>) -> Loc {
        Loc {
            file: self.file.to_owned(),
            line: Some(self.line(span)),
        }
    }
}

// ---------------------------------------------------------------------------------------------

/// Finds a ready-made sensor specification by name: returns its file name and text.
pub type SpecResolver<'r> = dyn Fn(&str) -> Option<(String, String)> + 'r;

impl Scenario {
    /// The header of data simulated from this scenario (whose text, if given, is stored).
    pub fn dataset_header(&self, text: Option<&str>) -> DatasetHeader {
        DatasetHeader {
            imu_rate_hz: self.imu_rate_hz,
            sensors: self.sensors.iter().map(|x| x.info.clone()).collect(),
            scenario_toml: text.map(str::to_owned),
            preprocessing: Vec::new(),
        }
    }

    /// Parse and validate a scenario. `resolve` finds the sensor specifications it names.
    pub fn parse(src: Source<'_>, resolve: &SpecResolver<'_>) -> Result<Scenario, ScenarioError> {
        let raw: RawScenario = parse_toml(&src)?;
        let file_loc = Loc {
            file: src.file.to_owned(),
            line: Some(1),
        };

        // Segments and duration.
        let mut segments = Vec::new();
        let mut total = 0.0;
        for (i, s) in raw.segment.into_iter().enumerate() {
            let s = s.into_inner();
            let key = |k: &str| format!("segment[{i}].{k}");
            let d = positive(&lift(Some(s.duration_s), &src).unwrap(), &key("duration_s"))?;
            let omega = match lift(s.omega_lb_b_deg_s, &src) {
                Some(p) => profile(
                    &p,
                    &key("omega_lb_b_deg_s"),
                    core::f64::consts::PI / 180.0,
                    d,
                )?,
                None => Profile::zero(),
            };
            let vdot = match lift(s.vdot_eb_b_mps2, &src) {
                Some(p) => profile(&p, &key("vdot_eb_b_mps2"), 1.0, d)?,
                None => Profile::zero(),
            };
            total += d;
            segments.push(Segment {
                duration: d,
                omega_lb_b: omega,
                vdot_eb_b: vdot,
            });
        }
        let duration = match lift(raw.duration_s, &src) {
            Some(d) => {
                let x = positive(&d, "duration_s")?;
                if x + 1e-9 < total {
                    return Err(d.at.err(
                        "duration_s",
                        format!("is shorter than the segments' total {total} s"),
                    ));
                }
                x
            }
            None if total > 0.0 => total,
            None => {
                return Err(file_loc.err("duration_s", "is required when there are no segments"));
            }
        };

        // Initial state.
        let init_at = src.loc(raw.initial.span());
        let ini = raw.initial.into_inner();
        let position = initial_position(&ini, &src, &init_at)?;
        let roll = lift(Some(ini.roll_deg), &src).unwrap();
        let pitch = lift(Some(ini.pitch_deg), &src).unwrap();
        let heading = lift(Some(ini.heading_deg), &src).unwrap();
        let euler_nb = Euler {
            roll: finite(&roll, "initial.roll_deg")?.to_radians(),
            pitch: finite(&pitch, "initial.pitch_deg")?.to_radians(),
            yaw: finite(&heading, "initial.heading_deg")?.to_radians(),
        };
        if euler_nb.pitch.abs() > core::f64::consts::FRAC_PI_2 {
            return Err(pitch
                .at
                .err("initial.pitch_deg", "must be within [-90, 90] deg"));
        }
        let v_eb_n = finite3(&lift(Some(ini.v_n_mps), &src).unwrap(), "initial.v_n_mps")?;
        let wander = match lift(ini.wander_deg, &src) {
            Some(w) => finite(&w, "initial.wander_deg")?.to_radians(),
            None => 0.0,
        };

        // IMU.
        let imu_at = src.loc(raw.imu.span());
        let imu_raw = raw.imu.into_inner();
        let imu = Imu::resolve(imu_raw, "imu.spec", &src, resolve)?;
        let (imu_rate_hz, imu_model) = validate_imu(&imu, &imu_at)?;
        let imu_loss = validate_imu_loss(&imu, duration)?;
        let mut epochs = duration * imu_rate_hz;

        // Sensors.
        let mut sensors = Vec::new();
        let mut names = HashSet::new();
        for (i, s) in raw.sensor.into_iter().enumerate() {
            let at = src.loc(s.span());
            let s = s.into_inner();
            let merged = Sensor::resolve(s, &format!("sensor[{i}].spec"), &src, resolve)?;
            let spec = validate_sensor(&merged, i, &at, duration)?;
            if !names.insert(spec.info.name.clone()) {
                return Err(at.err(
                    &format!("sensor[{i}].name"),
                    format!("`{}` is used by an earlier sensor", spec.info.name),
                ));
            }
            epochs += spec.timing.count(duration);
            sensors.push(spec);
        }
        if epochs > MAX_EPOCHS {
            return Err(file_loc.err(
                "duration_s",
                format!("the scenario asks for {epochs:.3e} IMU and sensor epochs, more than {MAX_EPOCHS:e}: lower the rates or the duration"),
            ));
        }

        let truth_csv_rate_hz = match lift(raw.truth_csv_rate_hz, &src) {
            Some(r) => {
                let x = positive(&r, "truth_csv_rate_hz")?;
                if x > imu_rate_hz {
                    return Err(r.at.err(
                        "truth_csv_rate_hz",
                        format!("cannot exceed the IMU rate {imu_rate_hz} Hz"),
                    ));
                }
                x
            }
            None => imu_rate_hz.min(10.0),
        };
        let max_substep_s = match lift(raw.max_substep_s, &src) {
            Some(r) => {
                let x = positive(&r, "max_substep_s")?;
                if x > 0.1 {
                    return Err(r.at.err("max_substep_s", "must be at most 0.1 s"));
                }
                x
            }
            None => 1e-3,
        };
        let seed = raw.seed.into_inner();
        Ok(Scenario {
            name: raw.name.unwrap_or_else(|| src.file.to_owned()),
            description: raw.description.unwrap_or_default(),
            seed,
            trajectory: TrajectorySpec {
                position,
                euler_nb,
                v_eb_n,
                wander,
                segments,
                duration,
            },
            imu_rate_hz,
            imu: imu_model,
            sensors,
            truth_csv_rate_hz,
            max_substep_s,
            imu_loss,
        })
    }
}
