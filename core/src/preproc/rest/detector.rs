//! The streaming standstill detector and its pass over a record stream (tested in
//! `core/tests/it/rest.rs`; the settings and the step are in [`super`]).

use std::collections::VecDeque;

use nalgebra::Vector3;

use super::{RestLimits, Z1};
use crate::dataset::records::{ImuSample, MeasValue, Measurement, Record};

/// One IMU sample as rates: end time, length, angular rate and specific force (zero when not
/// finite, with `finite` false).
#[derive(Clone, Copy, Debug)]
struct Rates {
    t: f64,
    dt: f64,
    w: Vector3<f64>,
    f: Vector3<f64>,
    finite: bool,
}

/// Running sums over the window's samples: time, `w dt`, `f dt`, `|w|^2 dt`, `|f|^2 dt` and
/// the count of samples that are not finite.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    span: f64,
    sw: Vector3<f64>,
    sf: Vector3<f64>,
    qw: f64,
    qf: f64,
    bad: usize,
}

impl Sums {
    fn add(&mut self, r: &Rates, sign: f64) {
        self.span += sign * r.dt;
        self.sw += r.w * (sign * r.dt);
        self.sf += r.f * (sign * r.dt);
        self.qw += sign * r.w.norm_squared() * r.dt;
        self.qf += sign * r.f.norm_squared() * r.dt;
        if !r.finite {
            if sign > 0.0 {
                self.bad += 1;
            } else {
                self.bad -= 1;
            }
        }
    }
}

/// Why a window is not standstill (the first test it fails), for the report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NotRest {
    /// The samples do not reach back a whole window or cover less than 90 % of it, or one is
    /// not finite.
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

/// How the detector judged its slots (one every `1 / rate_hz` on the grid of whole periods).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RestCounts {
    /// Slots judged.
    pub slots: u64,
    /// At rest (a ZARU added).
    pub at_rest: u64,
    /// Not at rest, by the first test each failed, in [`NotRest`] order.
    pub not_rest: [u64; 6],
}

/// The streaming detector. Push the IMU samples in time order, the odometer's readings with
/// stamps up to the IMU's time before its sample (any order among themselves), and position
/// fixes as they come (for the gravity); [`RestDetector::push_imu`] says when to add a ZARU.
#[derive(Clone, Debug)]
pub struct RestDetector {
    limits: RestLimits,
    imu: VecDeque<Rates>,
    sums: Sums,
    since_exact: u32,
    odo: Vec<(f64, f64, f64)>,
    g: f64,
    now: f64,
    next_slot: f64,
    counts: RestCounts,
}

impl RestDetector {
    /// A detector with these limits.
    pub fn new(limits: RestLimits) -> Self {
        Self {
            limits,
            imu: VecDeque::new(),
            sums: Sums::default(),
            since_exact: 0,
            odo: Vec::new(),
            g: limits.g,
            now: f64::NEG_INFINITY,
            next_slot: f64::NEG_INFINITY,
            counts: RestCounts::default(),
        }
    }

    /// Its limits.
    pub fn limits(&self) -> &RestLimits {
        &self.limits
    }

    /// How it judged its slots so far.
    pub fn counts(&self) -> RestCounts {
        self.counts
    }

    /// An odometer reading (speed and sigma) stamped `t`.
    pub fn push_odometer(&mut self, t: f64, speed_mps: f64, sigma_mps: f64) {
        self.odo.push((t, speed_mps, sigma_mps));
    }

    /// A position fix: the gravity the specific force is held to is the normal gravity there
    /// (the height only when the fix has one).
    pub fn push_position(&mut self, n_e: &Vector3<f64>, h: Option<f64>) {
        let h = h.unwrap_or(self.limits.h);
        if n_e.iter().all(|x| x.is_finite()) && h.is_finite() && h.abs() < 1e5 {
            let sin_lat = (n_e.z / n_e.norm()).clamp(-1.0, 1.0);
            self.g = crate::earth::normal_gravity(sin_lat, h);
            self.limits.h = h;
        }
    }

    /// A measurement of the stream: a position fix (for the gravity) or a reading of the
    /// configured odometer; anything else is not the detector's.
    pub fn push_measurement(&mut self, m: &Measurement) {
        match m.value {
            MeasValue::Odometer {
                speed_mps,
                sigma_mps,
            } if Some(m.sensor) == self.limits.odometer => {
                self.push_odometer(m.t, speed_mps, sigma_mps)
            }
            MeasValue::Position {
                n_e,
                h,
                sigma_height_m,
                ..
            } => self.push_position(&n_e, sigma_height_m.map(|_| h)),
            _ => {}
        }
    }

    /// An IMU sample; `Some(t)` when a ZARU at its time `t` is due: `t` is the first sample at
    /// or after the next slot, and the window `(t - window_s, t]` is standstill.
    pub fn push_imu(&mut self, s: &ImuSample) -> Option<f64> {
        // A sample without a finite time, or not after the last one, is left out (as the
        // estimator leaves it out).
        if !(s.t.is_finite() && s.t > self.now) {
            return None;
        }
        let dt = s.inc.dt;
        let (w, f) = (s.inc.dtheta_ib_b.vector() / dt, s.inc.dv_ib_b.vector() / dt);
        let finite = dt.is_finite() && dt > 0.0 && w.iter().chain(f.iter()).all(|x| x.is_finite());
        let r = if finite {
            Rates {
                t: s.t,
                dt,
                w,
                f,
                finite,
            }
        } else {
            Rates {
                t: s.t,
                dt: if dt.is_finite() && dt > 0.0 { dt } else { 0.0 },
                w: Vector3::zeros(),
                f: Vector3::zeros(),
                finite,
            }
        };
        self.imu.push_back(r);
        self.sums.add(&r, 1.0);
        // Samples that end at or before the window's start leave it (one that straddles the
        // start stays, so the samples reach back at least the whole window at any rate).
        let start = s.t - self.limits.window_s;
        while self.imu.front().is_some_and(|x| x.t <= start + 1e-9) {
            let x = self.imu.pop_front().expect("a front sample");
            self.sums.add(&x, -1.0);
        }
        // The running sums, summed afresh now and then (rounding).
        self.since_exact += 1;
        if self.since_exact >= 4096 {
            let mut fresh = Sums::default();
            for x in &self.imu {
                fresh.add(x, 1.0);
            }
            self.sums = fresh;
            self.since_exact = 0;
        }
        self.now = s.t;
        if s.t < self.next_slot - 1e-9 {
            return None;
        }
        let p = self.limits.period_s;
        self.next_slot = ((s.t + 1e-9) / p).floor() * p + p;
        self.odo.retain(|o| o.0 > start);
        let verdict = self.judge();
        self.counts.slots += 1;
        match verdict {
            None => {
                self.counts.at_rest += 1;
                Some(s.t)
            }
            Some(v) => {
                self.counts.not_rest[v as usize] += 1;
                None
            }
        }
    }

    /// Judge the current window: `None` if standstill, else the first test it fails.
    fn judge(&self) -> Option<NotRest> {
        let l = &self.limits;
        let n = self.imu.len();
        let Some(front) = self.imu.front() else {
            return Some(NotRest::Samples);
        };
        let reach = self.now - (front.t - front.dt);
        let Sums {
            span,
            sw,
            sf,
            qw,
            qf,
            bad,
        } = self.sums;
        if n < 2 || bad > 0 || !(reach >= l.window_s - 1e-9 && span >= 0.9 * l.window_s) {
            return Some(NotRest::Samples);
        }
        let (w, f) = (sw / span, sf / span);
        if !at_most(w.norm(), l.gyro_limit) {
            return Some(NotRest::Rate);
        }
        if !at_most((f.norm() - self.g).abs(), l.accel_limit) {
            return Some(NotRest::Gravity);
        }
        // sum |x_k - mean|^2 dt_k = sum |x_k|^2 dt_k - |sum x_k dt_k|^2 / span.
        let bound = crate::stats::chi2_quantile(0.999, 3 * (n - 1));
        let scatter = |density: f64, q: f64, s: &Vector3<f64>| {
            density <= 0.0 || at_most((q - s.norm_squared() / span) / (density * density), bound)
        };
        if !scatter(l.gyro_density, qw, &sw) {
            return Some(NotRest::GyroScatter);
        }
        if !scatter(l.accel_density, qf, &sf) {
            return Some(NotRest::AccelScatter);
        }
        if l.odometer.is_some() {
            let now = self.now;
            let inside: Vec<_> = self.odo.iter().filter(|o| o.0 <= now + 1e-9).collect();
            let k = inside.len();
            if k == 0 {
                return Some(NotRest::Odometer);
            }
            let mean = inside.iter().map(|o| o.1).sum::<f64>() / k as f64;
            let var = inside.iter().map(|o| o.2 * o.2).sum::<f64>() / (k * k) as f64;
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

/// Run the detector over `records` (in time order of the IMU; measurements may be late),
/// adding each ZARU after the last record stamped at or before its time, so that it comes
/// after that epoch's other measurements (the estimator takes an epoch's measurements in
/// sensor order, and the added sensor is the last). The odometer's readings are taken by
/// their stamps, wherever they are in the stream. Returns the records and the detector.
pub fn detect(records: Vec<Record>, index: u16, limits: RestLimits) -> (Vec<Record>, RestDetector) {
    let mut d = RestDetector::new(limits);
    let is_odometer = |m: &Measurement| Some(m.sensor) == limits.odometer;
    let mut odo: Vec<Measurement> = records
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) if is_odometer(m) => Some(*m),
            _ => None,
        })
        .collect();
    odo.sort_by(|a, b| a.t.total_cmp(&b.t));
    let mut next_odo = 0;
    let mut out = Vec::with_capacity(records.len() + records.len() / 10);
    let mut pending: Option<Measurement> = None;
    for r in records {
        if let Some(z) = pending
            && r.t() > z.t
        {
            out.push(Record::Measurement(z));
            pending = None;
        }
        match &r {
            Record::Imu(s) => {
                while next_odo < odo.len() && odo[next_odo].t <= s.t + 1e-9 {
                    d.push_measurement(&odo[next_odo]);
                    next_odo += 1;
                }
                if let Some(t) = d.push_imu(s) {
                    pending = Some(zaru_at(t, index, &limits));
                }
            }
            // The odometer's readings go in by their stamps (above).
            Record::Measurement(m) if !is_odometer(m) => d.push_measurement(m),
            _ => {}
        }
        out.push(r);
    }
    if let Some(z) = pending {
        out.push(Record::Measurement(z));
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
