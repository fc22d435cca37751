//! The dataset header: the IMU rate, the sensors, the stored scenario and the preprocessing
//! log, as the first message's TOML.

use super::*;

/// Dataset-level information, stored as the first message.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetHeader {
    /// Nominal IMU rate [Hz].
    pub imu_rate_hz: f64,
    /// The aiding sensors, in index order.
    pub sensors: Vec<SensorInfo>,
    /// The scenario file the data was simulated from, if any.
    pub scenario_toml: Option<String>,
    /// The preprocessing steps applied to the data, one line each, in order (`aidnav preproc`).
    pub preprocessing: Vec<String>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct HeaderFile {
    version: u32,
    imu_rate_hz: f64,
    #[serde(default)]
    sensor: Vec<HeaderSensor>,
    scenario: Option<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    preprocessing: Vec<String>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct HeaderSensor {
    name: String,
    kind: String,
    lever_arm_b_m: [f64; 3],
    transponder_e_m: Option<[f64; 3]>,
}

impl DatasetHeader {
    pub(super) fn to_toml(&self) -> String {
        let file = HeaderFile {
            version: DATASET_VERSION,
            imu_rate_hz: self.imu_rate_hz,
            sensor: self
                .sensors
                .iter()
                .map(|s| HeaderSensor {
                    name: s.name.clone(),
                    kind: s.kind.name().to_owned(),
                    lever_arm_b_m: s.lever_arm_b.into(),
                    transponder_e_m: s.transponder_e.map(Into::into),
                })
                .collect(),
            scenario: self.scenario_toml.clone(),
            preprocessing: self.preprocessing.clone(),
        };
        toml::to_string(&file).expect("header serialises")
    }

    pub(super) fn from_toml(text: &str) -> Result<Self, DatasetError> {
        let file: HeaderFile =
            toml::from_str(text).map_err(|e| DatasetError::Header(e.message().to_owned()))?;
        if file.version != DATASET_VERSION {
            return Err(DatasetError::Header(format!(
                "dataset version {} is not supported (this build reads {DATASET_VERSION})",
                file.version
            )));
        }
        let rate = file.imu_rate_hz;
        if !(crate::policy::MIN_IMU_RATE_HZ..=crate::policy::MAX_RATE_HZ).contains(&rate) {
            return Err(DatasetError::Header(format!(
                "imu_rate_hz {rate} is outside [{}, {}] Hz",
                crate::policy::MIN_IMU_RATE_HZ,
                crate::policy::MAX_RATE_HZ
            )));
        }
        let mut names = std::collections::HashSet::new();
        let sensors = file
            .sensor
            .into_iter()
            .enumerate()
            .map(|(i, s)| {
                let bad = |what: String| {
                    DatasetError::Header(format!("sensor {i} `{}`: {what}", clip(&s.name)))
                };
                if let Err(what) = crate::policy::check_name(&s.name) {
                    return Err(bad(what));
                }
                if !names.insert(s.name.clone()) {
                    return Err(bad("the name is used by an earlier sensor".into()));
                }
                let kind = SensorKind::from_name(&s.kind)
                    .ok_or_else(|| bad(format!("unknown kind `{}`", clip(&s.kind))))?;
                if !crate::policy::lever_arm_ok(&s.lever_arm_b_m) {
                    return Err(bad(format!(
                        "lever_arm_b_m {:?} is not finite or longer than {} m",
                        s.lever_arm_b_m,
                        crate::policy::MAX_LEVER_ARM_M
                    )));
                }
                if let Some(t) = s.transponder_e_m {
                    let r = Vector3::from(t).norm();
                    if !(r.is_finite()
                        && r > 6.0e6 + crate::earth::MIN_HEIGHT
                        && r < 6.4e6 + crate::earth::MAX_HEIGHT)
                    {
                        return Err(bad(format!(
                            "transponder_e_m {t:?} is not an ECEF position in the supported height range"
                        )));
                    }
                    if kind != SensorKind::Range {
                        return Err(bad("only a range sensor has a transponder".into()));
                    }
                }
                Ok(SensorInfo {
                    kind,
                    name: s.name,
                    lever_arm_b: Vector3::from(s.lever_arm_b_m),
                    transponder_e: s.transponder_e_m.map(Vector3::from),
                })
            })
            .collect::<Result<_, DatasetError>>()?;
        Ok(Self {
            imu_rate_hz: file.imu_rate_hz,
            sensors,
            scenario_toml: file.scenario,
            preprocessing: file.preprocessing,
        })
    }
}
