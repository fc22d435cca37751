//! Driving the filter with a record stream in arrival order, with real timing.
//!
//! **Time** comes from the IMU stamps. A sample's increment covers `(t - dt, t]`; the interval
//! from the previous epoch is always the stamps' difference, so the navigation clock can never
//! fall behind.
//!
//! **IMU gaps.** When the stamps leave a gap (lost samples, or samples refused as bad: NaN,
//! more than 1000 g, a rotation above pi), the gap is bridged by sub-steps of the sample
//! interval whose rates are interpolated linearly between the last good sample and the new
//! one, with extra process noise for what the interpolation cannot know: with the angular rate
//! and the specific force modelled as random walks of intensity `q_w`, `q_f`
//! ([`TimingOptions::gap_rate_walk`], [`TimingOptions::gap_accel_walk`], vehicle parameters),
//! the error of a linear bridge over a gap `T` is a Brownian bridge whose integral has
//! variance `q T^3 / 12`; it is added as white noise of density `q T^2 / 12` over the gap.
//! Gaps longer than [`crate::strapdown::MAX_DT`] are flagged as degraded, gaps longer than
//! [`TimingOptions::max_imu_gap_s`] end the run with an error.
//!
//! **Measurements** are applied at their own time: the IMU interval that contains a
//! measurement time is split there (increments in proportion to time), the state at the
//! measurement time is updated, and the rest of the interval follows. Measurements at the same
//! time are applied in sensor order, whatever their arrival order.
//!
//! **Late and out-of-order measurements** are processed exactly as if they had arrived on
//! time, by replay: the estimator keeps, for the last [`TimingOptions::replay_window_s`]
//! seconds (or [`TimingOptions::recovery_window_s`], if longer: a gate recovery re-runs the
//! same way, see [`Event::Recovered`]), checkpoints of its whole state (every propagation
//! interval, taken at an IMU epoch before that epoch's measurements), the raw IMU samples and
//! the accepted measurements. A measurement older than the newest IMU epoch (or at the newest
//! epoch but out of sensor order) restores the last checkpoint at or before its time and
//! re-runs the kept samples and measurements, in time order, with it. Replay was chosen over fixed-lag smoothing or
//! correction transport because it gives the on-time result bit for bit, with the same code;
//! its cost is the re-run (a 2 s late fix re-runs 2 s of IMU, about 0.07 ms per 100 Hz sample
//! for a 27-state filter). What the smoother needs (covariance propagations, corrections,
//! output points) and the innovation record are held back until they are older than the
//! oldest checkpoint, so a replay replaces them: the final stream ([`Estimator::take_final`])
//! is the on-time one, and trails the newest IMU time by the longer window (60 s by default).
//! Rows of the real-time output ([`Event::Row`]) are emitted once, when first reached. A
//! measurement older than the window is refused as [`Refusal::TooLate`]; one stamped later
//! than the newest IMU time plus [`TimingOptions::lead_tolerance_s`] is refused as
//! [`Refusal::Future`] before it touches any state; at most [`TimingOptions::max_pending`]
//! wait for the IMU.
//!
//! **Outputs** at the configured rate are the state at the first epoch at or after each output
//! time, taken when the next IMU step begins: after every measurement of that epoch, so a row at
//! a measurement epoch holds the posterior.

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{DMatrix, DVector, Vector3};

use super::config::TimingOptions;
use super::engine::{ExtraNoise, Filter, FilterError, Gate, LogEntry, UpdateOutcome};
use super::models::{Refusal, prepare};
use crate::dataset::records::{ImuSample, Measurement, Record};
use crate::frames::Vec3;
use crate::strapdown::{ImuIncrement, MAX_DT, NavState, validate};

mod events;
mod imu_gaps;
mod recovery;
mod replay;
mod rest;

pub use events::*;
pub use imu_gaps::*;
use recovery::Reopening;
pub use rest::{MAX_WAITING, RestRequest, RestStream};

/// Updates over which a recovery's fading compares the innovations with their covariance.
pub const RECOVERY_WINDOW: usize = 20;

/// Total order of measurements: time, then sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Key(f64, u16);
impl Eq for Key {}
impl PartialOrd for Key {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Key {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&o.0).then(self.1.cmp(&o.1))
    }
}

/// Everything a replay restores.
#[derive(Clone, Debug)]
struct Core {
    filter: Filter,
    last: Option<LastRates>,
    /// Index of the next output epoch.
    out_k: u64,
    flags: u32,
    /// Consecutive gate rejections per sensor.
    consecutive: Vec<usize>,
    /// Per sensor in recovery: the normalised NIS (NIS / dimension) of its recent updates.
    recovering: Vec<Option<VecDeque<f64>>>,
    /// Per sensor: the time of the first rejection of its current run of rejections [s].
    first_rejected: Vec<Option<f64>>,
    /// Per sensor: the measurements the current reopening took above the gate.
    forced: Vec<usize>,
    /// The epoch of the measurements applied last and the highest sensor index among them.
    applied_at: Option<(f64, u16)>,
    imu: ImuStats,
}

#[derive(Clone, Debug)]
struct Checkpoint {
    core: Core,
    /// Global index of the first IMU sample after it.
    imu_next: u64,
    /// Global index of the produced stream at it.
    produced: u64,
}

/// The record-stream driver around a [`Filter`].
#[derive(Debug)]
pub struct Estimator {
    core: Core,
    opts: EstimatorOptions,
    timing: TimingOptions,
    gate_limits: Vec<f64>,
    start_t: f64,
    imu_buf: VecDeque<ImuSample>,
    imu_base: u64,
    meas: BTreeMap<Key, Measurement>,
    checkpoints: VecDeque<Checkpoint>,
    produced: VecDeque<Final>,
    produced_base: u64,
    finals: VecDeque<Final>,
    /// Recoveries by replay whose intervals the kept state still reaches.
    reopenings: Vec<Reopening>,
    /// A recovery asked for while feeding the current record.
    recovery: Option<recovery::Request>,
    /// The latest epoch with an applied measurement and its sensors, in the order applied
    /// (reported as applied; without replay, not always in sensor order).
    applied_epoch: (f64, Vec<u16>),
    /// Output rows emitted (the index of the next one to emit live).
    rows_emitted: u64,
    /// Per-sensor statistics of the final stream and of the refusals on arrival.
    pub stats: Vec<SensorStats>,
    /// IMU statistics (the final stream's, once [`Estimator::finish`] has run).
    pub imu: ImuStats,
    /// The IMU refusals on arrival (out of order, bad values, before the start): kept out of
    /// the checkpointed state, which a replay restores and re-runs without the refused
    /// samples (their counts were lost: 1 of 500 samples refused after a stamp 5 s ahead).
    arrivals: ImuStats,
    /// Where the first IMU sample fed (before the start or not) begins [s].
    first_imu_t: Option<f64>,
    finished: bool,
    /// Standstill detection on the fed records ([`Estimator::with_rest`]).
    rest: Option<RestStream>,
}

impl Estimator {
    /// Wrap a filter. `gate` turns innovation gating on; outputs at 10 Hz (see
    /// [`Estimator::with_options`]).
    pub fn new(filter: Filter, gate: bool) -> Self {
        Self::with_options(
            filter,
            EstimatorOptions {
                gate,
                output_rate_hz: 0.0,
                smoother_outputs: false,
                start_exclusive: false,
            },
        )
    }

    /// Wrap a filter with options.
    pub fn with_options(filter: Filter, opts: EstimatorOptions) -> Self {
        let cfg = filter.config().clone();
        let n = cfg.sensors.len();
        let start_t = filter.nav().t;
        let rate = opts.output_rate_hz;
        let out_k = if rate > 0.0 {
            (start_t * rate - 1e-9).ceil().max(0.0) as u64
        } else {
            u64::MAX
        };
        let core = Core {
            filter,
            last: None,
            out_k,
            flags: 0,
            consecutive: vec![0; n],
            recovering: vec![None; n],
            first_rejected: vec![None; n],
            forced: vec![0; n],
            applied_at: None,
            imu: ImuStats::default(),
        };
        let mut me = Self {
            gate_limits: (0..=6)
                .map(|m| {
                    cfg.gate_probability
                        .map_or(f64::INFINITY, |p| crate::stats::chi2_quantile(p, m.max(1)))
                })
                .collect(),
            core,
            opts,
            timing: cfg.timing,
            start_t,
            imu_buf: VecDeque::new(),
            imu_base: 0,
            meas: BTreeMap::new(),
            checkpoints: VecDeque::new(),
            produced: VecDeque::new(),
            produced_base: 0,
            finals: VecDeque::new(),
            reopenings: Vec::new(),
            recovery: None,
            applied_epoch: (f64::NEG_INFINITY, Vec::new()),
            rows_emitted: 0,
            stats: vec![SensorStats::default(); n],
            imu: ImuStats::default(),
            arrivals: ImuStats::default(),
            first_imu_t: None,
            finished: false,
            rest: None,
        };
        if rate > 0.0 {
            me.rows_emitted = out_k;
        }
        me.checkpoint();
        me
    }

    /// The filter.
    pub fn filter(&self) -> &Filter {
        &self.core.filter
    }
    /// The filter, mutable (for a caller that drives it directly between records).
    pub fn filter_mut(&mut self) -> &mut Filter {
        &mut self.core.filter
    }
    /// The start time of the estimation [s].
    pub fn start_t(&self) -> f64 {
        self.start_t
    }
    /// Where the first IMU sample fed begins (its stamp less its interval) [s]: a measurement
    /// before it came before the IMU data; one between it and the start, before the chosen
    /// start.
    pub fn first_imu_t(&self) -> Option<f64> {
        self.first_imu_t
    }
    /// IMU statistics so far (the current, possibly still replayable, stream).
    pub fn imu_stats(&self) -> ImuStats {
        ImuStats {
            refused_order: self.arrivals.refused_order,
            refused_bad: self.arrivals.refused_bad,
            before_start: self.arrivals.before_start,
            ..self.core.imu
        }
    }

    /// Take the final items (in order) produced so far.
    pub fn take_final(&mut self) -> impl Iterator<Item = Final> + '_ {
        self.finals.drain(..)
    }

    /// Feed one record; returns what happened.
    pub fn feed(&mut self, rec: &Record) -> Result<Vec<Event>, FilterError> {
        let mut events = Vec::new();
        self.feed_with_rest(rec, &mut events)?;
        Ok(events)
    }

    fn feed_one(&mut self, rec: &Record, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let start = events.len();
        match rec {
            Record::Imu(s) => self.feed_imu(s, events)?,
            Record::Measurement(m) => self.feed_measurement(m, events)?,
            Record::Truth(_) => {}
        }
        self.run_recoveries(events)?;
        replay::count_replays(events, start);
        self.trim();
        Ok(())
    }

    /// End of the stream: the last outputs, and everything committed to the final stream.
    pub fn finish(&mut self) -> Result<Vec<Event>, FilterError> {
        let mut events = Vec::new();
        if !self.finished {
            self.finish_rest(&mut events)?;
            self.finished = true;
            self.core.filter.flush_covariance()?;
            self.outputs_due(&mut events)?;
            self.drain_log();
            self.checkpoints.clear();
            self.commit_all();
            self.imu = self.imu_stats();
        }
        Ok(events)
    }

    fn now(&self) -> f64 {
        self.core.filter.nav().t
    }

    fn feed_imu(&mut self, s: &ImuSample, events: &mut Vec<Event>) -> Result<(), FilterError> {
        if self.first_imu_t.is_none() && (s.t - s.inc.dt).is_finite() {
            self.first_imu_t = Some(s.t - s.inc.dt);
        }
        let now = self.now();
        if !s.t.is_finite() || s.t <= now {
            if s.t.is_finite() && s.t <= self.start_t && self.core.imu.samples == 0 {
                self.arrivals.before_start += 1;
            } else {
                self.arrivals.refused_order += 1;
            }
            return Ok(());
        }
        if validate(&s.inc).is_err() {
            // A bad sample is refused and bridged like a lost one by the next good sample.
            self.arrivals.refused_bad += 1;
            self.core.flags |= flags::IMU_REFUSED;
            return Ok(());
        }
        if self.keeps_state() {
            self.imu_buf.push_back(*s);
        }
        self.advance(s, events)?;
        Ok(())
    }

    fn feed_measurement(
        &mut self,
        m: &Measurement,
        events: &mut Vec<Event>,
    ) -> Result<(), FilterError> {
        let i = m.sensor as usize;
        if i >= self.stats.len() {
            return Ok(());
        }
        let now = self.now();
        let reason = if !m.t.is_finite() {
            Some(Refusal::NotFinite)
        } else if m.t < self.start_t || (self.opts.start_exclusive && m.t <= self.start_t) {
            Some(Refusal::BeforeStart)
        } else if m.t > now + self.timing.lead_tolerance_s {
            Some(Refusal::Future)
        } else if m.t < now - self.timing.replay_window_s
            || (m.t < now && self.timing.replay_window_s <= 0.0)
        {
            Some(Refusal::TooLate)
        } else if self.meas.contains_key(&Key(m.t, m.sensor)) {
            Some(Refusal::Duplicate)
        } else if m.t > now && self.pending() >= self.timing.max_pending {
            Some(Refusal::PendingFull)
        } else {
            None
        };
        if let Some(reason) = reason {
            self.stats[i].refuse(reason);
            refused(&mut self.finals, events, m, reason);
            return Ok(());
        }
        self.meas.insert(Key(m.t, m.sensor), *m);
        if m.t > now {
            return Ok(()); // waits for the IMU
        }
        // At the current epoch, in sensor order: apply now.
        let in_order = m.t == now
            && self
                .core
                .applied_at
                .is_none_or(|(t, s)| t < now || s < m.sensor);
        if in_order || self.timing.replay_window_s <= 0.0 {
            self.apply(m, events)?;
            self.drain_log();
            return Ok(());
        }
        self.stats[i].late += 1;
        self.replay(m, events)
    }

    fn pending(&self) -> usize {
        let now = self.now();
        self.meas
            .range(Key(now, u16::MAX)..)
            .filter(|(k, _)| k.0 > now)
            .count()
    }

    /// Integrate one accepted sample (bridging a gap before it), applying the measurements
    /// inside its interval at their times, then those at its end; checkpoint at its end.
    fn advance(&mut self, s: &ImuSample, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let now = self.now();
        let (steps, gap) = imu_steps(now, self.core.last.as_ref(), s, &self.timing)?;
        if let Some(g) = gap {
            let st = &mut self.core.imu;
            st.gaps += 1;
            st.bridged_steps += g.steps;
            st.bridged_s += g.length_s;
            if g.length_s > MAX_DT {
                st.degraded_gaps += 1;
            }
        }
        let last = steps.len() - 1;
        for (k, st) in steps.into_iter().enumerate() {
            // Measurements at the end of a bridged sub-step are applied there; those at the
            // sample's end after the checkpoint below.
            self.step(&st.inc, st.t_end, st.extra, k < last, events)?;
            self.core.flags |= st.flags;
        }
        self.core.imu.samples += 1;
        self.core.last = Some(LastRates::of(s));
        // Checkpoint at the sample's end, before the measurements of this epoch.
        let t = self.now();
        if self.keeps_state()
            && self.checkpoints.back().is_none_or(|c| {
                t - c.core.filter.nav().t >= self.core.filter.config().propagation_interval_s - 1e-9
            })
        {
            self.drain_log();
            self.checkpoint_after(self.imu_base + self.imu_index_of(s.t));
        }
        self.apply_all_at(t, events)
    }

    /// Position of the sample stamped `t` in the buffer, plus one (the next sample's index).
    fn imu_index_of(&self, t: f64) -> u64 {
        let i = self.imu_buf.partition_point(|x| x.t <= t);
        i as u64
    }

    /// Integrate one increment ending at `t_end`, split at the measurement times inside it
    /// (and, with `apply_at_end`, applying those at its end).
    fn step(
        &mut self,
        inc: &ImuIncrement,
        t_end: f64,
        extra: ExtraNoise,
        apply_at_end: bool,
        events: &mut Vec<Event>,
    ) -> Result<(), FilterError> {
        let t0 = self.now();
        self.outputs_due(events)?;
        let mut times: Vec<f64> = self
            .meas
            .range(Key(t0, u16::MAX)..Key(t_end, 0))
            .map(|(k, _)| k.0)
            .filter(|&t| t > t0 && t < t_end)
            .collect();
        times.dedup();
        let total = t_end - t0;
        let mut t_from = t0;
        for tm in times {
            let part = inc.portion((tm - t_from) / total, tm - t_from);
            self.core.filter.propagate_to(&part, tm, extra)?;
            self.apply_all_at(tm, events)?;
            self.outputs_due(events)?;
            t_from = tm;
        }
        let rest = inc.portion((t_end - t_from) / total, t_end - t_from);
        self.core.filter.propagate_to(&rest, t_end, extra)?;
        self.drain_log();
        if apply_at_end {
            self.apply_all_at(t_end, events)?;
        }
        Ok(())
    }

    /// Apply every kept measurement stamped `t`, in sensor order.
    fn apply_all_at(&mut self, t: f64, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let at: Vec<Measurement> = self
            .meas
            .range(Key(t, 0)..=Key(t, u16::MAX))
            .map(|(_, v)| *v)
            .collect();
        for m in &at {
            self.apply(m, events)?;
        }
        self.drain_log();
        Ok(())
    }

    /// Apply one measurement at the current epoch.
    fn apply(&mut self, m: &Measurement, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let i = m.sensor as usize;
        self.core.applied_at = Some((m.t, m.sensor));
        if self.applied_epoch.0 != m.t {
            self.applied_epoch.0 = m.t;
            self.applied_epoch.1.clear();
        }
        self.applied_epoch.1.push(m.sensor);
        let model = match prepare(&self.core.filter, i, &m.value) {
            Ok(p) => p,
            Err(reason) => {
                refused(&mut self.produced, events, m, reason);
                return Ok(());
            }
        };
        // A recovery goes on as fading memory: the filter has shown that its model misses
        // something, so from then on, whenever the recent innovations of the sensor are larger
        // than their covariance says (mean NIS per dimension above 1 over its last
        // RECOVERY_WINDOW updates), the navigation block is inflated by that ratio before the
        // next update (innovation-based adaptive fading).
        let mut fading = None;
        if let Some(w) = &self.core.recovering[i] {
            let mean = w.iter().sum::<f64>() / w.len().max(1) as f64;
            if w.len() >= RECOVERY_WINDOW && mean > 1.0 {
                self.core.filter.inflate_nav(mean)?;
                fading = Some(mean);
                self.core.flags |= flags::GATE_RECOVERY;
            }
        }
        let limit = self.gate_limits[model.dim().min(6)];
        let Some(gate) = self.gate_for(m, model.as_ref(), limit, events.len())? else {
            return Ok(());
        };
        let mut outcome =
            self.core
                .filter
                .update(model.as_ref(), gate)
                .map_err(|e| FilterError::Update {
                    sensor: self.core.filter.config().sensors[i].info.name.clone(),
                    t_s: m.t,
                    source: Box::new(e),
                })?;
        outcome.fading = fading;
        self.after_update(m, gate, limit, &mut outcome);
        if outcome.inflation.is_some() {
            self.core.recovering[i] = Some(VecDeque::with_capacity(RECOVERY_WINDOW + 1));
        }
        if !outcome.rejected
            && let Some(w) = &mut self.core.recovering[i]
        {
            w.push_back(outcome.nis / outcome.dim as f64);
            while w.len() > RECOVERY_WINDOW {
                w.pop_front();
            }
        }
        if outcome.rejected {
            self.core.consecutive[i] += 1;
            self.core.flags |= flags::GATED;
        } else {
            self.core.consecutive[i] = 0;
        }
        if outcome.inflation.is_some() || outcome.reopened {
            self.core.flags |= flags::GATE_RECOVERY;
        }
        let v = MeasurementVerdict {
            sensor: m.sensor,
            t: m.t,
            verdict: Verdict::Update(outcome),
        };
        self.produced.push_back(Final::Measurement(v));
        events.push(Event::Measurement(v));
        Ok(())
    }

    /// Emit the outputs due at the current epoch.
    fn outputs_due(&mut self, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let rate = self.opts.output_rate_hz;
        if rate <= 0.0 {
            return Ok(());
        }
        let t = self.now();
        if self.core.out_k as f64 / rate > t + 1e-9 {
            return Ok(());
        }
        let f = self.core.filter.flushed()?;
        let snap = Snapshot {
            nav: *f.nav(),
            est: f.estimates().clone(),
            p: f.covariance().clone(),
            flags: self.core.flags,
        };
        self.core.flags = 0;
        // Every output time this epoch reaches (several only when the rate exceeds the IMU's).
        // The first k with k / rate > t (+1e-9), from its estimate: a step per slot took
        // 1e7 steps per IMU epoch at 1e9 Hz (a crafted setting hung the estimate).
        let after = |k: u64| k as f64 / rate > t + 1e-9;
        let mut k = (((t + 1e-9) * rate).floor() as u64)
            .saturating_add(1)
            .max(self.core.out_k);
        while k > self.core.out_k && after(k - 1) {
            k -= 1;
        }
        while !after(k) {
            k += 1;
        }
        let first = self.core.out_k;
        self.core.out_k = k;
        if self.opts.smoother_outputs {
            self.produced.push_back(Final::Output {
                nav: snap.nav,
                est: snap.est.clone(),
                p_diag: snap.p.diagonal(),
                flags: snap.flags,
            });
        }
        // Once per output epoch: a replay passes epochs that were emitted already.
        if first >= self.rows_emitted {
            self.rows_emitted = k;
            events.push(Event::Row(Box::new(snap)));
        }
        Ok(())
    }
}

/// A refusal of `m`, into `stream` (the final stream, or the held-back stream a replay can
/// replace) and as a real-time event.
fn refused(
    stream: &mut VecDeque<Final>,
    events: &mut Vec<Event>,
    m: &Measurement,
    reason: Refusal,
) {
    let v = MeasurementVerdict {
        sensor: m.sensor,
        t: m.t,
        verdict: Verdict::Refused(reason),
    };
    stream.push_back(Final::Measurement(v));
    events.push(Event::Measurement(v));
}
