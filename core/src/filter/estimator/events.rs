//! What the estimator reports: per-sensor and IMU statistics, output flags, snapshots, the
//! real-time events and the final (replayed) stream, and the driver's options.

use super::*;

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
    /// Times of the gate recoveries (after consecutive rejections: a covariance inflation, or
    /// a re-run from the first rejected measurement with the gate open) [s].
    pub recoveries: Vec<f64>,
    /// How many of them were re-runs (recoveries by replay).
    pub recovery_replays: u64,
    /// How many of them inflated the covariance (at once, or at the end of a re-run).
    pub recovery_inflations: u64,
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
    pub(super) fn refuse(&mut self, r: Refusal) {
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
    /// A gate recovery inflated the covariance, or re-ran the filter with the gate open.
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

/// What became of one measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Verdict {
    /// Used, or rejected by the innovation gate (`outcome.rejected`).
    Update(UpdateOutcome),
    /// Refused before the filter (a bad value at the update, or bad timing on arrival).
    Refused(Refusal),
}

/// One measurement's verdict, with the sensor and time it belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasurementVerdict {
    /// Sensor index.
    pub sensor: u16,
    /// Measurement time [s].
    pub t: f64,
    /// What became of it.
    pub verdict: Verdict,
}

/// What the estimator reports as it goes.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A measurement was used, rejected by the gate or refused (also inside a replay).
    Measurement(MeasurementVerdict),
    /// The filter was re-run from `from_t` for a late measurement.
    Replayed {
        /// Time of the checkpoint it started from [s].
        from_t: f64,
        /// The late measurement's time [s].
        late_t: f64,
        /// The late measurement's sensor (its update in the replay is its first; the others'
        /// are applied again).
        late_sensor: u16,
        /// How many of the measurement events after this one are the re-run's (the late
        /// measurement's among them); any after those are new (a record fed after the replay
        /// in the same feed, as the standstill detector's late ZARU and the record it was due
        /// before).
        verdicts: usize,
    },
    /// A gate recovery of `sensor` re-ran the filter from its first rejected measurement
    /// `from_t` with its gate open; the measurements before `to_t` were used this time (their
    /// new verdicts are in the final stream, not repeated here).
    Recovered {
        /// The sensor [index].
        sensor: u16,
        /// Its first rejected measurement of the run [s].
        from_t: f64,
        /// The measurement that asked for the recovery [s].
        to_t: f64,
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
    /// A measurement used, rejected by the gate or refused, once no replay can change it.
    Measurement(MeasurementVerdict),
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

impl EstimatorOptions {
    /// Gated, with output points every `1 / output_rate_hz` s kept in the final stream for a
    /// smoother, and measurements at the start time applied there.
    pub fn smoothing(output_rate_hz: f64) -> Self {
        Self {
            gate: true,
            output_rate_hz,
            smoother_outputs: true,
            start_exclusive: false,
        }
    }
}

/// For each of `events` (one feed's, or several feeds' in order), whether it is a measurement
/// applied again in a replay for another, late measurement: the `verdicts` measurement events
/// after a [`Event::Replayed`] marker, but the late measurement's own (its first verdict).
/// The others are first verdicts (a measurement's first report, or after a gate recovery
/// outside a replay, the asking measurement's and those after it).
pub fn reapplied(events: &[Event]) -> Vec<bool> {
    let mut late = None;
    let mut rest = 0;
    events
        .iter()
        .map(|e| match e {
            Event::Replayed {
                late_t,
                late_sensor,
                verdicts,
                ..
            } => {
                late = Some((*late_t, *late_sensor));
                rest = *verdicts;
                false
            }
            Event::Measurement(v) if rest > 0 => {
                rest -= 1;
                late != Some((v.t, v.sensor))
            }
            _ => false,
        })
        .collect()
}
