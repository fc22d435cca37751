//! Gate recovery by replay. After `gate_recover_after` consecutive rejections of one sensor
//! the filter takes its own prediction, not the sensor, to be wrong (a wild point seldom comes
//! that many times in a row; a filter whose covariance grew too little over an outage of the
//! aiding rejects every fix after it). The recovery used to inflate the covariance at the
//! measurement that ended the run of rejections: a smoother takes such an inflation for a
//! burst of process noise at that instant, so no measurement after it reaches back across it
//! (on the NaveGo rover the smoothed error stayed at 13 m two seconds before the first fix the
//! filter took after the last outage).
//!
//! Instead, the filter is run again from the first rejected measurement of the run with that
//! sensor's gate open: the rejected measurements are used, in order, as plain updates at their
//! own times, so a smoother carries them back across the interval before them (an outage).
//! The measurement that asked for the recovery then goes through the recovery of before
//! ([`super::Gate::Recover`]): if it is still above the gate after them (a filter that has
//! diverged, its covariance too small for what its model misses all along, e.g. an unmodelled
//! sensor bias, is not pulled back by a few plain updates), the covariance is inflated until
//! its NIS equals its dimension and the fading memory follows ([`super::RECOVERY_WINDOW`]);
//! otherwise it is a plain update too. A recovery is asked for only by a measurement that
//! would itself be rejected: a run of wild points followed by a good measurement stays
//! rejected. The recovery inflates at once, as before, when the first rejected measurement is
//! older than [`super::TimingOptions::recovery_window_s`] or than the state kept, or when that
//! run was reopened once already. When another recovery is pending in the same record, the
//! measurement goes through the inflation too, but that pass is thrown away by the pending
//! re-run, where the measurement may ask again.

use super::*;
use crate::filter::models::MeasurementModel;

/// A recovery by replay: the gate of `sensor` open over `[from_t, to_t)`, the recovery of
/// before at `to_t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Reopening {
    /// The sensor [index].
    sensor: u16,
    /// Its first rejected measurement of the run of rejections [s].
    from_t: f64,
    /// The measurement that asked for the recovery [s].
    pub(super) to_t: f64,
}

/// A recovery asked for while a record was being fed: what to undo of that record's
/// processing after the request (its later events and rows are the re-run's to emit).
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Request {
    reopening: Reopening,
    /// Length of the event list being filled when it was asked for.
    events_len: usize,
    /// The estimator's row counter then.
    rows_emitted: u64,
    /// The other sensors applied, and reported, at the asking measurement's epoch before the
    /// request: without replay, one after the asking sensor in sensor order may be among them
    /// (it came first, and a later one is applied as it comes).
    reported_at_epoch: Vec<u16>,
}

impl Estimator {
    /// Ask for a recovery by replay for `m`, the sensor's measurement after a run of
    /// rejections whose own NIS is above the gate (see the module): `true` when one will run,
    /// at the end of the record being fed; `m` is then not applied, and what the rest of the
    /// record does is undone before the re-run.
    fn ask_recovery(&mut self, m: &Measurement, events_len: usize) -> bool {
        let i = m.sensor as usize;
        let Some(from_t) = self.core.first_rejected[i] else {
            return false;
        };
        if self.timing.recovery_window_s <= 0.0
            || self.recovery.is_some()
            || m.t - from_t > self.timing.recovery_window_s
            || self.reopening_over(m.sensor, from_t).is_some()
            || !self
                .checkpoints
                .iter()
                .any(|c| c.core.filter.nav().t <= from_t)
        {
            return false;
        }
        let reopening = Reopening {
            sensor: m.sensor,
            from_t,
            to_t: m.t,
        };
        self.reopenings.push(reopening);
        let (t, applied) = &self.applied_epoch;
        let reported_at_epoch = if *t == m.t {
            applied.iter().copied().filter(|&s| s != m.sensor).collect()
        } else {
            Vec::new()
        };
        self.recovery = Some(Request {
            reopening,
            events_len,
            rows_emitted: self.rows_emitted,
            reported_at_epoch,
        });
        true
    }

    /// Run the recoveries asked for while feeding a record into `events`. What that record
    /// did after the request is undone (its events dropped, its rows to be emitted again); of
    /// the re-run's events only the rows it reaches first and the measurements from the one
    /// that asked for the recovery on (in time, then sensor order) are reported (the earlier
    /// ones were reported when they came; the final stream has their new verdicts). A re-run
    /// may ask for another recovery (another sensor's, or a later run of rejections): it is
    /// undone and run the same way.
    pub(super) fn run_recoveries(&mut self, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let Some(mut req) = self.recovery.take() else {
            return Ok(());
        };
        events.truncate(req.events_len);
        // Measurements before this key were reported already: before the first request, or by
        // an earlier re-run of this chain (a re-run may ask at an earlier key than its own).
        let mut reported: Option<(f64, u16)> = None;
        // And those the first pass applied at the request's epoch out of sensor order.
        let first_epoch = (
            req.reopening.to_t,
            std::mem::take(&mut req.reported_at_epoch),
        );
        let seen_first = |t: f64, s: u16| t == first_epoch.0 && first_epoch.1.contains(&s);
        loop {
            self.rows_emitted = req.rows_emitted;
            let r = req.reopening;
            let c = self
                .checkpoints
                .iter()
                .rposition(|c| c.core.filter.nav().t <= r.from_t)
                .expect("a recovery has a checkpoint before it");
            events.push(Event::Recovered {
                sensor: r.sensor,
                from_t: r.from_t,
                to_t: r.to_t,
            });
            let mut rerun = Vec::new();
            self.rerun_from(c, flags::GATE_RECOVERY, &mut rerun)?;
            let next = self.recovery.take();
            if let Some(n) = &next {
                rerun.truncate(n.events_len);
            }
            // Measurements at the recovery's epoch of sensors before it were applied, and
            // reported, before the request.
            let key = match reported {
                Some((t, s)) if (t, s) > (r.to_t, r.sensor) => (t, s),
                _ => (r.to_t, r.sensor),
            };
            reported = Some(key);
            events.extend(rerun.into_iter().filter(|e| match e {
                Event::Measurement(v) => {
                    (v.t > key.0 || (v.t == key.0 && v.sensor >= key.1))
                        && !seen_first(v.t, v.sensor)
                }
                Event::Row(_) => true,
                _ => false,
            }));
            match next {
                Some(n) => req = n,
                None => return Ok(()),
            }
        }
    }

    /// The reopening of `sensor` whose interval `[from_t, to_t]` holds `t`, if any.
    fn reopening_over(&self, sensor: u16, t: f64) -> Option<Reopening> {
        self.reopenings
            .iter()
            .find(|r| r.sensor == sensor && r.from_t <= t && t <= r.to_t)
            .copied()
    }

    /// The gate for `m` (its model `model`, `limit` its quantile): open inside a reopening's
    /// interval, the recovery of before at its end, else as the configuration says; after
    /// `gate_recover_after` rejections a measurement that would be rejected too asks for a
    /// recovery (`None`: one was asked for, leave `m` to the re-run).
    pub(super) fn gate_for(
        &mut self,
        m: &Measurement,
        model: &dyn MeasurementModel,
        limit: f64,
        events_len: usize,
    ) -> Result<Option<Gate>, FilterError> {
        let i = m.sensor as usize;
        if !self.opts.gate || limit.is_infinite() {
            return Ok(Some(Gate::Off));
        }
        if let Some(r) = self.reopening_over(m.sensor, m.t) {
            return Ok(Some(if m.t < r.to_t {
                Gate::Off
            } else {
                Gate::Recover(limit)
            }));
        }
        let recover = self.core.filter.config().gate_recover_after;
        if recover > 0
            && self.core.consecutive[i] >= recover
            && self.core.filter.nis(model)? > limit
        {
            if self.ask_recovery(m, events_len) {
                return Ok(None);
            }
            return Ok(Some(Gate::Recover(limit)));
        }
        Ok(Some(Gate::On(limit)))
    }

    /// After the update of `m` with `gate`, `limit` its quantile: count the measurements a
    /// reopening took above the gate, mark the measurement that ended it when it took any
    /// (the recovery's time, as the inflated measurement's was), and keep the run of
    /// rejections' start.
    pub(super) fn after_update(
        &mut self,
        m: &Measurement,
        gate: Gate,
        limit: f64,
        outcome: &mut UpdateOutcome,
    ) {
        let i = m.sensor as usize;
        if gate != Gate::On(limit)
            && let Some(r) = self.reopening_over(m.sensor, m.t)
        {
            if m.t < r.to_t {
                self.core.forced[i] += usize::from(outcome.nis > limit);
            } else {
                outcome.reopened = self.core.forced[i] > 0;
                self.core.forced[i] = 0;
            }
        }
        if outcome.rejected {
            if self.core.consecutive[i] == 0 {
                self.core.first_rejected[i] = Some(m.t);
            }
        } else {
            self.core.first_rejected[i] = None;
        }
    }
}
