//! Standstill detection inside the estimator (`[estimator.rest]`): the detector of
//! [`crate::preproc::rest`] run on the record stream as it is fed, so that a live service on a
//! vehicle without a rest stream, and `aidnav estimate` on a recorded log, get the same
//! zero-angular-rate updates that `aidnav preproc`'s `[rest]` step writes into a dataset.
//!
//! **Same records, same result.** The preprocessing step judges an IMU sample with every
//! odometer reading stamped up to it, wherever it is in the file, and adds the ZARU after the
//! last record stamped at or before its time. Here an IMU sample waits, when an odometer is
//! named, until a reading stamped at or after it has arrived (readings come in stamp order on
//! their stream), and the fixes that arrive after it wait with it (they only move the gravity
//! the detector holds the specific force to, in the step's order); a ZARU judged is fed before
//! the first record stamped after it. With a prompt odometer that is the step's own order,
//! and the estimate is the preprocessed dataset's update for update
//! (`preproc::the_estimator_detects_rest_as_the_preprocessing_step_does`). With a late one the
//! ZARU comes late too, and the estimator replays it where it belongs, so the result is still
//! the on-time one, at the cost of a replay per ZARU. A sample waits at most half the replay
//! window of IMU time (2.5 s by default): an odometer that stops is not waited for, and the
//! windows without readings are then not at rest (the safe side).
//!
//! The ZARU sensor is added after the data's sensors (its index is their count); a
//! measurement of that index from the data is refused as of an unknown sensor, so that only
//! the detector speaks for it.

use std::collections::VecDeque;

use super::{Estimator, Event, FilterError, Refusal, Verdict, refused};
use crate::dataset::records::{Measurement, Record, SensorInfo};
use crate::filter::config::SensorModel;
use crate::filter::settings::EstimatorSettings;
use crate::preproc::rest::{
    RestCounts, RestDetector, RestLimits, RestSteps, check_sensors, sensor_info, zaru_at,
};
use crate::sim::scenario::{Scenario, ScenarioError};

/// `[estimator.rest]` as read, and once resolved against the data's scenario, the detector's
/// sensor index and limits.
#[derive(Clone, Debug, PartialEq)]
pub struct RestRequest {
    /// The table.
    pub steps: RestSteps,
    /// The settings file and the table's line, for errors.
    pub file: String,
    /// 1-based line of the table.
    pub line: usize,
    /// 1-based line of each key set in the table, for errors.
    pub key_lines: Vec<(String, usize)>,
    /// The sensor index and limits ([`EstimatorSettings::resolve_rest`]).
    pub resolved: Option<(u16, RestLimits)>,
}

impl EstimatorSettings {
    /// Resolve `[estimator.rest]` against `scenario` (the data's sensors and IMU model): the
    /// detector's ZARU sensor is appended to the filter's sensors. The same checks as the
    /// preprocessing step's, each error naming the file, line and field. Without the table,
    /// nothing changes; a second call changes nothing either.
    pub fn resolve_rest(&mut self, scenario: &Scenario) -> Result<(), ScenarioError> {
        let Some(req) = self.rest.as_mut() else {
            return Ok(());
        };
        if req.resolved.is_some() {
            return Ok(());
        }
        let infos: Vec<SensorInfo> = self.filter.sensors.iter().map(|s| s.info.clone()).collect();
        let fail = |e: crate::preproc::PreprocError| {
            // The key's own line where the table sets it (a default's error has the table's).
            let key = e.field.strip_prefix("rest.");
            let line = req
                .key_lines
                .iter()
                .find(|(k, _)| Some(k.as_str()) == key)
                .map_or(req.line, |(_, l)| *l);
            ScenarioError {
                file: req.file.clone(),
                line: Some(line),
                key: format!("estimator.{}", e.field),
                message: e.what,
            }
        };
        let odometer = check_sensors(&req.steps, &infos).map_err(fail)?;
        let limits = RestLimits::new(&req.steps, scenario, odometer).map_err(fail)?;
        let index = u16::try_from(infos.len()).map_err(|_| ScenarioError {
            file: req.file.clone(),
            line: Some(req.line),
            key: "estimator.rest".into(),
            message: "the data have too many sensors".into(),
        })?;
        self.filter
            .sensors
            .push(SensorModel::plain(sensor_info(&req.steps.name)));
        self.ignored.push(false);
        req.resolved = Some((index, limits));
        Ok(())
    }

    /// The data's own sensors: the filter's, without the detector's.
    pub fn data_sensor_count(&self) -> usize {
        let n = self.filter.sensors.len();
        match self.rest.as_ref().and_then(|r| r.resolved) {
            Some(_) => n - 1,
            None => n,
        }
    }
}

impl Estimator {
    /// Detect standstill on the fed records and add a ZARU of sensor `index` (the filter's
    /// last, with no measurements of its own in the data) while at rest (see [`RestStream`]).
    pub fn with_rest(mut self, rest: Option<(u16, RestLimits)>) -> Self {
        let wait = 0.5 * self.timing.replay_window_s;
        self.rest = rest.map(|(i, limits)| RestStream::new(i, limits, wait));
        self
    }

    /// The standstill detector, if there is one.
    pub fn rest(&self) -> Option<&RestStream> {
        self.rest.as_ref()
    }

    /// Feed `rec`: without a detector as it is; with one, the ZARU measurements due before
    /// it first, and `rec` refused if it claims the detector's sensor (only the detector
    /// speaks for it).
    pub(super) fn feed_with_rest(
        &mut self,
        rec: &Record,
        events: &mut Vec<Event>,
    ) -> Result<(), FilterError> {
        let Some(rest) = self.rest.as_mut() else {
            return self.feed_one(rec, events);
        };
        let index = rest.index();
        for z in rest.before(rec) {
            self.feed_one(&Record::Measurement(z), events)?;
        }
        let from = events.len();
        match rec {
            Record::Measurement(m) if m.sensor == index => {
                let reason = Refusal::UnknownSensor;
                self.stats[m.sensor as usize].refuse(reason);
                refused(&mut self.finals, events, m, reason);
            }
            _ => self.feed_one(rec, events)?,
        }
        // A measurement stamped beyond the IMU's reach, which the estimator refuses, is not the
        // detector's either: the step takes readings by their stamps and never reaches it, and
        // an odometer's stamp taken here would end the samples' wait for the late readings.
        let future = matches!(rec, Record::Measurement(m) if events[from..].iter().any(|e| {
            matches!(e, Event::Measurement(v) if v.sensor == m.sensor
                && v.t.to_bits() == m.t.to_bits()
                && v.verdict == Verdict::Refused(Refusal::Future))
        }));
        if let Some(r) = self.rest.as_mut()
            && !future
        {
            r.after(rec);
        }
        Ok(())
    }

    /// The end of the stream: the detector's last ZARU measurements fed.
    pub(super) fn finish_rest(&mut self, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let due = self
            .rest
            .as_mut()
            .map(RestStream::finish)
            .unwrap_or_default();
        for z in due {
            self.feed_one(&Record::Measurement(z), events)?;
        }
        Ok(())
    }
}

/// Records the detector may hold back (IMU samples waiting for the odometer and what came
/// after them): beyond this the oldest sample is judged with what has come, so that an IMU that
/// stops while other streams go on (its samples then never time out) cannot fill the memory.
/// At 100 Hz of IMU and 10 Hz of odometer, the 2.5 s wait holds about 300.
pub const MAX_WAITING: usize = 1 << 16;

/// The streaming detector: feed every record through [`RestStream::before`] and
/// [`RestStream::after`], and call [`RestStream::finish`] at the end.
#[derive(Clone, Debug)]
pub struct RestStream {
    index: u16,
    detector: RestDetector,
    /// How long an IMU sample may wait for the odometer [s].
    max_wait_s: f64,
    /// IMU samples and other measurements not yet given to the detector, in arrival order.
    waiting: VecDeque<Record>,
    /// The newest odometer stamp arrived [s].
    odometer_through: f64,
    /// The newest IMU stamp arrived [s].
    newest_imu: f64,
    /// ZARU measurements judged, each fed before the first record stamped after it.
    due: VecDeque<Measurement>,
    /// Odometer readings taken.
    odometer_readings: u64,
}

impl RestStream {
    /// A detector adding ZARU measurements of sensor `index`; an IMU sample waits for the
    /// odometer up to `max_wait_s` of IMU time (a ZARU that late is replayed by the
    /// estimator, so it must be under its replay window).
    pub fn new(index: u16, limits: RestLimits, max_wait_s: f64) -> Self {
        Self {
            index,
            detector: RestDetector::new(limits),
            max_wait_s,
            waiting: VecDeque::new(),
            odometer_through: f64::NEG_INFINITY,
            newest_imu: f64::NEG_INFINITY,
            due: VecDeque::new(),
            odometer_readings: 0,
        }
    }

    /// The ZARU sensor's index.
    pub fn index(&self) -> u16 {
        self.index
    }

    /// How the detector judged its slots so far.
    pub fn counts(&self) -> RestCounts {
        self.detector.counts()
    }

    /// Records held back so far (at most [`MAX_WAITING`] and one).
    pub fn waiting(&self) -> usize {
        self.waiting.len()
    }

    /// The odometer's sensor index and the readings of it taken so far, if one is named.
    pub fn odometer(&self) -> Option<(u16, u64)> {
        self.detector
            .limits()
            .odometer
            .map(|i| (i, self.odometer_readings))
    }

    /// The ZARU measurements to feed before `rec`: those stamped before it.
    pub fn before(&mut self, rec: &Record) -> Vec<Measurement> {
        let t = rec.t();
        let mut out = Vec::new();
        while self.due.front().is_some_and(|z| z.t < t) {
            out.extend(self.due.pop_front());
        }
        out
    }

    /// Take `rec` (after it was fed).
    pub fn after(&mut self, rec: &Record) {
        let odometer = self.detector.limits().odometer;
        match rec {
            // A sample not after the newest is one the detector would leave out.
            Record::Imu(s) if s.t.is_finite() && s.t > self.newest_imu => {
                self.newest_imu = s.t;
                self.waiting.push_back(rec.clone());
            }
            Record::Measurement(m) if m.sensor == self.index => {}
            Record::Measurement(m) if Some(m.sensor) == odometer => {
                self.odometer_readings += 1;
                self.detector.push_measurement(m);
                if m.t.is_finite() {
                    self.odometer_through = self.odometer_through.max(m.t);
                }
            }
            Record::Measurement(m) if self.waiting.is_empty() => self.detector.push_measurement(m),
            Record::Measurement(_) => self.waiting.push_back(rec.clone()),
            _ => {}
        }
        self.drain(false);
    }

    /// The end of the stream: every waiting sample judged, and the ZARU measurements still
    /// due.
    pub fn finish(&mut self) -> Vec<Measurement> {
        self.drain(true);
        self.due.drain(..).collect()
    }

    /// Give the detector what it can judge: a sample once the odometer has a reading stamped
    /// at or after it (or it has waited `max_wait_s`, or without an odometer at once), with
    /// the measurements that came after it.
    fn drain(&mut self, all: bool) {
        let odometer = self.detector.limits().odometer.is_some();
        while let Some(front) = self.waiting.front() {
            if let Record::Imu(s) = front {
                let ready = all
                    || !odometer
                    || self.waiting.len() > MAX_WAITING
                    || s.t <= self.odometer_through + 1e-9
                    || self.newest_imu - s.t >= self.max_wait_s;
                if !ready {
                    break;
                }
                if let Some(t) = self.detector.push_imu(s) {
                    self.due
                        .push_back(zaru_at(t, self.index, self.detector.limits()));
                }
            } else if let Record::Measurement(m) = front {
                self.detector.push_measurement(m);
            }
            self.waiting.pop_front();
        }
    }
}
