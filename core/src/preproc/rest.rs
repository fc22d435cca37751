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
//! The window `(t - window_s, t]` of IMU samples is standstill when all of these hold (each
//! limit is from the IMU model stored in the dataset unless given; `z = 3.29`, two-sided
//! 99.9 % of a normal, `z3 = 4.03`, the 99.9 % radius of a 3-D one):
//! - **turn rate**: the window's mean rate `|w|` is below `OMEGA_IE + z3 (sigma_b + N / sqrt(T))`,
//!   `sigma_b` the gyro bias sigma (random constant and Gauss-Markov, plus any fixed bias),
//!   `N` the angle random walk, `T` the window (`gyro_limit_deg_per_s` overrides it);
//! - **gravity only**: `| |f| - g |` of the mean specific force is below
//!   `z (sigma_ab + g sigma_s + V / sqrt(T))` (accelerometer bias, scale factor and velocity
//!   random walk; `g` the normal gravity at the scenario's start; `accel_limit_mps2`
//!   overrides it);
//! - **no vibration or change**: the scatter of the samples about the window mean,
//!   `sum_k |w_k - w|^2 dt_k / N^2` for the gyro and likewise with `V` for the accelerometer,
//!   is below the 99.9 % quantile of chi-square with `3 (n - 1)` degrees of freedom (what
//!   white noise alone gives), times `noise_factor^2` (1 unless given: a real vehicle's engine
//!   and wind shake it more than the sensor's stated noise, which a log's owner may know);
//! - **wheels still** (only with `odometer`): the odometer has readings in the window and
//!   their mean speed is within `z` of its sigma over their count of zero.
//!
//! An IMU alone cannot tell a straight drive at constant speed from standing (its outputs are
//! the same), so without an odometer such a drive is taken for rest too. A ZARU is still true
//! there (the body does not turn); the filter's rest declaration additionally needs the
//! estimated velocity to be consistent with rest, which a car at speed is not.

use std::collections::VecDeque;

use nalgebra::Vector3;
use serde::Deserialize;

use crate::dataset::records::{ImuSample, MeasValue, Measurement, Record, SensorInfo, SensorKind};
use crate::earth::OMEGA_IE;
use crate::sim::scenario::Scenario;

use super::{PreprocError, bad};

/// Two-sided 99.9 % point of a normal distribution.
const Z1: f64 = 3.290_527;
/// 99.9 % radius of a 3-D standard normal (`sqrt(chi2(0.999, 3))`).
const Z3: f64 = 4.033_589;

/// The `[rest]` table of a preprocessing configuration.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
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
    /// Gravity at rest [m/s^2].
    pub g: f64,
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
                    format!("{x} is not a positive value up to {max}"),
                ))
            }
        };
        let window_s = positive(steps.window_s, "window_s", 60.0)?;
        let rate_hz = positive(steps.rate_hz, "rate_hz", 1000.0)?;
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
                Z1 * (sigma_ab + g * sigma_s + a_model.white / window_s.sqrt())
            }
        };
        Ok(Self {
            window_s,
            period_s: 1.0 / rate_hz,
            sigma_rad_s: sigma,
            gyro_limit,
            accel_limit,
            g,
            gyro_density: g_model.white * factor,
            accel_density: a_model.white * factor,
            odometer,
        })
    }
}

/// One IMU sample as rates: end time, length, angular rate and specific force.
#[derive(Clone, Copy, Debug)]
struct Rates {
    t: f64,
    dt: f64,
    w: Vector3<f64>,
    f: Vector3<f64>,
}

/// Why a window is not standstill (the first test it fails), for the report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NotRest {
    /// Fewer samples than the window should hold, or a sample that is not finite.
    Samples,
    /// The mean turn rate.
    Rate,
    /// The mean specific force is not gravity.
    Gravity,
    /// The gyro samples scatter more than noise.
    GyroScatter,
    /// The accelerometer samples scatter more than noise.
    AccelScatter,
    /// The odometer moves or has no reading.
    Odometer,
}

/// The streaming detector: push the IMU samples and the odometer's readings in time order;
/// [`RestDetector::push_imu`] says when to add a ZARU.
#[derive(Clone, Debug)]
pub struct RestDetector {
    limits: RestLimits,
    imu: VecDeque<Rates>,
    odo: VecDeque<(f64, f64, f64)>,
    now: f64,
    next_emit: f64,
    /// How many windows failed each test (in [`NotRest`] order) and how many passed.
    pub counts: [u64; 7],
}

impl RestDetector {
    /// A detector with these limits.
    pub fn new(limits: RestLimits) -> Self {
        Self {
            limits,
            imu: VecDeque::new(),
            odo: VecDeque::new(),
            now: f64::NEG_INFINITY,
            next_emit: f64::NEG_INFINITY,
            counts: [0; 7],
        }
    }

    /// Its limits.
    pub fn limits(&self) -> &RestLimits {
        &self.limits
    }

    /// An odometer reading (speed and sigma) at `t`.
    pub fn push_odometer(&mut self, t: f64, speed_mps: f64, sigma_mps: f64) {
        self.odo.push_back((t, speed_mps, sigma_mps));
    }

    /// An IMU sample; `Some(t)` when a ZARU at its time `t` is due (the window ending at it is
    /// standstill and the last ZARU is at least a period ago).
    pub fn push_imu(&mut self, s: &ImuSample) -> Option<f64> {
        let dt = s.inc.dt;
        self.imu.push_back(Rates {
            t: s.t,
            dt,
            w: s.inc.dtheta_ib_b.vector() / dt,
            f: s.inc.dv_ib_b.vector() / dt,
        });
        let start = s.t - self.limits.window_s;
        while self.imu.front().is_some_and(|r| r.t - r.dt < start - 1e-9) {
            self.imu.pop_front();
        }
        while self.odo.front().is_some_and(|o| o.0 <= start) {
            self.odo.pop_front();
        }
        self.now = s.t;
        if s.t < self.next_emit - 1e-9 {
            return None;
        }
        let verdict = self.judge();
        self.counts[verdict.map_or(6, |v| v as usize)] += 1;
        if verdict.is_none() {
            // On the grid of whole periods, so that the rate holds over long rests.
            let p = self.limits.period_s;
            self.next_emit = ((s.t + 1e-9) / p).floor() * p + p;
            Some(s.t)
        } else {
            None
        }
    }

    /// Judge the current window: `None` if standstill, else the first test it fails.
    fn judge(&self) -> Option<NotRest> {
        let l = &self.limits;
        let span: f64 = self.imu.iter().map(|r| r.dt).sum();
        let n = self.imu.len();
        // The samples must reach back a whole window (not so at the data's start) and cover
        // at least 90 % of it (lost samples leave gaps).
        let reach = self
            .imu
            .front()
            .map_or(0.0, |r| self.now - (r.t - r.dt) + 0.5 * r.dt);
        if n < 2
            || !(reach >= l.window_s && span >= 0.9 * l.window_s)
            || !self
                .imu
                .iter()
                .all(|r| r.w.iter().chain(r.f.iter()).all(|x| x.is_finite()))
        {
            return Some(NotRest::Samples);
        }
        let w = self.imu.iter().map(|r| r.w * r.dt).sum::<Vector3<f64>>() / span;
        let f = self.imu.iter().map(|r| r.f * r.dt).sum::<Vector3<f64>>() / span;
        if !at_most(w.norm(), l.gyro_limit) {
            return Some(NotRest::Rate);
        }
        if !at_most((f.norm() - l.g).abs(), l.accel_limit) {
            return Some(NotRest::Gravity);
        }
        let bound = crate::stats::chi2_quantile(0.999, 3 * (n - 1));
        let scatter = |density: f64, x: &dyn Fn(&Rates) -> Vector3<f64>, mean: &Vector3<f64>| {
            density <= 0.0
                || self
                    .imu
                    .iter()
                    .map(|r| (x(r) - mean).norm_squared() * r.dt)
                    .sum::<f64>()
                    / (density * density)
                    <= bound
        };
        if !scatter(l.gyro_density, &|r| r.w, &w) {
            return Some(NotRest::GyroScatter);
        }
        if !scatter(l.accel_density, &|r| r.f, &f) {
            return Some(NotRest::AccelScatter);
        }
        if l.odometer.is_some() {
            let k = self.odo.len();
            if k == 0 {
                return Some(NotRest::Odometer);
            }
            let mean = self.odo.iter().map(|o| o.1).sum::<f64>() / k as f64;
            let var = self.odo.iter().map(|o| o.2 * o.2).sum::<f64>() / (k * k) as f64;
            if !at_most(mean.abs(), Z1 * var.sqrt()) {
                return Some(NotRest::Odometer);
            }
        }
        None
    }
}

/// `x <= limit`, false when either is NaN (a window with a NaN is not at rest).
fn at_most(x: f64, limit: f64) -> bool {
    x <= limit
}

/// The ZARU measurement the detector adds at `t` for sensor `index`.
pub fn zaru_at(t: f64, index: u16, limits: &RestLimits) -> Measurement {
    Measurement {
        sensor: index,
        t,
        value: MeasValue::Zaru {
            omega_eb_b: Vector3::zeros(),
            sigma_rad_s: limits.sigma_rad_s,
        },
    }
}

/// Run the detector over `records` (in time order), adding its ZARU measurements after the
/// IMU sample they are due at. Returns the records and the detector (its counts).
pub fn detect(records: Vec<Record>, index: u16, limits: RestLimits) -> (Vec<Record>, RestDetector) {
    let mut d = RestDetector::new(limits);
    let mut out = Vec::with_capacity(records.len() + records.len() / 10);
    for r in records {
        match &r {
            Record::Imu(s) => {
                let due = d.push_imu(s);
                out.push(r);
                if let Some(t) = due {
                    out.push(Record::Measurement(zaru_at(t, index, &limits)));
                }
            }
            Record::Measurement(m) if Some(m.sensor) == limits.odometer => {
                if let MeasValue::Odometer {
                    speed_mps,
                    sigma_mps,
                } = m.value
                {
                    d.push_odometer(m.t, speed_mps, sigma_mps);
                }
                out.push(r);
            }
            _ => out.push(r),
        }
    }
    (out, d)
}

/// The rest intervals of a record stream's added ZARU measurements: runs of measurements of
/// sensor `index` no more than `gap_s` apart, as (first, last) times.
pub fn intervals(records: &[Record], index: u16, gap_s: f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for r in records {
        if let Record::Measurement(m) = r
            && m.sensor == index
        {
            match out.last_mut() {
                Some(last) if m.t - last.1 <= gap_s => last.1 = m.t,
                _ => out.push((m.t, m.t)),
            }
        }
    }
    out
}

/// The sensor the step adds to the dataset's header.
pub(super) fn sensor_info(name: &str) -> SensorInfo {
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
        if steps.name.trim().is_empty() || steps.name.chars().any(char::is_control) {
            return Err(bad("rest.name", "a sensor name expected"));
        }
        if self.header.sensors.iter().any(|s| s.name == steps.name) {
            return Err(bad(
                "rest.name",
                format!(
                    "the dataset already has a sensor `{}`: choose another name",
                    crate::policy::clip(&steps.name)
                ),
            ));
        }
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
        let odometer = match &steps.odometer {
            None => None,
            Some(name) => {
                let i = self
                    .header
                    .sensors
                    .iter()
                    .position(|s| &s.name == name)
                    .ok_or_else(|| {
                        bad(
                            "rest.odometer",
                            format!("no sensor `{}` in the dataset", crate::policy::clip(name)),
                        )
                    })?;
                if self.header.sensors[i].kind != SensorKind::Odometer {
                    return Err(bad(
                        "rest.odometer",
                        format!(
                            "`{name}` is a {} sensor, not an odometer",
                            self.header.sensors[i].kind.name()
                        ),
                    ));
                }
                Some(i as u16)
            }
        };
        let limits = RestLimits::new(steps, &scenario, odometer)?;
        let index = u16::try_from(self.header.sensors.len())
            .map_err(|_| bad("rest", "the dataset has too many sensors"))?;
        let (records, d) = detect(std::mem::take(&mut self.records), index, limits);
        self.records = records;
        let found = intervals(&self.records, index, 1.5 * limits.period_s);
        let at_rest = found
            .iter()
            .map(|(a, b)| b - a + limits.period_s)
            .sum::<f64>()
            + 0.0;
        self.header.sensors.push(sensor_info(&steps.name));
        self.header.scenario_toml = Some(add_scenario_zaru(&text, &steps.name, steps)?);
        let c = d.counts;
        let list: Vec<String> = found
            .iter()
            .take(20)
            .map(|(a, b)| format!("{a:.2}-{b:.2} s"))
            .collect();
        self.report.steps.push(format!(
            "rest: {} ZARU measurements added as `{}` ({} rest intervals, {at_rest:.1} s: {}{}); windows of {} s judged {}: {} at rest, not at rest by samples {}, turn rate {}, gravity {}, gyro scatter {}, accelerometer scatter {}, odometer {}; limits: turn rate {:.4} deg/s, |f| - g {:.4} m/s^2{}",
            c[6],
            steps.name,
            found.len(),
            list.join(", "),
            if found.len() > 20 { ", ..." } else { "" },
            limits.window_s,
            c.iter().sum::<u64>(),
            c[6],
            c[0],
            c[1],
            c[2],
            c[3],
            c[4],
            c[5],
            limits.gyro_limit.to_degrees(),
            limits.accel_limit,
            match &steps.odometer {
                Some(o) => format!(", odometer `{o}` still"),
                None => ", no odometer (a straight drive at constant speed looks like rest)".into(),
            }
        ));
        Ok(())
    }
}

/// The stored scenario with the added ZARU sensor at the end of its `[[sensor]]` list.
fn add_scenario_zaru(text: &str, name: &str, steps: &RestSteps) -> Result<String, PreprocError> {
    let mut t = super::steps::scenario_table(text)?;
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
    Ok(toml::to_string(&t).expect("a table serialises"))
}
