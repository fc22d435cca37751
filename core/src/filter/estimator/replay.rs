//! Late measurements by replay: checkpoints of the whole state, the re-run from the last one
//! at or before a late measurement (also a gate recovery's, see `recovery`), and the held-back
//! final stream that a replay replaces.

use super::*;

impl Estimator {
    /// Re-run from the last checkpoint at or before the late measurement's time.
    pub(super) fn replay(
        &mut self,
        m: &Measurement,
        events: &mut Vec<Event>,
    ) -> Result<(), FilterError> {
        let Some(c) = self
            .checkpoints
            .iter()
            .rposition(|c| c.core.filter.nav().t <= m.t)
        else {
            self.meas.remove(&Key(m.t, m.sensor));
            let i = m.sensor as usize;
            self.stats[i].late -= 1;
            self.stats[i].refuse(Refusal::TooLate);
            refused(&mut self.finals, events, m, Refusal::TooLate);
            return Ok(());
        };
        let from_t = self.checkpoints[c].core.filter.nav().t;
        // `verdicts` is counted once the record's feed is over (`count_replays`): a gate
        // recovery asked for in the re-run runs then, and re-reports from its asker on.
        events.push(Event::Replayed {
            from_t,
            late_t: m.t,
            late_sensor: m.sensor,
            verdicts: 0,
        });
        self.rerun_from(c, flags::LATE_MEASUREMENT, events)
    }

    /// Restore checkpoint `c`, add `flags` to the next row's, and run again, in time order,
    /// the kept samples and measurements after it (those of its own epoch first).
    pub(super) fn rerun_from(
        &mut self,
        c: usize,
        flags: u32,
        events: &mut Vec<Event>,
    ) -> Result<(), FilterError> {
        self.checkpoints.truncate(c + 1);
        let cp = &self.checkpoints[c];
        let from_t = cp.core.filter.nav().t;
        self.core = cp.core.clone();
        self.core.flags |= flags;
        let keep = (cp.produced - self.produced_base) as usize;
        self.produced.truncate(keep);
        let imu_next = cp.imu_next;
        self.apply_all_at(from_t, events)?;
        let start = (imu_next - self.imu_base) as usize;
        let samples: Vec<ImuSample> = self.imu_buf.iter().skip(start).copied().collect();
        for s in &samples {
            self.advance(s, events)?;
        }
        Ok(())
    }

    pub(super) fn drain_log(&mut self) {
        if self.core.filter.logging() {
            for e in self.core.filter.take_log() {
                self.produced.push_back(Final::Log(e));
            }
        }
    }

    pub(super) fn checkpoint(&mut self) {
        let imu_next = self.imu_base + self.imu_buf.len() as u64;
        self.checkpoint_after(imu_next);
    }

    /// Whether checkpoints, samples and measurements are kept (for late measurements or for
    /// gate recoveries).
    pub(super) fn keeps_state(&self) -> bool {
        self.keep_s() > 0.0
    }

    /// How long they are kept [s]: the longer of the replay and the recovery windows.
    pub(super) fn keep_s(&self) -> f64 {
        self.timing
            .replay_window_s
            .max(self.timing.recovery_window_s)
    }

    pub(super) fn checkpoint_after(&mut self, imu_next: u64) {
        if !self.keeps_state() {
            return;
        }
        self.checkpoints.push_back(Checkpoint {
            core: self.core.clone(),
            imu_next,
            produced: self.produced_base + self.produced.len() as u64,
        });
    }

    /// Drop what no replay can need any more and commit what it can no longer change.
    pub(super) fn trim(&mut self) {
        let now = self.now();
        let horizon = now - self.keep_s();
        while self.checkpoints.len() >= 2 && self.checkpoints[1].core.filter.nav().t <= horizon {
            self.checkpoints.pop_front();
        }
        if let Some(c) = self.checkpoints.front() {
            // A reopening that ends before the oldest checkpoint can touch no re-run any more.
            let t = c.core.filter.nav().t;
            self.reopenings.retain(|r| r.to_t >= t);
        }
        let (imu_keep, t_keep, produced_keep) = match self.checkpoints.front() {
            Some(c) => (c.imu_next, c.core.filter.nav().t, c.produced),
            None => (
                self.imu_base + self.imu_buf.len() as u64,
                now,
                self.produced_base + self.produced.len() as u64,
            ),
        };
        while self.imu_base < imu_keep && !self.imu_buf.is_empty() {
            self.imu_buf.pop_front();
            self.imu_base += 1;
        }
        while let Some((k, _)) = self.meas.first_key_value() {
            if k.0 < t_keep {
                self.meas.pop_first();
            } else {
                break;
            }
        }
        while self.produced_base < produced_keep {
            let Some(item) = self.produced.pop_front() else {
                break;
            };
            self.produced_base += 1;
            self.commit(item);
        }
    }

    pub(super) fn commit_all(&mut self) {
        while let Some(item) = self.produced.pop_front() {
            self.produced_base += 1;
            self.commit(item);
        }
    }

    pub(super) fn commit(&mut self, item: Final) {
        if let Final::Measurement(MeasurementVerdict { sensor, t, verdict }) = &item {
            let st = &mut self.stats[*sensor as usize];
            match verdict {
                Verdict::Update(outcome) => {
                    if outcome.inflation.is_some() || outcome.reopened {
                        st.recoveries.push(*t);
                    }
                    if outcome.reopened {
                        st.recovery_replays += 1;
                    }
                    if outcome.inflation.is_some() {
                        st.recovery_inflations += 1;
                    }
                    if outcome.fading.is_some() {
                        st.fading_updates += 1;
                    }
                    if outcome.rejected {
                        st.refuse(Refusal::Gated);
                        st.gated_times.push(*t);
                    } else {
                        st.used += 1;
                        st.nis_sum += outcome.nis;
                        st.dim_sum += outcome.dim as u64;
                    }
                }
                Verdict::Refused(reason) => st.refuse(*reason),
            }
        }
        self.imu = self.imu_stats();
        self.finals.push_back(item);
    }
}

/// Set each replay marker's `verdicts` in `events[start..]`, the events of one record's feed
/// (its replay and the recoveries run after it): the measurement events after the marker, up
/// to the next marker.
pub(super) fn count_replays(events: &mut [Event], start: usize) {
    let mut n = 0;
    for e in events[start..].iter_mut().rev() {
        match e {
            Event::Measurement(_) => n += 1,
            Event::Replayed { verdicts, .. } => {
                *verdicts = n;
                n = 0;
            }
            _ => {}
        }
    }
}
