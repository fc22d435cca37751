//! Standstill detection: zero-angular-rate updates for data that do not say when the vehicle
//! stands.
//!
//! A recorded car or rover log has no "at rest" stream, and without one the filter cannot
//! tell standing from creeping: the constraint and the odometer then linearise at the
//! estimate's speed, which at rest is its error, and claim heading information that is not
//! there (README, land vehicles: "At rest"). This step looks at the IMU (and, when named, an
//! odometer) over a sliding window and, while the window looks like standstill, adds a ZARU
//! measurement (zero angular rate relative to the Earth) at `rate_hz` to a new sensor. An
//! applied ZARU declares the rest to the filter (`Filter::at_rest`).
//!
//! The window `(t - window_s, t]` of IMU samples (those that end in it, the one straddling
//! its start included) is standstill when all of these hold (each
//! limit is from the IMU model stored in the dataset unless given; `z = 3.29`, two-sided
//! 99.9 % of a normal, `z3 = 4.03`, the 99.9 % radius of a 3-D one):
//! - **turn rate**: the window's mean rate `|w|` is below `OMEGA_IE + z3 (sigma_b + N / sqrt(T))`,
//!   `sigma_b` the gyro bias sigma (random constant and Gauss-Markov, plus any fixed bias),
//!   `N` the angle random walk, `T` the window (`gyro_limit_deg_per_s` overrides it);
//! - **gravity only**: `| |f| - g |` of the mean specific force is below
//!   `z (sigma_ab + g sigma_s + V / sqrt(T))` (accelerometer bias, scale factor and velocity
//!   random walk, plus 1e-3 m/s^2 for a gravity anomaly; `g` the normal gravity at the latest
//!   position fix, at the scenario's start before the first; `accel_limit_mps2` overrides it);
//! - **no vibration or change**: the scatter of the samples about the window mean,
//!   `sum_k |w_k - w|^2 dt_k / N^2` for the gyro and likewise with `V` for the accelerometer,
//!   is below the 99.9 % quantile of chi-square with `3 (n - 1)` degrees of freedom (what
//!   white noise alone gives), times `noise_factor^2` (1 unless given: a real vehicle's engine
//!   and wind shake it more than the sensor's stated noise, which a log's owner may know);
//! - **wheels still** (only with `odometer`): the odometer has readings stamped in the window
//!   (taken by their stamps, also when delivered late) and their mean speed is within `z`
//!   times its sigma over the square root of their count of zero: with a 0.05 m/s odometer at
//!   10 Hz, speeds below about 5 cm/s count as still, so a crawl at 2 cm/s is taken for rest.
//!
//! The window must be at least 1 s long (a ZARU averages the gyro since the previous one, up
//! to 1 s back, and all of that must lie in a window judged at rest), and a ZARU is added at
//! the first IMU sample of each slot (a grid of whole periods of `1 / rate_hz`) whose window
//! passes, after the other measurements of that time. A dataset that has a ZARU sensor
//! already is refused (a second stream would count the gyro's noise twice).
//!
//! An IMU alone cannot tell a straight drive at constant speed from standing (its outputs are
//! the same), so without an odometer such a drive is taken for rest too. A ZARU is still true
//! there (the body does not turn); the filter's rest declaration additionally needs the
//! estimated velocity to be consistent with rest, which a car at speed is not.

use nalgebra::Vector3;
use serde::Deserialize;

use crate::dataset::records::{SensorInfo, SensorKind};
use crate::earth::OMEGA_IE;
use crate::sim::scenario::Scenario;

use super::{PreprocError, bad};

mod detector;
pub use detector::{NotRest, RestCounts, RestDetector, detect, intervals, zaru_at};

/// Two-sided 99.9 % point of a normal distribution.
const Z1: f64 = 3.290_527;
/// 99.9 % radius of a 3-D standard normal (`sqrt(chi2(0.999, 3))`).
const Z3: f64 = 4.033_589;

/// How far the true gravity may be from the normal gravity the specific force is held to
/// (an anomaly of 100 mGal, more than most places have) [m/s^2].
const GRAVITY_ANOMALY: f64 = 1e-3;

/// The `[rest]` table of a preprocessing configuration.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(
    deny_unknown_fields,
    expecting = "a table of the standstill detector's keys (name, odometer, window_s, rate_hz, sigma_deg_per_s, noise_factor, gyro_limit_deg_per_s, accel_limit_mps2)"
)]
pub struct RestSteps {
    /// Name of the ZARU sensor added to the dataset.
    #[serde(default = "default_name")]
    pub name: String,
    /// Detector window [s].
    #[serde(default = "default_window_s")]
    pub window_s: f64,
    /// ZARU measurements per second while at rest [Hz].
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// Sigma of the ZARU per axis: how much the standing vehicle may still turn [deg/s].
    #[serde(default = "default_sigma")]
    pub sigma_deg_per_s: f64,
    /// An odometer of the dataset whose speed must be zero too.
    pub odometer: Option<String>,
    /// Limit of the window's mean turn rate [deg/s] (default from the IMU model).
    pub gyro_limit_deg_per_s: Option<f64>,
    /// Limit of the mean specific force's difference from gravity [m/s^2] (default from the
    /// IMU model).
    pub accel_limit_mps2: Option<f64>,
    /// The samples' scatter may be this many times the stated white noise [-].
    #[serde(default = "default_noise_factor")]
    pub noise_factor: f64,
}

fn default_name() -> String {
    "rest".to_owned()
}
fn default_window_s() -> f64 {
    1.0
}
fn default_rate_hz() -> f64 {
    10.0
}
fn default_sigma() -> f64 {
    0.01
}
fn default_noise_factor() -> f64 {
    1.0
}

impl Default for RestSteps {
    fn default() -> Self {
        Self {
            name: default_name(),
            window_s: default_window_s(),
            rate_hz: default_rate_hz(),
            sigma_deg_per_s: default_sigma(),
            odometer: None,
            gyro_limit_deg_per_s: None,
            accel_limit_mps2: None,
            noise_factor: default_noise_factor(),
        }
    }
}

/// The detector's resolved limits, in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RestLimits {
    /// Window [s].
    pub window_s: f64,
    /// Interval between ZARU measurements [s].
    pub period_s: f64,
    /// Sigma of each ZARU per axis [rad/s].
    pub sigma_rad_s: f64,
    /// Limit of the window's mean turn rate [rad/s].
    pub gyro_limit: f64,
    /// Limit of `| |f| - g |` of the window's mean specific force [m/s^2].
    pub accel_limit: f64,
    /// Gravity at rest at the start [m/s^2] (the detector follows the position fixes).
    pub g: f64,
    /// Height the gravity is taken at until a fix gives one [m].
    pub h: f64,
    /// Gyro white-noise density times the noise factor [rad/sqrt(s)] (0: no scatter test).
    pub gyro_density: f64,
    /// Accelerometer white-noise density times the noise factor [m/s/sqrt(s)] (0: no scatter
    /// test).
    pub accel_density: f64,
    /// The odometer's sensor index, if its speed must be zero.
    pub odometer: Option<u16>,
}

impl RestLimits {
    /// The limits for `steps` from the IMU model of `scenario`, with the odometer's index.
    pub fn new(
        steps: &RestSteps,
        scenario: &Scenario,
        odometer: Option<u16>,
    ) -> Result<Self, PreprocError> {
        let positive = |x: f64, field: &str, max: f64| {
            if x.is_finite() && x > 0.0 && x <= max {
                Ok(x)
            } else {
                Err(bad(
                    format!("rest.{field}"),
                    format!(
                        "{} is not a positive value up to {max}",
                        crate::policy::show_number(x)
                    ),
                ))
            }
        };
        let window_s = positive(steps.window_s, "window_s", 60.0)?;
        let max_window = crate::filter::models::ZARU_MAX_WINDOW_S;
        if window_s < max_window {
            return Err(bad(
                "rest.window_s",
                format!(
                    "at least {max_window} s: a ZARU averages the gyro since the previous one, over up to {max_window} s, which must be inside a window judged at rest"
                ),
            ));
        }
        let rate_hz = positive(steps.rate_hz, "rate_hz", 1000.0)?;
        if rate_hz > scenario.imu_rate_hz {
            return Err(bad(
                "rest.rate_hz",
                format!(
                    "at most the IMU's rate, {} Hz (a ZARU is added at an IMU sample)",
                    scenario.imu_rate_hz
                ),
            ));
        }
        let sigma = positive(steps.sigma_deg_per_s, "sigma_deg_per_s", 10.0)?.to_radians();
        let factor = positive(steps.noise_factor, "noise_factor", 1e3)?;
        if 1.0 / rate_hz > crate::filter::models::ZARU_MAX_WINDOW_S {
            return Err(bad(
                "rest.rate_hz",
                format!(
                    "at least {} Hz: a ZARU averages the gyro since the previous one, over at most {} s",
                    1.0 / crate::filter::models::ZARU_MAX_WINDOW_S,
                    crate::filter::models::ZARU_MAX_WINDOW_S
                ),
            ));
        }
        let g_model = &scenario.imu.gyro;
        let a_model = &scenario.imu.accel;
        let (lat, _) = scenario.trajectory.position.lat_lon();
        let g = crate::earth::normal_gravity(lat.sin(), scenario.trajectory.position.h);
        let gyro_limit = match steps.gyro_limit_deg_per_s {
            Some(x) => positive(x, "gyro_limit_deg_per_s", 100.0)?.to_radians(),
            None => {
                let sigma_b = g_model.bias_sigma.hypot(g_model.gm_sigma) + g_model.bias.norm();
                OMEGA_IE + Z3 * (sigma_b + g_model.white / window_s.sqrt())
            }
        };
        let accel_limit = match steps.accel_limit_mps2 {
            Some(x) => positive(x, "accel_limit_mps2", 10.0)?,
            None => {
                let sigma_ab = a_model.bias_sigma.hypot(a_model.gm_sigma) + a_model.bias.norm();
                let sigma_s = a_model.scale_sigma + a_model.scale.amax();
                Z1 * (sigma_ab + g * sigma_s + a_model.white / window_s.sqrt()) + GRAVITY_ANOMALY
            }
        };
        Ok(Self {
            window_s,
            period_s: 1.0 / rate_hz,
            sigma_rad_s: sigma,
            gyro_limit,
            accel_limit,
            g,
            h: scenario.trajectory.position.h,
            gyro_density: g_model.white * factor,
            accel_density: a_model.white * factor,
            odometer,
        })
    }
}

/// The checks of a detector's sensors against the data's `sensors`: a valid name that no
/// sensor has, no ZARU sensor already (a second stream would count the gyro's noise twice),
/// and the odometer, if one is named, among them; returns the odometer's index. Errors name
/// the field under `rest.`.
pub fn check_sensors(
    steps: &RestSteps,
    sensors: &[SensorInfo],
) -> Result<Option<u16>, PreprocError> {
    crate::policy::check_name(&steps.name).map_err(|e| bad("rest.name", e))?;
    if let Some(z) = sensors.iter().find(|s| s.kind == SensorKind::Zaru) {
        return Err(bad(
            "rest",
            format!(
                "the data have a ZARU sensor already, `{}`: a second stream would count the gyro's noise twice",
                crate::policy::clip(&z.name)
            ),
        ));
    }
    if sensors.iter().any(|s| s.name == steps.name) {
        return Err(bad(
            "rest.name",
            format!(
                "the data already have a sensor `{}`: choose another name",
                crate::policy::clip(&steps.name)
            ),
        ));
    }
    let Some(name) = &steps.odometer else {
        return Ok(None);
    };
    let i = sensors
        .iter()
        .position(|s| &s.name == name)
        .ok_or_else(|| {
            bad(
                "rest.odometer",
                format!("no sensor `{}` in the data", crate::policy::clip(name)),
            )
        })?;
    if sensors[i].kind != SensorKind::Odometer {
        return Err(bad(
            "rest.odometer",
            format!(
                "`{name}` is a {} sensor, not an odometer",
                sensors[i].kind.name()
            ),
        ));
    }
    Ok(Some(i as u16))
}

/// The sensor the step adds to the dataset's header.
pub fn sensor_info(name: &str) -> SensorInfo {
    SensorInfo {
        name: name.to_owned(),
        kind: SensorKind::Zaru,
        lever_arm_b: Vector3::zeros(),
        transponder_e: None,
    }
}

impl super::Run<'_> {
    /// The last step, standstill detection: a ZARU sensor added to the dataset (its header and
    /// its stored scenario) and its measurements while the detector finds the vehicle at rest.
    pub(super) fn rest_detection(&mut self, steps: Option<&RestSteps>) -> Result<(), PreprocError> {
        let Some(steps) = steps else { return Ok(()) };
        let odometer = check_sensors(steps, &self.header.sensors)?;
        let text = self.header.scenario_toml.clone().ok_or_else(|| {
            bad(
                "rest",
                "the dataset stores no scenario, so no IMU model to set the detector's limits from",
            )
        })?;
        let scenario = Scenario::parse(
            crate::sim::scenario::Source::new("the dataset's stored scenario", &text),
            &crate::sim::builtin::sensor_spec,
        )
        .map_err(|e| bad("rest", format!("the dataset's stored scenario: {e}")))?;
        let limits = RestLimits::new(steps, &scenario, odometer)?;
        let index = u16::try_from(self.header.sensors.len())
            .map_err(|_| bad("rest", "the dataset has too many sensors"))?;
        let (records, d) = detect(std::mem::take(&mut self.records), index, limits);
        self.records = records;
        // Slots are a period apart, or an IMU interval when the IMU is slower; the report's
        // intervals join across gaps shorter than the window (a slot or two missed by chance:
        // each test rejects 0.1 % of windows at rest).
        let slot = limits.period_s.max(1.0 / scenario.imu_rate_hz);
        let found = intervals(&self.records, index, limits.window_s.max(1.5 * slot));
        let c = d.counts();
        let at_rest = c.at_rest as f64 * slot;
        self.header.sensors.push(sensor_info(&steps.name));
        let (stored, dropped) = add_scenario_zaru(&text, &steps.name, steps)?;
        self.header.scenario_toml = Some(stored);
        let list: Vec<String> = found
            .iter()
            .take(20)
            .map(|(a, b)| format!("{a:.2}-{b:.2} s"))
            .collect();
        let n = c.not_rest;
        self.report.steps.push(format!(
            "rest: {} ZARU measurements added as `{}` ({} rest intervals joined across gaps under {} s, {at_rest:.1} s at rest{}{}{}); {} slots judged on windows of {} s: {} at rest, not at rest by samples {}, turn rate {}, gravity {}, gyro scatter {}, accelerometer scatter {}, odometer {}; limits: turn rate {:.4} deg/s, |f| - g {:.4} m/s^2{}",
            c.at_rest,
            steps.name,
            found.len(),
            limits.window_s.max(1.5 * slot),
            if found.is_empty() { "" } else { ": " },
            list.join(", "),
            if found.len() > 20 { ", ..." } else { "" },
            c.slots,
            limits.window_s,
            c.at_rest,
            n[0],
            n[1],
            n[2],
            n[3],
            n[4],
            n[5],
            limits.gyro_limit.to_degrees(),
            limits.accel_limit,
            match &steps.odometer {
                Some(o) => format!(", odometer `{o}` still"),
                None => ", no odometer (a straight drive at constant speed looks like rest)".into(),
            }
        ));
        if dropped {
            self.report.steps.push(
                "rest: the stored scenario's [estimator.rest] removed (the dataset has its rest \
                 stream now; a second detector would count the gyro's noise twice)"
                    .into(),
            );
        }
        Ok(())
    }
}

/// The stored scenario with the added ZARU sensor at the end of its `[[sensor]]` list, and
/// without its `[estimator.rest]` (true if it had one): the estimator's detector would refuse
/// the dataset that now has a rest stream.
fn add_scenario_zaru(
    text: &str,
    name: &str,
    steps: &RestSteps,
) -> Result<(String, bool), PreprocError> {
    let mut t = super::steps::scenario_table(text)?;
    let dropped = match t.get_mut("estimator") {
        Some(toml::Value::Table(e)) => e.remove("rest").is_some(),
        _ => false,
    };
    let mut s = toml::Table::new();
    s.insert("name".into(), toml::Value::String(name.to_owned()));
    s.insert("kind".into(), toml::Value::String("zaru".into()));
    s.insert(
        "sigma_deg_per_s".into(),
        toml::Value::Float(steps.sigma_deg_per_s),
    );
    let mut timing = toml::Table::new();
    timing.insert("rate_hz".into(), toml::Value::Float(steps.rate_hz));
    s.insert("timing".into(), toml::Value::Table(timing));
    match t.get_mut("sensor") {
        Some(toml::Value::Array(a)) => a.push(toml::Value::Table(s)),
        Some(_) => return Err(bad("rest", "the stored scenario's `sensor` is not a list")),
        None => {
            t.insert(
                "sensor".into(),
                toml::Value::Array(vec![toml::Value::Table(s)]),
            );
        }
    }
    Ok((toml::to_string(&t).expect("a table serialises"), dropped))
}
