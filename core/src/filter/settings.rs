//! Estimator settings: the `[estimator]` table of a scenario file, or of a file of its own.
//! It starts from the filter model that matches the scenario ([`FilterConfig::matching`]) and
//! overrides what it names, so a wrong model can be studied on purpose (paper section 4).
//!
//! ```toml
//! [estimator]
//! initial_horizontal_sigma_m = 2.0     # initial uncertainty (1 sigma)
//! initial_vertical_sigma_m = 0.5
//! initial_velocity_sigma_mps = 0.05
//! initial_level_sigma_deg = 0.5
//! initial_heading_sigma_deg = 2.0
//! perturb_initial = true               # start from the truth plus an error drawn from them
//! gating = true                        # wild-point rejection
//! gate_probability = 0.9999            # chi-square probability of the gate
//! iterations = 1                       # IEKF iterations (1 = EKF)
//! propagation_interval_s = 0.1         # covariance propagation interval
//! output_rate_hz = 10.0                # rows of filter.csv
//! start_s = 12.0                       # start here with [initial] (an alignment's epoch)
//! gate_recover_after = 3               # consecutive rejections before a recovery (0: never)
//! replay_window_s = 5.0                # late measurements are replayed up to this far back
//! recovery_window_s = 60.0             # a gate recovery re-runs from the first rejection, up
//!                                      # to this far back (0: it inflates the covariance)
//! lead_tolerance_s = 1.0               # measurements may be stamped this far ahead of the IMU
//! max_imu_gap_s = 60.0                 # longest IMU gap bridged (longer: an error)
//! imu_gap_rate_walk_deg_s_per_sqrt_s = 1.0  # how fast the vehicle's turn rate can change
//! imu_gap_accel_walk_mps2_per_sqrt_s = 0.5  # and its acceleration (bridging IMU gaps)
//! [estimator.imu]                      # the IMU model the filter assumes (default: the truth's)
//! gyro_arw_deg_per_sqrt_h = 0.1        # also accel_vrw_mps_per_sqrt_h, gyro_bias_sigma_deg_per_h,
//!                                      # gyro_gm_sigma_deg_per_h, gyro_gm_tau_s, accel_bias_sigma_mg,
//!                                      # accel_gm_sigma_mg, accel_gm_tau_s,
//!                                      # gyro_scale_factor_sigma_ppm, accel_scale_factor_sigma_ppm
//! [estimator.sensors.usbl]             # per sensor, by name
//! sigma = 3.0                          # replaces each measurement's sigma (m, m/s, or deg)
//! bias_sigma = 0.0                     # bias state sigma (same unit; 0 = no state)
//! scale_factor_sigma_ppm = 0.0         # scale factor state (DVL, odometer)
//! mounting_sigma_deg = 0.0             # mounting-misalignment states (DVL, NHC, odometer)
//! lever_arm_sigma_m = 0.0              # lever-arm error states (position, DVL, range,
//!                                      # velocity, NHC, odometer)
//! slip_s = 0.1                         # NHC: sigma widened by slip_s * lateral accel.
//! ignore = false                       # leave the sensor out
//! [estimator.rest]                     # standstill detection while estimating: the
//! odometer = "odometer"                # table of `aidnav preproc`'s [rest] step, the same
//!                                      # keys and defaults (see `crate::preproc::rest`)
//! ```

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use super::{FilterConfig, InitialSigmas};
use crate::dataset::records::SensorKind;
use crate::sim::scenario::{ScenarioError, Source};

/// Validated estimator settings.
#[derive(Clone, Debug, PartialEq)]
pub struct EstimatorSettings {
    /// The filter configuration.
    pub filter: FilterConfig,
    /// Draw the initial error from the initial sigmas (simulated data).
    pub perturb_initial: bool,
    /// Rows of `filter.csv` per second.
    pub output_rate_hz: f64,
    /// Sensors left out, by index.
    pub ignored: Vec<bool>,
    /// Whether the file had an `[estimator]` table (otherwise defaults were used).
    pub from_file: bool,
    /// The estimator starts at this time with the `[initial]` state (an alignment's epoch);
    /// the measurements up to it were the alignment's and are not used again [s]. `None`: it
    /// starts at the trajectory's start (0) and uses the measurements there.
    pub start_s: Option<f64>,
    /// Standstill detection in the estimator (`[estimator.rest]`), resolved against the
    /// data's scenario by [`EstimatorSettings::resolve_rest`].
    pub rest: Option<super::estimator::RestRequest>,
}

/// The initial uncertainty used when a scenario names none.
pub const DEFAULT_INITIAL: InitialSigmas = InitialSigmas {
    horizontal_m: 2.0,
    vertical_m: 0.5,
    velocity_mps: 0.05,
    level_rad: 0.5 * core::f64::consts::PI / 180.0,
    heading_rad: 2.0 * core::f64::consts::PI / 180.0,
};

#[derive(Debug, Deserialize)]
struct RawFile {
    estimator: Option<Spanned<RawEstimator>>,
}

/// The keys of `[estimator.rest]` with their places in the file (for errors at a key's own
/// line, an inline table's too), read beside [`RawFile`].
#[derive(Debug, Deserialize)]
struct RestKeySpans {
    estimator: Option<EstimatorRestKeys>,
}

#[derive(Debug, Deserialize)]
struct EstimatorRestKeys {
    rest: Option<BTreeMap<Spanned<String>, serde::de::IgnoredAny>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEstimator {
    initial_horizontal_sigma_m: Option<Spanned<f64>>,
    initial_vertical_sigma_m: Option<Spanned<f64>>,
    initial_velocity_sigma_mps: Option<Spanned<f64>>,
    initial_level_sigma_deg: Option<Spanned<f64>>,
    initial_heading_sigma_deg: Option<Spanned<f64>>,
    perturb_initial: Option<bool>,
    gating: Option<bool>,
    gate_probability: Option<Spanned<f64>>,
    iterations: Option<Spanned<i64>>,
    propagation_interval_s: Option<Spanned<f64>>,
    output_rate_hz: Option<Spanned<f64>>,
    start_s: Option<Spanned<f64>>,
    gate_recover_after: Option<Spanned<i64>>,
    replay_window_s: Option<Spanned<f64>>,
    recovery_window_s: Option<Spanned<f64>>,
    lead_tolerance_s: Option<Spanned<f64>>,
    max_imu_gap_s: Option<Spanned<f64>>,
    imu_gap_rate_walk_deg_s_per_sqrt_s: Option<Spanned<f64>>,
    imu_gap_accel_walk_mps2_per_sqrt_s: Option<Spanned<f64>>,
    imu: Option<RawImuModel>,
    #[serde(default)]
    sensors: BTreeMap<String, Spanned<RawSensorModel>>,
    rest: Option<Spanned<crate::preproc::rest::RestSteps>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawImuModel {
    gyro_arw_deg_per_sqrt_h: Option<Spanned<f64>>,
    accel_vrw_mps_per_sqrt_h: Option<Spanned<f64>>,
    gyro_bias_sigma_deg_per_h: Option<Spanned<f64>>,
    gyro_gm_sigma_deg_per_h: Option<Spanned<f64>>,
    gyro_gm_tau_s: Option<Spanned<f64>>,
    accel_bias_sigma_mg: Option<Spanned<f64>>,
    accel_gm_sigma_mg: Option<Spanned<f64>>,
    accel_gm_tau_s: Option<Spanned<f64>>,
    gyro_scale_factor_sigma_ppm: Option<Spanned<f64>>,
    accel_scale_factor_sigma_ppm: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSensorModel {
    sigma: Option<Spanned<f64>>,
    bias_sigma: Option<Spanned<f64>>,
    scale_factor_sigma_ppm: Option<Spanned<f64>>,
    mounting_sigma_deg: Option<Spanned<f64>>,
    lever_arm_sigma_m: Option<Spanned<f64>>,
    slip_s: Option<Spanned<f64>>,
    #[serde(default)]
    ignore: bool,
}

fn err(
    src: &Source<'_>,
    span: core::ops::Range<usize>,
    key: &str,
    message: impl Into<String>,
) -> ScenarioError {
    ScenarioError {
        file: src.file.to_owned(),
        line: Some(src.line(span)),
        key: key.to_owned(),
        message: message.into(),
    }
}

/// Read a value that must be > 0 (or >= 0 with `allow_zero`), scaled by `scale`.
fn value(
    v: &Option<Spanned<f64>>,
    src: &Source<'_>,
    key: &str,
    allow_zero: bool,
    scale: f64,
) -> Result<Option<f64>, ScenarioError> {
    let Some(v) = v else { return Ok(None) };
    let x = *v.get_ref();
    if !x.is_finite() || x < 0.0 || (!allow_zero && x == 0.0) {
        return Err(err(
            src,
            v.span(),
            key,
            format!("must be {} 0, got {x}", if allow_zero { ">=" } else { ">" }),
        ));
    }
    // No setting of these units is meaningful beyond (a sigma of 1e300 or 1e-300 ended the
    // estimate with a covariance not positive definite at its first update).
    if x != 0.0 && !(1e-9..=1e9).contains(&x) {
        return Err(err(
            src,
            v.span(),
            key,
            format!("{x:e} is outside 1e-9 .. 1e9 (a unit mistake?)"),
        ));
    }
    Ok(Some(x * scale))
}

impl EstimatorSettings {
    /// Settings for `base` (the filter model matching the data's scenario) from the
    /// `[estimator]` table of `src`, if it has one.
    pub fn parse(src: Source<'_>, base: &FilterConfig) -> Result<Self, ScenarioError> {
        let file: RawFile = toml::from_str(src.text).map_err(|e| {
            let line = e.span().map(|s| src.line(s));
            // The key on the offending line, with its table (`estimator.rest.window_s`);
            // the table when the line has none (a missing key's span is its table).
            let key = line
                .and_then(|l| src.key_at(l))
                .filter(|k| k.starts_with("estimator"))
                .unwrap_or_else(|| "estimator".into());
            ScenarioError {
                file: src.file.to_owned(),
                line,
                key: crate::policy::clip(&key).into_owned(),
                message: e.message().trim().to_owned(),
            }
        })?;
        // A settings file is an [estimator] table, or a scenario with one; any other top-level
        // key is a mistake that would drop the user's settings silently (`[estimater]` ran on
        // the defaults with only a warning that there was no [estimator] table).
        type Keys = BTreeMap<Spanned<String>, serde::de::IgnoredAny>;
        if let Ok(top) = toml::from_str::<Keys>(src.text)
            && let Some(k) = top
                .keys()
                .find(|k| !crate::sim::scenario::SCENARIO_KEYS.contains(&k.get_ref().as_str()))
        {
            return Err(ScenarioError {
                file: src.file.to_owned(),
                line: Some(src.line(k.span())),
                key: crate::policy::clip(k.get_ref()).into_owned(),
                message: "not a key of a settings file ([estimator]) or of a scenario".into(),
            });
        }
        let mut filter = base.clone();
        let mut ignored = vec![false; filter.sensors.len()];
        let Some(raw) = file.estimator else {
            filter.initial = DEFAULT_INITIAL;
            return Ok(Self {
                filter,
                perturb_initial: true,
                output_rate_hz: 10.0,
                ignored,
                from_file: false,
                start_s: None,
                rest: None,
            });
        };
        let raw = raw.into_inner();
        let deg = core::f64::consts::PI / 180.0;
        let init = &mut filter.initial;
        *init = DEFAULT_INITIAL;
        let k = |n: &str| format!("estimator.{n}");
        if let Some(x) = value(
            &raw.initial_horizontal_sigma_m,
            &src,
            &k("initial_horizontal_sigma_m"),
            false,
            1.0,
        )? {
            init.horizontal_m = x;
        }
        if let Some(x) = value(
            &raw.initial_vertical_sigma_m,
            &src,
            &k("initial_vertical_sigma_m"),
            false,
            1.0,
        )? {
            init.vertical_m = x;
        }
        if let Some(x) = value(
            &raw.initial_velocity_sigma_mps,
            &src,
            &k("initial_velocity_sigma_mps"),
            false,
            1.0,
        )? {
            init.velocity_mps = x;
        }
        if let Some(x) = value(
            &raw.initial_level_sigma_deg,
            &src,
            &k("initial_level_sigma_deg"),
            false,
            deg,
        )? {
            init.level_rad = x;
        }
        if let Some(x) = value(
            &raw.initial_heading_sigma_deg,
            &src,
            &k("initial_heading_sigma_deg"),
            false,
            deg,
        )? {
            if x > 180.0 * deg {
                return Err(err(
                    &src,
                    raw.initial_heading_sigma_deg.as_ref().unwrap().span(),
                    &k("initial_heading_sigma_deg"),
                    "must be at most 180 deg",
                ));
            }
            init.heading_rad = x;
        }
        if let Some(p) = &raw.gate_probability {
            let x = *p.get_ref();
            if !(x > 0.5 && x < 1.0) {
                return Err(err(
                    &src,
                    p.span(),
                    &k("gate_probability"),
                    format!("must be in (0.5, 1), got {x}"),
                ));
            }
            filter.gate_probability = Some(x);
        }
        if raw.gating == Some(false) {
            filter.gate_probability = None;
        }
        if let Some(it) = &raw.iterations {
            let x = *it.get_ref();
            if !(1..=50).contains(&x) {
                return Err(err(
                    &src,
                    it.span(),
                    &k("iterations"),
                    format!("must be in 1..=50, got {x}"),
                ));
            }
            filter.iterations = x as usize;
        }
        if let Some(x) = value(
            &raw.propagation_interval_s,
            &src,
            &k("propagation_interval_s"),
            false,
            1.0,
        )? {
            if x > 10.0 {
                return Err(err(
                    &src,
                    raw.propagation_interval_s.as_ref().unwrap().span(),
                    &k("propagation_interval_s"),
                    "must be at most 10 s",
                ));
            }
            filter.propagation_interval_s = x;
        }
        let output_rate_hz =
            value(&raw.output_rate_hz, &src, &k("output_rate_hz"), false, 1.0)?.unwrap_or(10.0);
        if output_rate_hz > crate::policy::MAX_RATE_HZ {
            return Err(err(
                &src,
                raw.output_rate_hz.as_ref().unwrap().span(),
                &k("output_rate_hz"),
                format!(
                    "must be at most {} Hz (the highest IMU rate), got {output_rate_hz}",
                    crate::policy::MAX_RATE_HZ
                ),
            ));
        }
        let start_s = match &raw.start_s {
            Some(v) => {
                let x = *v.get_ref();
                if !(x.is_finite() && (0.0..=1e9).contains(&x)) {
                    return Err(err(
                        &src,
                        v.span(),
                        &k("start_s"),
                        format!("must be a time in [0, 1e9] s, got {x}"),
                    ));
                }
                Some(x)
            }
            None => None,
        };
        if let Some(it) = &raw.gate_recover_after {
            let x = *it.get_ref();
            if !(0..=1000).contains(&x) {
                return Err(err(
                    &src,
                    it.span(),
                    &k("gate_recover_after"),
                    format!("must be in 0..=1000, got {x}"),
                ));
            }
            filter.gate_recover_after = x as usize;
        }
        let tm = &mut filter.timing;
        for (v, key, slot, zero, max) in [
            (
                &raw.replay_window_s,
                "replay_window_s",
                &mut tm.replay_window_s,
                true,
                3600.0,
            ),
            (
                &raw.recovery_window_s,
                "recovery_window_s",
                &mut tm.recovery_window_s,
                true,
                600.0,
            ),
            (
                &raw.lead_tolerance_s,
                "lead_tolerance_s",
                &mut tm.lead_tolerance_s,
                true,
                3600.0,
            ),
            (
                &raw.max_imu_gap_s,
                "max_imu_gap_s",
                &mut tm.max_imu_gap_s,
                false,
                86_400.0,
            ),
        ] {
            if let Some(x) = value(v, &src, &k(key), zero, 1.0)? {
                if x > max {
                    return Err(err(
                        &src,
                        v.as_ref().map_or(0..0, |s| s.span()),
                        &k(key),
                        format!("must be at most {max} s, got {x}"),
                    ));
                }
                *slot = x;
            }
        }
        if let Some(x) = value(
            &raw.imu_gap_rate_walk_deg_s_per_sqrt_s,
            &src,
            &k("imu_gap_rate_walk_deg_s_per_sqrt_s"),
            true,
            deg,
        )? {
            tm.gap_rate_walk = x;
        }
        if let Some(x) = value(
            &raw.imu_gap_accel_walk_mps2_per_sqrt_s,
            &src,
            &k("imu_gap_accel_walk_mps2_per_sqrt_s"),
            true,
            1.0,
        )? {
            tm.gap_accel_walk = x;
        }
        if let Some(m) = &raw.imu {
            let i = &mut filter.imu;
            let kk = |n: &str| format!("estimator.imu.{n}");
            let dph = deg / 3600.0;
            let set = |slot: &mut f64,
                       v: &Option<Spanned<f64>>,
                       key: &str,
                       scale: f64|
             -> Result<(), ScenarioError> {
                if let Some(x) = value(v, &src, key, true, scale)? {
                    *slot = x;
                }
                Ok(())
            };
            set(
                &mut i.gyro_arw,
                &m.gyro_arw_deg_per_sqrt_h,
                &kk("gyro_arw_deg_per_sqrt_h"),
                deg / 60.0,
            )?;
            set(
                &mut i.accel_vrw,
                &m.accel_vrw_mps_per_sqrt_h,
                &kk("accel_vrw_mps_per_sqrt_h"),
                1.0 / 60.0,
            )?;
            set(
                &mut i.gyro_bias_sigma,
                &m.gyro_bias_sigma_deg_per_h,
                &kk("gyro_bias_sigma_deg_per_h"),
                dph,
            )?;
            set(
                &mut i.gyro_gm.0,
                &m.gyro_gm_sigma_deg_per_h,
                &kk("gyro_gm_sigma_deg_per_h"),
                dph,
            )?;
            set(
                &mut i.accel_bias_sigma,
                &m.accel_bias_sigma_mg,
                &kk("accel_bias_sigma_mg"),
                9.806_65e-3,
            )?;
            set(
                &mut i.accel_gm.0,
                &m.accel_gm_sigma_mg,
                &kk("accel_gm_sigma_mg"),
                9.806_65e-3,
            )?;
            set(
                &mut i.gyro_scale_sigma,
                &m.gyro_scale_factor_sigma_ppm,
                &kk("gyro_scale_factor_sigma_ppm"),
                1e-6,
            )?;
            set(
                &mut i.accel_scale_sigma,
                &m.accel_scale_factor_sigma_ppm,
                &kk("accel_scale_factor_sigma_ppm"),
                1e-6,
            )?;
            if let Some(x) = value(&m.gyro_gm_tau_s, &src, &kk("gyro_gm_tau_s"), false, 1.0)? {
                i.gyro_gm.1 = x;
            }
            if let Some(x) = value(&m.accel_gm_tau_s, &src, &kk("accel_gm_tau_s"), false, 1.0)? {
                i.accel_gm.1 = x;
            }
        }
        for (name, sm) in &raw.sensors {
            let key = format!("estimator.sensors.{name}");
            let Some(idx) = filter.sensors.iter().position(|s| &s.info.name == name) else {
                return Err(err(
                    &src,
                    sm.span(),
                    &key,
                    format!(
                        "the data has no sensor named `{}`",
                        crate::policy::clip(name)
                    ),
                ));
            };
            let sm_in = sm.get_ref();
            let unit = match filter.sensors[idx].info.kind {
                SensorKind::Heading => deg,
                _ => 1.0,
            };
            let m = &mut filter.sensors[idx];
            if let Some(x) = value(&sm_in.sigma, &src, &format!("{key}.sigma"), false, unit)? {
                m.sigma_override = Some(x);
            }
            if let Some(x) = value(
                &sm_in.bias_sigma,
                &src,
                &format!("{key}.bias_sigma"),
                true,
                unit,
            )? {
                m.bias_sigma = x;
            }
            if let Some(x) = value(
                &sm_in.scale_factor_sigma_ppm,
                &src,
                &format!("{key}.scale_factor_sigma_ppm"),
                true,
                1e-6,
            )? {
                if !m.info.kind.has_scale_state() && x > 0.0 {
                    return Err(err(
                        &src,
                        sm.span(),
                        &format!("{key}.scale_factor_sigma_ppm"),
                        "only a DVL has a scale factor state",
                    ));
                }
                m.scale_sigma = x;
            }
            if let Some(x) = value(
                &sm_in.mounting_sigma_deg,
                &src,
                &format!("{key}.mounting_sigma_deg"),
                true,
                deg,
            )? {
                if !m.info.kind.has_mounting_state() && x > 0.0 {
                    return Err(err(
                        &src,
                        sm.span(),
                        &format!("{key}.mounting_sigma_deg"),
                        format!(
                            "a {} sensor has no mounting-misalignment state",
                            m.info.kind.name()
                        ),
                    ));
                }
                m.mounting_sigma_rad = x;
            }
            if let Some(x) = value(
                &sm_in.lever_arm_sigma_m,
                &src,
                &format!("{key}.lever_arm_sigma_m"),
                true,
                1.0,
            )? {
                if !m.info.kind.has_lever_arm() && x > 0.0 {
                    return Err(err(
                        &src,
                        sm.span(),
                        &format!("{key}.lever_arm_sigma_m"),
                        format!("a {} sensor has no lever-arm state", m.info.kind.name()),
                    ));
                }
                m.lever_arm_sigma_m = x;
            }
            if let Some(x) = value(&sm_in.slip_s, &src, &format!("{key}.slip_s"), true, 1.0)? {
                if m.info.kind != SensorKind::Nhc {
                    return Err(err(
                        &src,
                        sm.span(),
                        &format!("{key}.slip_s"),
                        format!(
                            "applies to a non-holonomic constraint, not a {} sensor",
                            m.info.kind.name()
                        ),
                    ));
                }
                m.slip_s = x;
            }
            ignored[idx] = sm_in.ignore;
        }
        Ok(Self {
            filter,
            perturb_initial: raw.perturb_initial.unwrap_or(true),
            output_rate_hz,
            ignored,
            from_file: true,
            start_s,
            rest: raw.rest.map(|r| super::estimator::RestRequest {
                line: src.line(r.span()),
                key_lines: toml::from_str::<RestKeySpans>(src.text)
                    .ok()
                    .and_then(|f| f.estimator?.rest)
                    .map(|keys| {
                        keys.keys()
                            .map(|k| (k.get_ref().clone(), src.line(k.span())))
                            .collect()
                    })
                    .unwrap_or_default(),
                file: src.file.to_owned(),
                steps: r.into_inner(),
                resolved: None,
            }),
        })
    }
}
