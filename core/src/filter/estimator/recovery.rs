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
//! sensor's gate open: the rejected measurements are used, in order, and the gate stays open
//! until one of the sensor's measurements passes it on its own. The first
//! `gate_recover_after` of them (as many as the rejections that asked for the recovery) are
//! plain updates, so the smoother's link across the interval before them stays. From then on
//! the recovery fades as after an inflation: before each update of the sensor, when the mean
//! NIS per dimension of its updates since the reopening (the last [`super::RECOVERY_WINDOW`]
//! of them) is above 1, the navigation block is inflated by it. A filter that has diverged
//! (its covariance too small for what its model misses all along, e.g. an unmodelled sensor
//! bias) cannot pull itself back with plain updates; the fading does it, from the fourth
//! update on instead of at the first. When the first rejected measurement is older than
//! [`super::TimingOptions::recovery_window_s`] or than the state kept, the recovery inflates
//! the covariance at the measurement that asked for it ([`super::Gate::Recover`]).

use super::*;

/// A recovery by replay: the gate of `sensor` opened at its measurement at `from_t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reopening {
    /// The sensor [index].
    pub sensor: u16,
    /// Its first rejected measurement of the run of rejections [s].
    pub from_t: f64,
    /// The measurement that asked for the recovery [s].
    pub to_t: f64,
}

impl Estimator {
    /// Ask for a recovery by replay for `m` (see the module): `true` when one will run, at the
    /// end of the record being fed; `m` is then not applied now.
    pub(super) fn ask_recovery(&mut self, m: &Measurement) -> bool {
        let i = m.sensor as usize;
        let Some(from_t) = self.core.first_rejected[i] else {
            return false;
        };
        if self.timing.recovery_window_s <= 0.0
            || self.recovery.is_some()
            || m.t - from_t > self.timing.recovery_window_s
            || self.reopening_at(m.sensor, from_t)
            || !self
                .checkpoints
                .iter()
                .any(|c| c.core.filter.nav().t <= from_t)
        {
            return false;
        }
        self.reopenings.push(Reopening {
            sensor: m.sensor,
            from_t,
            to_t: m.t,
        });
        self.recovery = Some((m.sensor, from_t));
        true
    }

    /// Run the recoveries asked for. The re-run's own events are left out but for the rows it
    /// reaches first and the measurements from the recovery's end on: the measurements before
    /// were reported when they came (the final stream has their new verdicts).
    pub(super) fn run_recoveries(&mut self, events: &mut Vec<Event>) -> Result<(), FilterError> {
        while let Some((sensor, from_t)) = self.recovery.take() {
            let r = *self
                .reopenings
                .iter()
                .find(|r| r.sensor == sensor && r.from_t == from_t)
                .expect("a recovery has its reopening");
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
            events.extend(rerun.into_iter().filter(|e| match e {
                Event::Measurement(v) => v.t >= r.to_t,
                Event::Row(_) => true,
                _ => false,
            }));
        }
        Ok(())
    }

    /// Whether a recovery by replay opens the gate of `sensor` at its measurement at `t`.
    pub(super) fn reopening_at(&self, sensor: u16, t: f64) -> bool {
        self.reopenings
            .iter()
            .any(|r| r.sensor == sensor && r.from_t == t)
    }

    /// The gate for sensor `i`'s measurement `m`, with `limit` its quantile: open while a
    /// recovery by replay holds it open, else as the configuration says, asking for a recovery
    /// after enough rejections (`None`: one was asked for, leave `m` for the re-run).
    pub(super) fn gate_for(&mut self, m: &Measurement, limit: f64) -> Option<Gate> {
        let i = m.sensor as usize;
        let recover = self.core.filter.config().gate_recover_after;
        let open = self.core.gate_open[i] || self.reopening_at(m.sensor, m.t);
        Some(if !self.opts.gate || limit.is_infinite() || open {
            Gate::Off
        } else if recover > 0 && self.core.consecutive[i] >= recover {
            if self.ask_recovery(m) {
                return None;
            }
            Gate::Recover(limit)
        } else {
            Gate::On(limit)
        })
    }

    /// After the update of `m` with `gate`, `limit` its quantile: keep the gate of a recovery
    /// by replay open until a measurement passes it on its own, and mark the measurement that
    /// opened it.
    pub(super) fn after_update(
        &mut self,
        m: &Measurement,
        gate: Gate,
        limit: f64,
        outcome: &mut UpdateOutcome,
    ) {
        let i = m.sensor as usize;
        if gate == Gate::Off && self.opts.gate && limit.is_finite() {
            outcome.reopened = self.reopening_at(m.sensor, m.t);
            self.core.gate_open[i] =
                (self.core.gate_open[i] || outcome.reopened) && outcome.nis > limit;
        }
        if outcome.rejected {
            if self.core.consecutive[i] == 0 {
                self.core.first_rejected[i] = Some(m.t);
            }
        } else {
            self.core.first_rejected[i] = None;
        }
    }

    /// The recoveries by replay whose intervals the kept state still reaches.
    pub fn reopenings(&self) -> &[Reopening] {
        &self.reopenings
    }

    /// Whether checkpoints, samples and measurements are kept (for late measurements or for
    /// recoveries).
    pub(super) fn keeps_state(&self) -> bool {
        self.keep_s() > 0.0
    }

    /// How long they are kept [s].
    pub(super) fn keep_s(&self) -> f64 {
        self.timing
            .replay_window_s
            .max(self.timing.recovery_window_s)
    }
}
