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

use crate::dataset::records::{SensorInfo, SensorKind};
use crate::earth::{MAX_HEIGHT, MIN_HEIGHT};
use crate::nvector::Position;
use crate::rotation::Euler;
use crate::sim::sensors::{AidingModel, AidingSpec, ImuModel, Param, TriadErrors, WildPoint};
use crate::sim::timing::{RateInterval, Timing};
use crate::sim::trajectory::{Profile, Segment, TrajectorySpec};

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

impl Source<'_> {
    pub(crate) fn line(&self, span: core::ops::Range<usize>) -> usize {
        self.text[..span.start.min(self.text.len())]
            .bytes()
            .filter(|&b| b == b'\n')
            .count()
            + 1
    }
    fn loc(&self, span: core::ops::Range<usize>) -> Loc {
        Loc {
            file: self.file.to_owned(),
            line: Some(self.line(span)),
        }
    }
}

/// Where a value came from.
#[derive(Clone, Debug, PartialEq)]
struct Loc {
    file: String,
    line: Option<usize>,
}

impl Loc {
    fn err(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError {
            file: self.file.clone(),
            line: self.line,
            key: key.to_owned(),
            message: message.into(),
        }
    }
}

/// A value with its location.
#[derive(Clone, Debug)]
struct Val<T> {
    v: T,
    at: Loc,
}

fn lift<T>(s: Option<Spanned<T>>, src: &Source<'_>) -> Option<Val<T>> {
    s.map(|s| {
        let span = s.span();
        Val {
            at: src.loc(span),
            v: s.into_inner(),
        }
    })
}

fn parse_toml<T: for<'de> Deserialize<'de>>(src: &Source<'_>) -> Result<T, ScenarioError> {
    toml::from_str(src.text).map_err(|e| {
        let line = e.span().map(|s| src.line(s));
        let message = e.message().trim().to_owned();
        // A missing key is named by the message (its span is the table that lacks it);
        // otherwise the key is what stands before `=` on the offending line, or the table
        // header there.
        let missing = message
            .strip_prefix("missing field `")
            .and_then(|m| m.split_once('`'))
            .map(|(k, _)| k.to_owned());
        let key = missing.unwrap_or_else(|| {
            line.and_then(|l| src.text.lines().nth(l - 1))
                .map(|l| match l.split_once('=') {
                    Some((k, _)) => k.trim().to_owned(),
                    None => l.trim().trim_matches(['[', ']']).to_owned(),
                })
                .unwrap_or_default()
        });
        ScenarioError {
            file: src.file.to_owned(),
            line,
            key: crate::policy::clip(&key).into_owned(),
            message: crate::policy::clip(&message).into_owned(),
        }
    })
}

// ---------------------------------------------------------------------------------------------
// Raw file structures.

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: Option<String>,
    description: Option<String>,
    seed: Spanned<u64>,
    duration_s: Option<Spanned<f64>>,
    truth_csv_rate_hz: Option<Spanned<f64>>,
    max_substep_s: Option<Spanned<f64>>,
    initial: Spanned<RawInitial>,
    #[serde(default)]
    segment: Vec<Spanned<RawSegment>>,
    imu: Spanned<RawImu>,
    #[serde(default)]
    sensor: Vec<Spanned<RawSensor>>,
    /// Estimator settings live in the same file; the simulator does not read them.
    #[allow(dead_code)]
    estimator: Option<toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInitial {
    lat_deg: Option<Spanned<f64>>,
    lon_deg: Option<Spanned<f64>>,
    n_vector: Option<Spanned<[f64; 3]>>,
    h_m: Spanned<f64>,
    roll_deg: Spanned<f64>,
    pitch_deg: Spanned<f64>,
    heading_deg: Spanned<f64>,
    v_n_mps: Spanned<[f64; 3]>,
    wander_deg: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum RawProfile {
    Constant([f64; 3]),
    Piecewise { t_s: Vec<f64>, value: Vec<[f64; 3]> },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    duration_s: Spanned<f64>,
    omega_lb_b_deg_s: Option<Spanned<RawProfile>>,
    vdot_eb_b_mps2: Option<Spanned<RawProfile>>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
enum RawParam {
    Constant(f64),
    Steps { t_s: Vec<f64>, value: Vec<f64> },
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInterval {
    start_s: f64,
    end_s: f64,
    rate_hz: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTiming {
    rate_hz: Option<f64>,
    start_s: Option<f64>,
    intervals: Option<Vec<RawInterval>>,
    times_s: Option<Vec<f64>>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDropout {
    t_s: f64,
    samples: u64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWildPoint {
    t_s: f64,
    north_m: f64,
    east_m: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTransponder {
    lat_deg: f64,
    lon_deg: f64,
    h_m: f64,
}

/// Declares a raw table whose every key is optional and spanned, the same table with locations
/// resolved, and the merge of a scenario's table over a spec file's.
macro_rules! mergeable {
    ($raw:ident, $merged:ident { $($field:ident : $ty:ty),* $(,)? }) => {
        #[derive(Debug, Default, Deserialize)]
        #[serde(deny_unknown_fields)]
        struct $raw {
            $($field: Option<Spanned<$ty>>,)*
        }
        // Every key is accepted; some (`spec`, `description`) are only read before the merge.
        #[derive(Debug, Default)]
        #[allow(dead_code)]
        struct $merged {
            $($field: Option<Val<$ty>>,)*
        }
        impl $merged {
            /// `top` (the scenario) over `base` (a spec file).
            fn merge(top: $raw, top_src: &Source<'_>, base: Option<($raw, &Source<'_>)>) -> Self {
                let (base, base_src) = match base {
                    Some((b, s)) => (b, Some(s)),
                    None => ($raw::default(), None),
                };
                Self {
                    $($field: lift(top.$field, top_src).or_else(|| base_src.and_then(|s| lift(base.$field, s))),)*
                }
            }
            /// Keys that are set, with their locations.
            #[allow(dead_code)]
            fn set_keys(&self) -> Vec<(&'static str, Loc)> {
                let mut out = Vec::new();
                $(if let Some(v) = &self.$field { out.push((stringify!($field), v.at.clone())); })*
                out
            }
        }
    };
}

mergeable!(
    RawImu,
    Imu {
        spec: String,
        kind: String,
        rate_hz: f64,
        gyro_bias_deg_per_h: [f64; 3],
        gyro_bias_sigma_deg_per_h: f64,
        gyro_gm_sigma_deg_per_h: f64,
        gyro_gm_tau_s: f64,
        gyro_arw_deg_per_sqrt_h: f64,
        gyro_scale_factor_ppm: [f64; 3],
        gyro_scale_factor_sigma_ppm: f64,
        gyro_misalignment_mrad: [f64; 3],
        accel_bias_mg: [f64; 3],
        accel_bias_sigma_mg: f64,
        accel_gm_sigma_mg: f64,
        accel_gm_tau_s: f64,
        accel_vrw_mps_per_sqrt_h: f64,
        accel_scale_factor_ppm: [f64; 3],
        accel_scale_factor_sigma_ppm: f64,
        accel_misalignment_mrad: [f64; 3],
        dropouts: Vec<RawDropout>,
        loss_rate: f64,
        description: String,
    }
);

mergeable!(RawSensor, Sensor {
    name: String,
    kind: String,
    spec: String,
    description: String,
    timing: RawTiming,
    lever_arm_b_m: [f64; 3],
    sigma_m: RawParam,
    sigma_mps: RawParam,
    sigma_deg: RawParam,
    sigma_deg_per_s: RawParam,
    vertical_sigma_mps: RawParam,
    bias_m: RawParam,
    bias_deg: RawParam,
    bias_mps: [f64; 3],
    scale_factor_ppm: f64,
    misalignment_deg: [f64; 3],
    gm_sigma_m: f64,
    gm_tau_s: f64,
    height_sigma_m: RawParam,
    wild_points: Vec<RawWildPoint>,
    bottom_lock_loss_s: Vec<[f64; 2]>,
    transponder: RawTransponder,
    delivery_delay_s: f64,
});

// ---------------------------------------------------------------------------------------------
// Validation helpers.

fn finite(v: &Val<f64>, key: &str) -> Result<f64, ScenarioError> {
    if v.v.is_finite() {
        Ok(v.v)
    } else {
        Err(v.at.err(key, "must be a finite number"))
    }
}

fn non_negative(v: &Val<f64>, key: &str) -> Result<f64, ScenarioError> {
    let x = finite(v, key)?;
    if x < 0.0 {
        return Err(v.at.err(key, format!("must be >= 0, got {x}")));
    }
    Ok(x)
}

fn positive(v: &Val<f64>, key: &str) -> Result<f64, ScenarioError> {
    let x = finite(v, key)?;
    if x <= 0.0 {
        return Err(v.at.err(key, format!("must be > 0, got {x}")));
    }
    Ok(x)
}

fn finite3(v: &Val<[f64; 3]>, key: &str) -> Result<Vector3<f64>, ScenarioError> {
    if v.v.iter().all(|x| x.is_finite()) {
        Ok(Vector3::from(v.v))
    } else {
        Err(v.at.err(key, "must be three finite numbers"))
    }
}

fn required<'a, T>(
    v: &'a Option<Val<T>>,
    key: &str,
    owner: &Loc,
    what: &str,
) -> Result<&'a Val<T>, ScenarioError> {
    v.as_ref()
        .ok_or_else(|| owner.err(key, format!("is required for {what}")))
}

fn param(
    v: &Val<RawParam>,
    key: &str,
    scale: f64,
    duration: f64,
    sign: Sign,
) -> Result<Param, ScenarioError> {
    let check = |x: f64| -> Result<f64, ScenarioError> {
        if !x.is_finite() {
            return Err(v.at.err(key, "values must be finite"));
        }
        if sign == Sign::NonNegative && x < 0.0 {
            return Err(v.at.err(key, format!("must be >= 0, got {x}")));
        }
        if sign == Sign::Positive && x <= 0.0 {
            return Err(v.at.err(
                key,
                format!(
                    "must be > 0, got {x} (the estimator refuses a measurement with a sigma <= 0)"
                ),
            ));
        }
        Ok(x * scale)
    };
    match &v.v {
        RawParam::Constant(x) => Ok(Param::Constant(check(*x)?)),
        RawParam::Steps { t_s, value } => {
            if t_s.is_empty() || t_s.len() != value.len() {
                return Err(v.at.err(
                    key,
                    "`t_s` and `value` must be non-empty and of equal length",
                ));
            }
            check_times(t_s, duration, &v.at, key)?;
            Ok(Param::Steps {
                t_s: t_s.clone(),
                value: value.iter().map(|&x| check(x)).collect::<Result<_, _>>()?,
            })
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Sign {
    Any,
    NonNegative,
    /// A sigma: the estimator refuses a measurement whose sigma is not positive.
    Positive,
}

fn check_times(t: &[f64], duration: f64, at: &Loc, key: &str) -> Result<(), ScenarioError> {
    for w in t.windows(2) {
        if w[1] <= w[0] {
            return Err(at.err(
                key,
                format!("times must increase strictly ({} then {})", w[0], w[1]),
            ));
        }
    }
    if let Some(&bad) = t
        .iter()
        .find(|&&x| !x.is_finite() || x < 0.0 || x > duration)
    {
        return Err(at.err(
            key,
            format!("time {bad} s is outside the mission [0, {duration}] s"),
        ));
    }
    Ok(())
}

fn profile(
    v: &Val<RawProfile>,
    key: &str,
    scale: f64,
    duration: f64,
) -> Result<Profile, ScenarioError> {
    match &v.v {
        RawProfile::Constant(x) => {
            if !x.iter().all(|x| x.is_finite()) {
                return Err(v.at.err(key, "must be three finite numbers"));
            }
            Ok(Profile::Constant(Vector3::from(*x) * scale))
        }
        RawProfile::Piecewise { t_s, value } => {
            if t_s.len() < 2 || t_s.len() != value.len() {
                return Err(v.at.err(
                    key,
                    "`t_s` and `value` need at least two knots, as many of each",
                ));
            }
            check_times(t_s, duration, &v.at, key)?;
            if !value.iter().flatten().all(|x| x.is_finite()) {
                return Err(v.at.err(key, "values must be finite"));
            }
            Ok(Profile::PiecewiseLinear {
                t_s: t_s.clone(),
                value: value.iter().map(|x| Vector3::from(*x) * scale).collect(),
            })
        }
    }
}

fn timing(v: &Val<RawTiming>, key: &str, duration: f64) -> Result<Timing, ScenarioError> {
    let r = &v.v;
    let given = [
        r.rate_hz.is_some(),
        r.intervals.is_some(),
        r.times_s.is_some(),
    ];
    if given.iter().filter(|&&g| g).count() != 1 {
        return Err(v.at.err(
            key,
            "give exactly one of `rate_hz`, `intervals` or `times_s`",
        ));
    }
    let rate_ok = |rate: f64, allow_zero: bool| -> Result<(), ScenarioError> {
        if !rate.is_finite() || rate < 0.0 || (!allow_zero && rate == 0.0) || rate > MAX_RATE_HZ {
            return Err(v.at.err(
                key,
                format!(
                    "rate {rate} Hz must be in {}(0, {MAX_RATE_HZ}] Hz",
                    if allow_zero { "{0} or " } else { "" }
                ),
            ));
        }
        Ok(())
    };
    if let Some(rate) = r.rate_hz {
        rate_ok(rate, false)?;
        let start_s = r.start_s.unwrap_or(0.0);
        if !(0.0..=duration).contains(&start_s) {
            return Err(v
                .at
                .err(key, format!("start_s {start_s} is outside the mission")));
        }
        return Ok(Timing::Rate {
            rate_hz: rate,
            start_s,
        });
    }
    if r.start_s.is_some() {
        return Err(v.at.err(key, "`start_s` goes with `rate_hz` only"));
    }
    if let Some(iv) = &r.intervals {
        let mut out = Vec::new();
        let mut prev_end = 0.0f64;
        for (i, x) in iv.iter().enumerate() {
            rate_ok(x.rate_hz, true)?;
            if !(x.start_s.is_finite() && x.end_s.is_finite())
                || x.end_s <= x.start_s
                || x.start_s < prev_end
            {
                return Err(v.at.err(
                    key,
                    format!("interval {i} [{}, {}) must have start < end and not overlap the previous one", x.start_s, x.end_s),
                ));
            }
            prev_end = x.end_s;
            out.push(RateInterval {
                start_s: x.start_s,
                end_s: x.end_s,
                rate_hz: x.rate_hz,
            });
        }
        return Ok(Timing::Intervals(out));
    }
    let t = r.times_s.clone().unwrap_or_default();
    check_times(&t, duration, &v.at, key)?;
    Ok(Timing::Times(t))
}

// ---------------------------------------------------------------------------------------------

/// Finds a ready-made sensor specification by name: returns its file name and text.
pub type SpecResolver<'r> = dyn Fn(&str) -> Option<(String, String)> + 'r;

impl Scenario {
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
        let imu_spec = match &imu_raw.spec {
            Some(name) => Some(load_spec(
                name.get_ref(),
                "imu.spec",
                &src.loc(name.span()),
                resolve,
            )?),
            None => None,
        };
        let imu = match &imu_spec {
            Some((file, text)) => {
                let spec_src = Source { file, text };
                Imu::merge(imu_raw, &src, Some((parse_toml(&spec_src)?, &spec_src)))
            }
            None => Imu::merge(imu_raw, &src, None),
        };
        let (imu_rate_hz, imu_model) = validate_imu(&imu, &imu_at)?;
        let imu_loss = validate_imu_loss(&imu, duration)?;
        let mut epochs = duration * imu_rate_hz;

        // Sensors.
        let mut sensors = Vec::new();
        let mut names = HashSet::new();
        for (i, s) in raw.sensor.into_iter().enumerate() {
            let at = src.loc(s.span());
            let s = s.into_inner();
            let spec = match &s.spec {
                Some(name) => Some(load_spec(
                    name.get_ref(),
                    &format!("sensor[{i}].spec"),
                    &src.loc(name.span()),
                    resolve,
                )?),
                None => None,
            };
            let merged = match &spec {
                Some((file, text)) => {
                    let spec_src = Source { file, text };
                    Sensor::merge(s, &src, Some((parse_toml(&spec_src)?, &spec_src)))
                }
                None => Sensor::merge(s, &src, None),
            };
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

fn validate_imu_loss(imu: &Imu, duration: f64) -> Result<ImuLoss, ScenarioError> {
    let mut out = ImuLoss::default();
    if let Some(d) = &imu.dropouts {
        for (i, x) in d.v.iter().enumerate() {
            let key = format!("imu.dropouts[{i}]");
            if !(x.t_s.is_finite() && (0.0..=duration).contains(&x.t_s)) {
                return Err(d.at.err(
                    &format!("{key}.t_s"),
                    format!(
                        "must be within the mission [0, {duration}] s, got {}",
                        x.t_s
                    ),
                ));
            }
            if !(1..=10_000_000).contains(&x.samples) {
                return Err(d.at.err(
                    &format!("{key}.samples"),
                    format!("must be in 1..=10000000, got {}", x.samples),
                ));
            }
            out.dropouts.push((x.t_s, x.samples));
        }
    }
    if let Some(r) = &imu.loss_rate {
        let x = finite(r, "imu.loss_rate")?;
        if !(0.0..=0.5).contains(&x) {
            return Err(r
                .at
                .err("imu.loss_rate", format!("must be in [0, 0.5], got {x}")));
        }
        out.loss_rate = x;
    }
    Ok(out)
}

fn load_spec(
    name: &str,
    key: &str,
    at: &Loc,
    resolve: &SpecResolver<'_>,
) -> Result<(String, String), ScenarioError> {
    resolve(name).ok_or_else(|| {
        at.err(
            key,
            format!("no sensor specification named `{name}` (see `aidnav simulate --list`)"),
        )
    })
}

fn initial_position(
    ini: &RawInitial,
    src: &Source<'_>,
    at: &Loc,
) -> Result<Position, ScenarioError> {
    let h = lift(Some(ini.h_m.clone()), src).unwrap();
    let hv = finite(&h, "initial.h_m")?;
    let (lo, hi) = (MIN_HEIGHT + HEIGHT_MARGIN_M, MAX_HEIGHT - HEIGHT_MARGIN_M);
    if !(lo..=hi).contains(&hv) {
        return Err(h.at.err(
            "initial.h_m",
            format!(
                "must be within [{lo}, {hi}] m ({HEIGHT_MARGIN_M} m inside the supported range, which an estimate's vertical channel must not leave)"
            ),
        ));
    }
    match (&ini.lat_deg, &ini.lon_deg, &ini.n_vector) {
        (Some(lat), Some(lon), None) => {
            let lat = lift(Some(lat.clone()), src).unwrap();
            let lon = lift(Some(lon.clone()), src).unwrap();
            let la = finite(&lat, "initial.lat_deg")?;
            let lo = finite(&lon, "initial.lon_deg")?;
            if la.abs() > 90.0 {
                return Err(lat.at.err(
                    "initial.lat_deg",
                    format!("must be within [-90, 90], got {la}"),
                ));
            }
            if lo.abs() > 180.0 {
                return Err(lon.at.err(
                    "initial.lon_deg",
                    format!("must be within [-180, 180], got {lo}"),
                ));
            }
            Position::from_lat_lon(la.to_radians(), lo.to_radians(), hv)
                .map_err(|e| at.err("initial", e.to_string()))
        }
        (None, None, Some(n)) => {
            let n = lift(Some(n.clone()), src).unwrap();
            let v = finite3(&n, "initial.n_vector")?;
            Position::from_n(v, hv).map_err(|e| n.at.err("initial.n_vector", e.to_string()))
        }
        _ => Err(at.err(
            "initial",
            "give either `lat_deg` and `lon_deg`, or `n_vector`",
        )),
    }
}

fn triad(imu: &Imu, gyro: bool) -> Result<TriadErrors, ScenarioError> {
    let scale_sigma = if gyro {
        (
            &imu.gyro_scale_factor_sigma_ppm,
            "imu.gyro_scale_factor_sigma_ppm",
        )
    } else {
        (
            &imu.accel_scale_factor_sigma_ppm,
            "imu.accel_scale_factor_sigma_ppm",
        )
    };
    let (bias, bias_sigma, gm_sigma, gm_tau, white, scale, mis, unit, white_unit, names) = if gyro {
        (
            &imu.gyro_bias_deg_per_h,
            &imu.gyro_bias_sigma_deg_per_h,
            &imu.gyro_gm_sigma_deg_per_h,
            &imu.gyro_gm_tau_s,
            &imu.gyro_arw_deg_per_sqrt_h,
            &imu.gyro_scale_factor_ppm,
            &imu.gyro_misalignment_mrad,
            DEG_PER_H,
            // deg/sqrt(h) -> rad/sqrt(s)
            core::f64::consts::PI / 180.0 / 60.0,
            [
                "imu.gyro_bias_deg_per_h",
                "imu.gyro_bias_sigma_deg_per_h",
                "imu.gyro_gm_sigma_deg_per_h",
                "imu.gyro_gm_tau_s",
                "imu.gyro_arw_deg_per_sqrt_h",
                "imu.gyro_scale_factor_ppm",
                "imu.gyro_misalignment_mrad",
            ],
        )
    } else {
        (
            &imu.accel_bias_mg,
            &imu.accel_bias_sigma_mg,
            &imu.accel_gm_sigma_mg,
            &imu.accel_gm_tau_s,
            &imu.accel_vrw_mps_per_sqrt_h,
            &imu.accel_scale_factor_ppm,
            &imu.accel_misalignment_mrad,
            MG,
            // m/s/sqrt(h) -> m/s/sqrt(s)
            1.0 / 60.0,
            [
                "imu.accel_bias_mg",
                "imu.accel_bias_sigma_mg",
                "imu.accel_gm_sigma_mg",
                "imu.accel_gm_tau_s",
                "imu.accel_vrw_mps_per_sqrt_h",
                "imu.accel_scale_factor_ppm",
                "imu.accel_misalignment_mrad",
            ],
        )
    };
    let mut e = TriadErrors::none();
    if let Some(b) = bias {
        e.bias = finite3(b, names[0])? * unit;
    }
    if let Some(s) = bias_sigma {
        e.bias_sigma = non_negative(s, names[1])? * unit;
    }
    match (gm_sigma, gm_tau) {
        (Some(s), Some(t)) => {
            e.gm_sigma = non_negative(s, names[2])? * unit;
            e.gm_tau = positive(t, names[3])?;
        }
        (None, None) => {}
        (Some(s), None) => {
            return Err(s
                .at
                .err(names[3], format!("is required with `{}`", names[2])));
        }
        (None, Some(t)) => {
            return Err(t
                .at
                .err(names[2], format!("is required with `{}`", names[3])));
        }
    }
    if let Some(w) = white {
        e.white = non_negative(w, names[4])? * white_unit;
    }
    if let Some(s) = scale {
        e.scale = finite3(s, names[5])? * 1e-6;
    }
    if let Some(m) = mis {
        e.misalignment = finite3(m, names[6])? * 1e-3;
    }
    if let Some(v) = scale_sigma.0 {
        e.scale_sigma = non_negative(v, scale_sigma.1)? * 1e-6;
    }
    Ok(e)
}

fn validate_imu(imu: &Imu, at: &Loc) -> Result<(f64, ImuModel), ScenarioError> {
    if let Some(k) = &imu.kind
        && k.v != "imu"
    {
        return Err(k.at.err(
            "imu.kind",
            format!(
                "an IMU specification must have kind = \"imu\", got \"{}\"",
                k.v
            ),
        ));
    }
    let rate = required(&imu.rate_hz, "imu.rate_hz", at, "the IMU")?;
    let r = positive(rate, "imu.rate_hz")?;
    let min = crate::policy::MIN_IMU_RATE_HZ;
    if !(min..=MAX_RATE_HZ).contains(&r) {
        return Err(rate.at.err(
            "imu.rate_hz",
            format!(
                "must be within [{min}, {MAX_RATE_HZ}] Hz (the strapdown refuses IMU intervals above {} s)",
                crate::strapdown::MAX_DT
            ),
        ));
    }
    Ok((
        r,
        ImuModel {
            gyro: triad(imu, true)?,
            accel: triad(imu, false)?,
        },
    ))
}

fn validate_sensor(
    s: &Sensor,
    i: usize,
    at: &Loc,
    duration: f64,
) -> Result<AidingSpec, ScenarioError> {
    let key = |k: &str| format!("sensor[{i}].{k}");
    let name = required(&s.name, &key("name"), at, "every sensor")?
        .v
        .clone();
    let kind_v = required(&s.kind, &key("kind"), at, "every sensor")?;
    let kind = SensorKind::from_name(&kind_v.v).ok_or_else(|| {
        kind_v.at.err(
            &key("kind"),
            format!(
                "unknown sensor kind `{}`; one of {}",
                kind_v.v,
                SensorKind::ALL.map(|k| k.name()).join(", ")
            ),
        )
    })?;
    let what = format!("a {} sensor", kind.name());
    // Keys each kind may have, beyond name/kind/spec/description/timing.
    let allowed: &[&str] = match kind {
        SensorKind::Position => &[
            "lever_arm_b_m",
            "sigma_m",
            "gm_sigma_m",
            "gm_tau_s",
            "height_sigma_m",
            "wild_points",
        ],
        SensorKind::Depth | SensorKind::Height => &["lever_arm_b_m", "sigma_m", "bias_m"],
        SensorKind::Dvl => &[
            "lever_arm_b_m",
            "sigma_mps",
            "scale_factor_ppm",
            "bias_mps",
            "misalignment_deg",
            "bottom_lock_loss_s",
        ],
        SensorKind::Heading => &["sigma_deg", "bias_deg"],
        SensorKind::Zupt => &["sigma_mps"],
        SensorKind::Range => &["lever_arm_b_m", "sigma_m", "bias_m", "transponder"],
        SensorKind::Velocity => &["lever_arm_b_m", "sigma_mps", "vertical_sigma_mps"],
        SensorKind::Nhc => &["lever_arm_b_m", "sigma_mps"],
        SensorKind::Odometer => &["lever_arm_b_m", "sigma_mps", "scale_factor_ppm"],
        SensorKind::Zaru => &["sigma_deg_per_s"],
    };
    for (k, loc) in s.set_keys() {
        if ![
            "name",
            "kind",
            "spec",
            "description",
            "timing",
            "delivery_delay_s",
        ]
        .contains(&k)
            && !allowed.contains(&k)
        {
            return Err(loc.err(
                &key(k),
                format!(
                    "does not apply to {what} (it takes: {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    let timing = timing(
        required(&s.timing, &key("timing"), at, &what)?,
        &key("timing"),
        duration,
    )?;
    let lever_arm_b = match &s.lever_arm_b_m {
        Some(l) => {
            let v = finite3(l, &key("lever_arm_b_m"))?;
            if !crate::policy::lever_arm_ok(&l.v) {
                return Err(l.at.err(
                    &key("lever_arm_b_m"),
                    format!(
                        "is {:.3e} m long, more than {} m (a unit mistake?)",
                        v.norm(),
                        crate::policy::MAX_LEVER_ARM_M
                    ),
                ));
            }
            v
        }
        None => Vector3::zeros(),
    };
    if let Err(why) = crate::policy::check_name(&name) {
        let loc = s.name.as_ref().map_or(at, |n| &n.at);
        return Err(loc.err(&key("name"), why));
    }
    let p = |v: &Option<Val<RawParam>>,
             k: &str,
             scale: f64,
             sign: Sign|
     -> Result<Option<Param>, ScenarioError> {
        v.as_ref()
            .map(|v| param(v, &key(k), scale, duration, sign))
            .transpose()
    };
    let need = |v: &Option<Val<RawParam>>, k: &str, scale: f64| -> Result<Param, ScenarioError> {
        let v = required(v, &key(k), at, &what)?;
        param(v, &key(k), scale, duration, Sign::Positive)
    };
    let zero = Param::Constant(0.0);
    let mut transponder_e = None;
    let model = match kind {
        SensorKind::Position => {
            let (gm_sigma_m, gm_tau_s) = match (&s.gm_sigma_m, &s.gm_tau_s) {
                (Some(a), Some(b)) => (
                    non_negative(a, &key("gm_sigma_m"))?,
                    positive(b, &key("gm_tau_s"))?,
                ),
                (None, None) => (0.0, 1.0),
                (Some(a), None) => {
                    return Err(a.at.err(&key("gm_tau_s"), "is required with `gm_sigma_m`"));
                }
                (None, Some(b)) => {
                    return Err(b.at.err(&key("gm_sigma_m"), "is required with `gm_tau_s`"));
                }
            };
            let mut wild_points = Vec::new();
            if let Some(w) = &s.wild_points {
                let mut prev = -1.0;
                for x in &w.v {
                    if !(x.t_s.is_finite() && x.north_m.is_finite() && x.east_m.is_finite())
                        || x.t_s <= prev
                        || x.t_s > duration
                    {
                        return Err(w.at.err(
                            &key("wild_points"),
                            "times must be finite, increasing and within the mission",
                        ));
                    }
                    prev = x.t_s;
                    wild_points.push(WildPoint {
                        t_s: x.t_s,
                        north_m: x.north_m,
                        east_m: x.east_m,
                    });
                }
            }
            AidingModel::Position {
                sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
                gm_sigma_m,
                gm_tau_s,
                height_sigma_m: p(&s.height_sigma_m, "height_sigma_m", 1.0, Sign::Positive)?,
                wild_points,
            }
        }
        SensorKind::Depth => AidingModel::Depth {
            sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
            bias_m: p(&s.bias_m, "bias_m", 1.0, Sign::Any)?.unwrap_or(zero),
        },
        SensorKind::Height => AidingModel::Height {
            sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
            bias_m: p(&s.bias_m, "bias_m", 1.0, Sign::Any)?.unwrap_or(zero),
        },
        SensorKind::Dvl => {
            let mut lock_loss = Vec::new();
            if let Some(l) = &s.bottom_lock_loss_s {
                for iv in &l.v {
                    if !(iv[0].is_finite() && iv[1].is_finite()) || iv[1] <= iv[0] {
                        return Err(l.at.err(
                            &key("bottom_lock_loss_s"),
                            "each interval is [start, end] with start < end",
                        ));
                    }
                    lock_loss.push((iv[0], iv[1]));
                }
            }
            AidingModel::Dvl {
                sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
                scale: s
                    .scale_factor_ppm
                    .as_ref()
                    .map(|v| finite(v, &key("scale_factor_ppm")))
                    .transpose()?
                    .unwrap_or(0.0)
                    * 1e-6,
                bias_mps: s
                    .bias_mps
                    .as_ref()
                    .map(|v| finite3(v, &key("bias_mps")))
                    .transpose()?
                    .unwrap_or_else(Vector3::zeros),
                misalignment: s
                    .misalignment_deg
                    .as_ref()
                    .map(|v| finite3(v, &key("misalignment_deg")))
                    .transpose()?
                    .unwrap_or_else(Vector3::zeros)
                    .map(f64::to_radians),
                lock_loss,
            }
        }
        SensorKind::Heading => AidingModel::Heading {
            sigma_rad: need(&s.sigma_deg, "sigma_deg", core::f64::consts::PI / 180.0)?,
            bias_rad: p(
                &s.bias_deg,
                "bias_deg",
                core::f64::consts::PI / 180.0,
                Sign::Any,
            )?
            .unwrap_or(zero),
        },
        SensorKind::Zupt => AidingModel::Zupt {
            sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
        },
        SensorKind::Velocity => {
            let sigma_mps = need(&s.sigma_mps, "sigma_mps", 1.0)?;
            AidingModel::Velocity {
                vertical_sigma_mps: p(
                    &s.vertical_sigma_mps,
                    "vertical_sigma_mps",
                    1.0,
                    Sign::Positive,
                )?
                .unwrap_or_else(|| sigma_mps.clone()),
                sigma_mps,
            }
        }
        SensorKind::Nhc => AidingModel::Nhc {
            sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
        },
        SensorKind::Odometer => AidingModel::Odometer {
            sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
            scale: s
                .scale_factor_ppm
                .as_ref()
                .map(|v| finite(v, &key("scale_factor_ppm")))
                .transpose()?
                .unwrap_or(0.0)
                * 1e-6,
        },
        SensorKind::Zaru => AidingModel::Zaru {
            sigma_rad_s: need(
                &s.sigma_deg_per_s,
                "sigma_deg_per_s",
                core::f64::consts::PI / 180.0,
            )?,
        },
        SensorKind::Range => {
            let t = required(&s.transponder, &key("transponder"), at, &what)?;
            let tr = &t.v;
            if !(tr.lat_deg.abs() <= 90.0 && tr.lon_deg.abs() <= 180.0 && tr.h_m.is_finite()) {
                return Err(t.at.err(
                    &key("transponder"),
                    "lat_deg within [-90, 90], lon_deg within [-180, 180], finite h_m",
                ));
            }
            let pos =
                Position::from_lat_lon(tr.lat_deg.to_radians(), tr.lon_deg.to_radians(), tr.h_m)
                    .map_err(|e| t.at.err(&key("transponder"), e.to_string()))?;
            transponder_e = Some(pos.ecef().into_vector());
            AidingModel::Range {
                sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
                bias_m: p(&s.bias_m, "bias_m", 1.0, Sign::Any)?.unwrap_or(zero),
            }
        }
    };
    let delivery_delay_s = match &s.delivery_delay_s {
        Some(d) => {
            let x = non_negative(d, &key("delivery_delay_s"))?;
            if x > 3600.0 {
                return Err(d.at.err(&key("delivery_delay_s"), "must be at most 3600 s"));
            }
            x
        }
        None => 0.0,
    };
    Ok(AidingSpec {
        info: SensorInfo {
            name,
            kind,
            lever_arm_b,
            transponder_e,
        },
        timing,
        model,
        delivery_delay_s,
    })
}
