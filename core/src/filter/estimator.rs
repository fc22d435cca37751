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
//! seconds, checkpoints of its whole state (every propagation interval, taken at an IMU epoch
//! before that epoch's measurements), the raw IMU samples and the accepted measurements. A
//! measurement older than the newest IMU epoch (or at the newest epoch but out of sensor
//! order) restores the last checkpoint at or before its time and re-runs the kept samples and
//! measurements, in time order, with it. Replay was chosen over fixed-lag smoothing or
//! correction transport because it gives the on-time result bit for bit, with the same code;
//! its cost is the re-run (a 2 s late fix re-runs 2 s of IMU, about 0.07 ms per 100 Hz sample
//! for a 27-state filter). What the smoother needs (covariance propagations, corrections,
//! output points) and the innovation record are held back until they are older than the
//! oldest checkpoint, so a replay replaces them: the final stream ([`Estimator::take_final`])
//! is the on-time one. Rows of the real-time output ([`Event::Row`]) are emitted once, when
//! first reached. A measurement older than the window is refused as [`Refusal::TooLate`];
//! one stamped later than the newest IMU time plus [`TimingOptions::lead_tolerance_s`] is
//! refused as [`Refusal::Future`] before it touches any state; at most
//! [`TimingOptions::max_pending`] wait for the IMU.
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

/// Updates over which a recovery's fading compares the innovations with their covariance.
pub const RECOVERY_WINDOW: usize = 20;

/// Per-sensor statistics (of the final, replayed stream).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SensorStats {
    /// Measurements used.
    pub used: u64,
    /// Refused, by reason.
    pub refused: BTreeMap<Refusal, u64>,
    /// Sum of NIS of used measurements.
    pub nis_sum: f64,
    /// Sum of their dimensions (the expected NIS sum).
    pub dim_sum: u64,
    /// Times of the measurements the gate rejected [s].
    pub gated_times: Vec<f64>,
    /// Times of the gate recoveries (covariance inflations after consecutive rejections) [s].
    pub recoveries: Vec<f64>,
    /// Updates preceded by a recovery's continued fading.
    pub fading_updates: u64,
    /// Measurements that arrived after the newest IMU epoch had passed their time and were
    /// replayed.
    pub late: u64,
}

impl SensorStats {
    /// Mean NIS divided by the mean dimension (1 for a consistent filter).
    pub fn normalized_nis(&self) -> f64 {
        if self.dim_sum == 0 {
            f64::NAN
        } else {
            self.nis_sum / self.dim_sum as f64
        }
    }
    /// Total refused.
    pub fn refused_total(&self) -> u64 {
        self.refused.values().sum()
    }
    fn refuse(&mut self, r: Refusal) {
        *self.refused.entry(r).or_insert(0) += 1;
    }
}

/// IMU statistics (of the final stream).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuStats {
    /// Samples integrated.
    pub samples: u64,
    /// Samples refused as out of order or repeated (not later than the newest epoch).
    pub refused_order: u64,
    /// Samples refused as bad values (non-finite, above 1000 g, rotation above pi, dt <= 0)
    /// and bridged like lost ones.
    pub refused_bad: u64,
    /// Samples at or before the estimator's start (skipped).
    pub before_start: u64,
    /// Gaps bridged.
    pub gaps: u64,
    /// Sample intervals bridged in them (about the samples lost).
    pub bridged_steps: u64,
    /// Gaps longer than [`MAX_DT`] (degraded intervals).
    pub degraded_gaps: u64,
    /// Total time bridged [s].
    pub bridged_s: f64,
}

impl ImuStats {
    /// Every sample refused, for any reason.
    pub fn refused(&self) -> u64 {
        self.refused_order + self.refused_bad
    }
}

/// Bits of the `flags` column of `filter.csv` and `smoothed.csv`: what happened since the
/// previous row.
pub mod flags {
    /// An IMU gap was bridged.
    pub const IMU_GAP: u32 = 1;
    /// A bridged gap was longer than `MAX_DT` (1 s): a degraded interval.
    pub const DEGRADED: u32 = 2;
    /// An IMU sample was refused as a bad value (and bridged).
    pub const IMU_REFUSED: u32 = 4;
    /// A late measurement was applied by replay.
    pub const LATE_MEASUREMENT: u32 = 8;
    /// A gate recovery inflated the covariance.
    pub const GATE_RECOVERY: u32 = 16;
    /// A measurement was rejected by the gate.
    pub const GATED: u32 = 32;
}

/// The state at an output epoch.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// Navigation state.
    pub nav: NavState,
    /// IMU and sensor error estimates.
    pub est: DVector<f64>,
    /// Error covariance, propagated to the epoch.
    pub p: DMatrix<f64>,
    /// [`flags`] since the previous output.
    pub flags: u32,
}

/// What the estimator reports as it goes.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A measurement was used or rejected by the gate (also inside a replay).
    Update {
        /// Sensor index.
        sensor: u16,
        /// Time [s].
        t: f64,
        /// Outcome.
        outcome: UpdateOutcome,
    },
    /// A measurement was refused before the filter (bad input or bad timing).
    Refused {
        /// Sensor index.
        sensor: u16,
        /// Time [s].
        t: f64,
        /// Why.
        reason: Refusal,
    },
    /// The filter was re-run from `from_t` for a late measurement.
    Replayed {
        /// Time of the checkpoint it started from [s].
        from_t: f64,
        /// The late measurement's time [s].
        late_t: f64,
        /// The late measurement's sensor (its update in the replay is its first; the others'
        /// are applied again).
        late_sensor: u16,
    },
    /// A real-time output row (emitted once per output epoch, the first time it is reached).
    Row(Box<Snapshot>),
}

/// The final stream: what the smoother and the innovation record take, in time order, once no
/// replay can change it any more.
#[derive(Clone, Debug, PartialEq)]
pub enum Final {
    /// A covariance propagation or a correction.
    Log(LogEntry),
    /// An output point (what the smoother stores for it).
    Output {
        /// Navigation state.
        nav: NavState,
        /// Estimates.
        est: DVector<f64>,
        /// Diagonal of the covariance.
        p_diag: DVector<f64>,
        /// Flags since the previous output.
        flags: u32,
    },
    /// A measurement update.
    Update {
        /// Sensor index.
        sensor: u16,
        /// Time [s].
        t: f64,
        /// Outcome.
        outcome: UpdateOutcome,
    },
    /// A measurement refused (bad value at the update, or bad timing on arrival).
    Refused {
        /// Sensor index.
        sensor: u16,
        /// Time [s].
        t: f64,
        /// Why.
        reason: Refusal,
    },
}

/// Options of the record-stream driver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorOptions {
    /// Innovation gating.
    pub gate: bool,
    /// Output rows per second (0: none).
    pub output_rate_hz: f64,
    /// Keep the output points in the final stream (for the smoother).
    pub smoother_outputs: bool,
    /// Measurements at the start time were used by the alignment: refuse them as before the
    /// start (otherwise those at the start time are applied there).
    pub start_exclusive: bool,
}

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

/// The last good IMU sample's mean rates (for bridging a gap after it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LastRates {
    /// Midpoint of its interval [s].
    pub t_mid: f64,
    /// Mean angular rate [rad/s].
    pub omega: Vector3<f64>,
    /// Mean specific force [m/s^2].
    pub f: Vector3<f64>,
}

impl LastRates {
    /// The mean rates of a sample.
    pub fn of(s: &ImuSample) -> Self {
        Self {
            t_mid: s.t - 0.5 * s.inc.dt,
            omega: s.inc.dtheta_ib_b.into_vector() / s.inc.dt,
            f: s.inc.dv_ib_b.into_vector() / s.inc.dt,
        }
    }
}

/// One increment to integrate, ending at `t_end`, with its extra process noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuStep {
    /// The increment.
    pub inc: ImuIncrement,
    /// End of its interval [s].
    pub t_end: f64,
    /// Extra process noise (bridged steps).
    pub extra: ExtraNoise,
    /// The [`flags`] this step sets on the next row (bridged steps: a gap, degraded).
    pub flags: u32,
}

/// A bridged gap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gap {
    /// Sub-steps it was bridged with.
    pub steps: u64,
    /// Its length [s].
    pub length_s: f64,
}

/// The increments that take the navigation from the epoch `now` to the sample `s` (whose
/// stamp must be later): the sample alone when it follows on, or a bridge of sub-steps of the
/// sample interval over a gap (rates interpolated from `last` to the sample, extra process
/// noise of the interpolation, see the module documentation) and then the sample. A sample
/// that starts before `now` (the estimator's start) is taken in proportion. A gap longer than
/// `timing.max_imu_gap_s` is an error.
pub fn imu_steps(
    now: f64,
    last: Option<&LastRates>,
    s: &ImuSample,
    timing: &TimingOptions,
) -> Result<(Vec<ImuStep>, Option<Gap>), FilterError> {
    let dt = s.inc.dt;
    let gap = s.t - now;
    let mine = LastRates::of(s);
    if gap > 1.5 * dt {
        let bridge = gap - dt;
        if bridge > timing.max_imu_gap_s {
            return Err(FilterError::ImuGapTooLong {
                t_s: s.t,
                gap_s: bridge,
                max_s: timing.max_imu_gap_s,
            });
        }
        let n = ((bridge / dt) - 1e-6).ceil().max(1.0) as usize;
        let h = bridge / n as f64;
        let last = last.copied().unwrap_or(LastRates { t_mid: now, ..mine });
        let extra = ExtraNoise {
            attitude: timing.gap_rate_walk.powi(2) * bridge * bridge / 12.0,
            velocity: timing.gap_accel_walk.powi(2) * bridge * bridge / 12.0,
        };
        let flags = flags::IMU_GAP | if bridge > MAX_DT { flags::DEGRADED } else { 0 };
        let mut steps = Vec::with_capacity(n + 1);
        for j in 0..n {
            let t_end = if j + 1 == n {
                s.t - dt
            } else {
                now + h * (j + 1) as f64
            };
            let t_mid = now + h * (j as f64 + 0.5);
            let span = mine.t_mid - last.t_mid;
            let w = if span > 0.0 {
                ((t_mid - last.t_mid) / span).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let om = last.omega * (1.0 - w) + mine.omega * w;
            let ff = last.f * (1.0 - w) + mine.f * w;
            steps.push(ImuStep {
                inc: ImuIncrement {
                    dtheta_ib_b: Vec3::from_vector(om * h),
                    dv_ib_b: Vec3::from_vector(ff * h),
                    dt: h,
                },
                t_end,
                extra,
                flags,
            });
        }
        steps.push(ImuStep {
            inc: s.inc,
            t_end: s.t,
            extra: ExtraNoise::default(),
            flags: 0,
        });
        return Ok((
            steps,
            Some(Gap {
                steps: n as u64,
                length_s: bridge,
            }),
        ));
    }
    let mut inc = s.inc;
    if gap < 0.5 * dt {
        // The sample starts before `now`: the part after it, in proportion.
        let k = gap / dt;
        inc.dtheta_ib_b = inc.dtheta_ib_b * k;
        inc.dv_ib_b = inc.dv_ib_b * k;
    }
    inc.dt = gap;
    Ok((
        vec![ImuStep {
            inc,
            t_end: s.t,
            extra: ExtraNoise::default(),
            flags: 0,
        }],
        None,
    ))
}

/// Whether an IMU sample at `t_sample` can follow the epoch `t_now` (a finite, later stamp).
pub fn imu_in_order(t_sample: f64, t_now: f64) -> bool {
    t_sample.is_finite() && t_sample > t_now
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
    /// Output rows emitted (the index of the next one to emit live).
    rows_emitted: u64,
    /// Per-sensor statistics of the final stream and of the refusals on arrival.
    pub stats: Vec<SensorStats>,
    /// IMU statistics (the final stream's, once [`Estimator::finish`] has run).
    pub imu: ImuStats,
    finished: bool,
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
            rows_emitted: 0,
            stats: vec![SensorStats::default(); n],
            imu: ImuStats::default(),
            finished: false,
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
    /// IMU statistics so far (the current, possibly still replayable, stream).
    pub fn imu_stats(&self) -> ImuStats {
        self.core.imu
    }

    /// Take the final items (in order) produced so far.
    pub fn take_final(&mut self) -> impl Iterator<Item = Final> + '_ {
        self.finals.drain(..)
    }

    /// Feed one record; returns what happened.
    pub fn feed(&mut self, rec: &Record) -> Result<Vec<Event>, FilterError> {
        let mut events = Vec::new();
        match rec {
            Record::Imu(s) => self.feed_imu(s, &mut events)?,
            Record::Measurement(m) => self.feed_measurement(m, &mut events)?,
            Record::Truth(_) => {}
        }
        self.trim();
        Ok(events)
    }

    /// End of the stream: the last outputs, and everything committed to the final stream.
    pub fn finish(&mut self) -> Result<Vec<Event>, FilterError> {
        let mut events = Vec::new();
        if !self.finished {
            self.finished = true;
            self.core.filter.flush_covariance()?;
            self.outputs_due(&mut events)?;
            self.drain_log();
            self.checkpoints.clear();
            self.commit_all();
            self.imu = self.core.imu;
        }
        Ok(events)
    }

    fn now(&self) -> f64 {
        self.core.filter.nav().t
    }

    fn feed_imu(&mut self, s: &ImuSample, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let now = self.now();
        if !s.t.is_finite() || s.t <= now {
            if s.t.is_finite() && s.t <= self.start_t && self.core.imu.samples == 0 {
                self.core.imu.before_start += 1;
            } else {
                self.core.imu.refused_order += 1;
            }
            return Ok(());
        }
        if validate(&s.inc).is_err() {
            // A bad sample is refused and bridged like a lost one by the next good sample.
            self.core.imu.refused_bad += 1;
            self.core.flags |= flags::IMU_REFUSED;
            return Ok(());
        }
        if self.timing.replay_window_s > 0.0 {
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
            self.finals.push_back(Final::Refused {
                sensor: m.sensor,
                t: m.t,
                reason,
            });
            events.push(Event::Refused {
                sensor: m.sensor,
                t: m.t,
                reason,
            });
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

    /// Re-run from the last checkpoint at or before the late measurement's time.
    fn replay(&mut self, m: &Measurement, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let Some(c) = self
            .checkpoints
            .iter()
            .rposition(|c| c.core.filter.nav().t <= m.t)
        else {
            self.meas.remove(&Key(m.t, m.sensor));
            let i = m.sensor as usize;
            self.stats[i].late -= 1;
            self.stats[i].refuse(Refusal::TooLate);
            self.finals.push_back(Final::Refused {
                sensor: m.sensor,
                t: m.t,
                reason: Refusal::TooLate,
            });
            events.push(Event::Refused {
                sensor: m.sensor,
                t: m.t,
                reason: Refusal::TooLate,
            });
            return Ok(());
        };
        self.checkpoints.truncate(c + 1);
        let cp = &self.checkpoints[c];
        let from_t = cp.core.filter.nav().t;
        self.core = cp.core.clone();
        let keep = (cp.produced - self.produced_base) as usize;
        self.produced.truncate(keep);
        let imu_next = cp.imu_next;
        events.push(Event::Replayed {
            from_t,
            late_t: m.t,
            late_sensor: m.sensor,
        });
        self.core.flags |= flags::LATE_MEASUREMENT;
        // The measurements of the checkpoint's epoch, then the kept samples after it.
        self.apply_all_at(from_t, events)?;
        let start = (imu_next - self.imu_base) as usize;
        let samples: Vec<ImuSample> = self.imu_buf.iter().skip(start).copied().collect();
        for s in &samples {
            self.advance(s, events)?;
        }
        Ok(())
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
        if self.timing.replay_window_s > 0.0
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
            let frac = (tm - t_from) / total;
            let part = ImuIncrement {
                dtheta_ib_b: inc.dtheta_ib_b * frac,
                dv_ib_b: inc.dv_ib_b * frac,
                dt: tm - t_from,
            };
            self.core.filter.propagate_to(&part, tm, extra)?;
            self.apply_all_at(tm, events)?;
            self.outputs_due(events)?;
            t_from = tm;
        }
        let frac = (t_end - t_from) / total;
        let rest = ImuIncrement {
            dtheta_ib_b: inc.dtheta_ib_b * frac,
            dv_ib_b: inc.dv_ib_b * frac,
            dt: t_end - t_from,
        };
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
        let model = match prepare(&self.core.filter, i, &m.value) {
            Ok(p) => p,
            Err(reason) => {
                self.produced.push_back(Final::Refused {
                    sensor: m.sensor,
                    t: m.t,
                    reason,
                });
                events.push(Event::Refused {
                    sensor: m.sensor,
                    t: m.t,
                    reason,
                });
                return Ok(());
            }
        };
        let limit = self.gate_limits[model.dim().min(6)];
        let recover = self.core.filter.config().gate_recover_after;
        let gate = if !self.opts.gate || limit.is_infinite() {
            Gate::Off
        } else if recover > 0 && self.core.consecutive[i] >= recover {
            Gate::Recover(limit)
        } else {
            Gate::On(limit)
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
        let mut outcome = self.core.filter.update(model.as_ref(), gate)?;
        outcome.fading = fading;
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
        if outcome.inflation.is_some() {
            self.core.flags |= flags::GATE_RECOVERY;
        }
        self.produced.push_back(Final::Update {
            sensor: m.sensor,
            t: m.t,
            outcome,
        });
        events.push(Event::Update {
            sensor: m.sensor,
            t: m.t,
            outcome,
        });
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
        let mut k = self.core.out_k;
        while k as f64 / rate <= t + 1e-9 {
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

    fn drain_log(&mut self) {
        if self.core.filter.logging() {
            for e in self.core.filter.take_log() {
                self.produced.push_back(Final::Log(e));
            }
        }
    }

    fn checkpoint(&mut self) {
        let imu_next = self.imu_base + self.imu_buf.len() as u64;
        self.checkpoint_after(imu_next);
    }

    fn checkpoint_after(&mut self, imu_next: u64) {
        if self.timing.replay_window_s <= 0.0 {
            return;
        }
        self.checkpoints.push_back(Checkpoint {
            core: self.core.clone(),
            imu_next,
            produced: self.produced_base + self.produced.len() as u64,
        });
    }

    /// Drop what no replay can need any more and commit what it can no longer change.
    fn trim(&mut self) {
        let now = self.now();
        let horizon = now - self.timing.replay_window_s;
        while self.checkpoints.len() >= 2 && self.checkpoints[1].core.filter.nav().t <= horizon {
            self.checkpoints.pop_front();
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

    fn commit_all(&mut self) {
        while let Some(item) = self.produced.pop_front() {
            self.produced_base += 1;
            self.commit(item);
        }
    }

    fn commit(&mut self, item: Final) {
        match &item {
            Final::Update { sensor, t, outcome } => {
                let st = &mut self.stats[*sensor as usize];
                if outcome.inflation.is_some() {
                    st.recoveries.push(*t);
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
            Final::Refused { sensor, reason, .. } => {
                self.stats[*sensor as usize].refuse(*reason);
            }
            _ => {}
        }
        self.imu = self.core.imu;
        self.finals.push_back(item);
    }
}
