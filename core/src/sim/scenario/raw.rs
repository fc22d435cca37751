//! The scenario file as TOML gives it: raw tables with every value spanned, located values,
//! and the merge of a scenario's table over a ready-made specification's.

use super::*;

/// Where a value came from.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Loc {
    pub(super) file: String,
    pub(super) line: Option<usize>,
}

impl Loc {
    pub(super) fn err(&self, key: &str, message: impl Into<String>) -> ScenarioError {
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
pub(super) struct Val<T> {
    pub(super) v: T,
    pub(super) at: Loc,
}

pub(super) fn lift<T>(s: Option<Spanned<T>>, src: &Source<'_>) -> Option<Val<T>> {
    s.map(|s| {
        let span = s.span();
        Val {
            at: src.loc(span),
            v: s.into_inner(),
        }
    })
}

pub(super) fn parse_toml<T: for<'de> Deserialize<'de>>(
    src: &Source<'_>,
) -> Result<T, ScenarioError> {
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

/// The top-level keys of a scenario file: [`RawScenario`]'s fields (a test holds them
/// together). A settings file (`estimate -c`) may hold these and nothing else.
pub(crate) const SCENARIO_KEYS: [&str; 11] = [
    "name",
    "description",
    "seed",
    "duration_s",
    "truth_csv_rate_hz",
    "max_substep_s",
    "initial",
    "segment",
    "imu",
    "sensor",
    "estimator",
];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawScenario {
    pub(super) name: Option<String>,
    pub(super) description: Option<String>,
    pub(super) seed: Spanned<u64>,
    pub(super) duration_s: Option<Spanned<f64>>,
    pub(super) truth_csv_rate_hz: Option<Spanned<f64>>,
    pub(super) max_substep_s: Option<Spanned<f64>>,
    pub(super) initial: Spanned<RawInitial>,
    #[serde(default)]
    pub(super) segment: Vec<Spanned<RawSegment>>,
    pub(super) imu: Spanned<RawImu>,
    #[serde(default)]
    pub(super) sensor: Vec<Spanned<RawSensor>>,
    /// Estimator settings live in the same file; the simulator does not read them.
    #[allow(dead_code)]
    pub(super) estimator: Option<toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawInitial {
    pub(super) lat_deg: Option<Spanned<f64>>,
    pub(super) lon_deg: Option<Spanned<f64>>,
    pub(super) n_vector: Option<Spanned<[f64; 3]>>,
    pub(super) h_m: Spanned<f64>,
    pub(super) roll_deg: Spanned<f64>,
    pub(super) pitch_deg: Spanned<f64>,
    pub(super) heading_deg: Spanned<f64>,
    pub(super) v_n_mps: Spanned<[f64; 3]>,
    pub(super) wander_deg: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub(super) enum RawProfile {
    Constant([f64; 3]),
    Piecewise { t_s: Vec<f64>, value: Vec<[f64; 3]> },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSegment {
    pub(super) duration_s: Spanned<f64>,
    pub(super) omega_lb_b_deg_s: Option<Spanned<RawProfile>>,
    pub(super) vdot_eb_b_mps2: Option<Spanned<RawProfile>>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
pub(super) enum RawParam {
    Constant(f64),
    Steps { t_s: Vec<f64>, value: Vec<f64> },
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawInterval {
    pub(super) start_s: f64,
    pub(super) end_s: f64,
    pub(super) rate_hz: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTiming {
    pub(super) rate_hz: Option<f64>,
    pub(super) start_s: Option<f64>,
    pub(super) intervals: Option<Vec<RawInterval>>,
    pub(super) times_s: Option<Vec<f64>>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawDropout {
    pub(super) t_s: f64,
    pub(super) samples: u64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawWildPoint {
    pub(super) t_s: f64,
    pub(super) north_m: f64,
    pub(super) east_m: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTransponder {
    pub(super) lat_deg: f64,
    pub(super) lon_deg: f64,
    pub(super) h_m: f64,
}

/// Declares a raw table whose every key is optional and spanned, the same table with locations
/// resolved, and the merge of a scenario's table over a spec file's.
macro_rules! mergeable {
    ($raw:ident, $merged:ident { $($field:ident : $ty:ty),* $(,)? }) => {
        #[derive(Debug, Default, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub(super) struct $raw {
            $(pub(super) $field: Option<Spanned<$ty>>,)*
        }
        // Every key is accepted; some (`spec`, `description`) are only read before the merge.
        #[derive(Debug, Default)]
        #[allow(dead_code)]
        pub(super) struct $merged {
            $(pub(super) $field: Option<Val<$ty>>,)*
        }
        impl $merged {
            /// `top` (the scenario) over `base` (a spec file).
            pub(super) fn merge(top: $raw, top_src: &Source<'_>, base: Option<($raw, &Source<'_>)>) -> Self {
                let (base, base_src) = match base {
                    Some((b, s)) => (b, Some(s)),
                    None => ($raw::default(), None),
                };
                Self {
                    $($field: lift(top.$field, top_src).or_else(|| base_src.and_then(|s| lift(base.$field, s))),)*
                }
            }
            /// `top` (the scenario's table) over the specification it names in `spec`, if it
            /// names one; `key` is where that name stands, for the error when there is no such
            /// specification.
            pub(super) fn resolve(
                top: $raw,
                key: &str,
                src: &Source<'_>,
                resolve: &SpecResolver<'_>,
            ) -> Result<Self, ScenarioError> {
                let spec = match &top.spec {
                    Some(name) => Some(load_spec(name.get_ref(), key, &src.loc(name.span()), resolve)?),
                    None => None,
                };
                Ok(match &spec {
                    Some((file, text)) => {
                        let spec_src = Source::new(file, text);
                        Self::merge(top, src, Some((parse_toml(&spec_src)?, &spec_src)))
                    }
                    None => Self::merge(top, src, None),
                })
            }
            /// Keys that are set, with their locations.
            #[allow(dead_code)]
            pub(super) fn set_keys(&self) -> Vec<(&'static str, Loc)> {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// [`SCENARIO_KEYS`] are [`RawScenario`]'s fields, in order: serde's refusal of an
    /// unknown key lists the fields it expects.
    #[test]
    fn the_scenario_keys_are_the_raw_scenarios_fields() {
        let e = toml::from_str::<RawScenario>("not_a_key = 1\n").unwrap_err();
        let listed: Vec<String> = SCENARIO_KEYS.iter().map(|k| format!("`{k}`")).collect();
        let want = format!("expected one of {}", listed.join(", "));
        assert!(e.message().contains(&want), "{}\nwant {want}", e.message());
    }
}
