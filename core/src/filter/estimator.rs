//! Driving the filter with a record stream: IMU samples propagate, measurements update at
//! their own time (the state is interpolated between the IMU samples around it, position
//! and attitude along the rotations between them; a
//! measurement waits until the IMU has reached its time), bad measurements are refused with
//! a counted reason, and outputs are produced at a fixed rate.

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{DVector, Vector3};

use super::models::{Refusal, prepare};
use super::{Filter, FilterError, UpdateOutcome};
use crate::dataset::records::{Measurement, Record};
use crate::frames::{Rot, Vec3};
use crate::rotation::{exp_so3, log_so3};
use crate::strapdown::{ImuIncrement, NavState};

/// Per-sensor statistics.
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
    /// Times at which a measurement was taken without the gate after
    /// [`GATE_RESET_AFTER`] consecutive rejections [s].
    pub gate_resets: Vec<f64>,
    consecutive_rejections: usize,
}

/// After this many consecutive gate rejections of one sensor, its next measurement is taken
/// without the gate (and the reset is recorded): a filter that has lost the truth must not
/// lock its aiding out for good. With a correct model ten consecutive rejections at the
/// default gate probability have a chance of 1e-40.
pub const GATE_RESET_AFTER: usize = 10;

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
}

/// What the estimator reports after a measurement or IMU step.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A measurement was used or rejected by the gate.
    Update {
        /// Sensor index.
        sensor: u16,
        /// Time [s].
        t: f64,
        /// Outcome.
        outcome: UpdateOutcome,
    },
    /// A measurement was refused before the filter (bad input).
    Refused {
        /// Sensor index.
        sensor: u16,
        /// Time [s].
        t: f64,
        /// Why.
        reason: Refusal,
    },
}

/// The record-stream driver around a [`Filter`].
#[derive(Debug)]
pub struct Estimator {
    filter: Filter,
    pending: VecDeque<Measurement>,
    last_t: Vec<f64>,
    /// Per-sensor statistics, in sensor order.
    pub stats: Vec<SensorStats>,
    /// IMU samples used.
    pub imu_samples: u64,
    /// IMU samples refused (not later than the previous one).
    pub imu_refused: u64,
    gate: bool,
    /// The most recent navigation states (newest last), so that a measurement that arrives
    /// late is compared with the state at its own time.
    history: VecDeque<NavState>,
}

/// How many past IMU epochs the estimator keeps for late measurements (2.56 s at 100 Hz).
pub const HISTORY_EPOCHS: usize = 256;

/// The increment to integrate for an IMU sample at `t_sample` when the last integrated epoch
/// is `t_now`: after a gap (lost samples) the increment spans the whole gap, up to
/// [`crate::strapdown::MAX_DT`]. `first` is true before any sample was integrated.
pub fn gap_increment(inc: &ImuIncrement, t_sample: f64, t_now: f64, first: bool) -> ImuIncrement {
    let mut inc = *inc;
    if !first && t_sample - t_now > 1.5 * inc.dt && t_sample - t_now <= crate::strapdown::MAX_DT {
        inc.dt = t_sample - t_now;
    }
    inc
}

/// Whether an IMU sample at `t_sample` can follow the epoch `t_now` (not NaN, later, positive
/// interval).
pub fn imu_in_order(inc: &ImuIncrement, t_sample: f64, t_now: f64) -> bool {
    !(t_sample.is_nan() || inc.dt.is_nan() || t_sample <= t_now || inc.dt <= 0.0)
}

impl Estimator {
    /// Wrap a filter. `gate` turns innovation gating on.
    pub fn new(filter: Filter, gate: bool) -> Self {
        let n = filter.config().sensors.len();
        Self {
            filter,
            pending: VecDeque::new(),
            last_t: vec![f64::NEG_INFINITY; n],
            stats: vec![SensorStats::default(); n],
            imu_samples: 0,
            imu_refused: 0,
            gate,
            history: VecDeque::with_capacity(HISTORY_EPOCHS + 1),
        }
    }

    /// The filter.
    pub fn filter(&self) -> &Filter {
        &self.filter
    }
    /// The filter, mutable (to drain its smoother log).
    pub fn filter_mut(&mut self) -> &mut Filter {
        &mut self.filter
    }

    /// Feed one record; returns what happened to measurements.
    pub fn feed(&mut self, rec: &Record) -> Result<Vec<Event>, FilterError> {
        let mut events = Vec::new();
        match rec {
            Record::Imu(s) => {
                let t_now = self.filter.nav().t;
                if !imu_in_order(&s.inc, s.t, t_now) {
                    // Out of order or duplicate.
                    self.imu_refused += 1;
                    return Ok(events);
                }
                let inc = gap_increment(&s.inc, s.t, t_now, self.imu_samples == 0);
                self.filter.propagate(&inc)?;
                self.after_step(&mut events)?;
            }
            Record::Measurement(m) => {
                let i = m.sensor as usize;
                if i >= self.stats.len() {
                    return Ok(events);
                }
                let reason = if !m.t.is_finite() {
                    Some(Refusal::NotFinite)
                } else if m.t <= self.last_t[i] {
                    Some(Refusal::NotMonotonic)
                } else if self.imu_samples == 0 && m.t < self.filter.nav().t {
                    Some(Refusal::BeforeImu)
                } else {
                    None
                };
                if let Some(reason) = reason {
                    *self.stats[i].refused.entry(reason).or_insert(0) += 1;
                    events.push(Event::Refused {
                        sensor: m.sensor,
                        t: m.t,
                        reason,
                    });
                    return Ok(events);
                }
                self.last_t[i] = m.t;
                self.pending.push_back(*m);
                self.drain(&mut events)?;
            }
            Record::Truth(_) => {}
        }
        Ok(events)
    }

    /// Take the next navigation state from a separate strapdown process: `next` was integrated
    /// from the current state with `compensated` (the increment after
    /// [`Filter::compensation`], already spanning any gap). Measurements that it reaches are
    /// processed, as [`Estimator::feed`] does for an IMU record.
    pub fn feed_nav(
        &mut self,
        next: NavState,
        compensated: &ImuIncrement,
    ) -> Result<Vec<Event>, FilterError> {
        let mut events = Vec::new();
        if !imu_in_order(compensated, next.t, self.filter.nav().t) {
            self.imu_refused += 1;
            return Ok(events);
        }
        self.filter.advance(next, compensated)?;
        self.after_step(&mut events)?;
        Ok(events)
    }

    fn after_step(&mut self, events: &mut Vec<Event>) -> Result<(), FilterError> {
        self.imu_samples += 1;
        if self.history.is_empty() {
            self.history.push_back(*self.filter.prev_nav());
        }
        self.history.push_back(*self.filter.nav());
        while self.history.len() > HISTORY_EPOCHS {
            self.history.pop_front();
        }
        self.drain(events)
    }

    /// The navigation state at `t`, interpolated between the kept epochs around it (the
    /// oldest kept one before them).
    fn state_at(&self, t: f64) -> NavState {
        let now = *self.filter.nav();
        if t >= now.t || self.history.len() < 2 {
            return interpolate(self.filter.prev_nav(), &now, t);
        }
        let i = self.history.partition_point(|s| s.t < t);
        if i == 0 {
            return self.history[0];
        }
        if i >= self.history.len() - 1 {
            return interpolate(self.filter.prev_nav(), &now, t);
        }
        interpolate(&self.history[i - 1], &self.history[i], t)
    }

    /// Process the pending measurements whose time the IMU has reached, oldest first.
    fn drain(&mut self, events: &mut Vec<Event>) -> Result<(), FilterError> {
        let now = self.filter.nav().t;
        let mut ready: Vec<Measurement> = Vec::new();
        self.pending.retain(|m| {
            if m.t <= now + 1e-9 {
                ready.push(*m);
                false
            } else {
                true
            }
        });
        ready.sort_by(|a, b| a.t.total_cmp(&b.t));
        for m in ready {
            events.push(self.apply(&m)?);
        }
        Ok(())
    }

    fn apply(&mut self, m: &Measurement) -> Result<Event, FilterError> {
        let i = m.sensor as usize;
        let prepared = match prepare(&self.filter, i, &m.value) {
            Ok(p) => p,
            Err(reason) => {
                *self.stats[i].refused.entry(reason).or_insert(0) += 1;
                return Ok(Event::Refused {
                    sensor: m.sensor,
                    t: m.t,
                    reason,
                });
            }
        };
        // The state at the measurement time, interpolated between the last two IMU states;
        // the difference to the current state is added to the prediction.
        let now = *self.filter.nav();
        let at_t = self.state_at(m.t);
        let (z_then, _) = (prepared.model)(&at_t, self.filter.estimates());
        let (z_now, _) = (prepared.model)(&now, self.filter.estimates());
        let shift = &z_now - &z_then;
        let model = prepared.model;
        let shifted = move |nav: &NavState, est: &DVector<f64>| {
            let (z, h) = model(nav, est);
            (z - &shift, h)
        };
        let reset = self.gate && self.stats[i].consecutive_rejections >= GATE_RESET_AFTER;
        let outcome = self.filter.update(
            &prepared.z,
            &prepared.r,
            &prepared.wrap,
            &shifted,
            self.gate && !reset,
        )?;
        if !outcome.rejected
            && let Some(last) = self.history.back_mut()
        {
            *last = *self.filter.nav();
        }
        let st = &mut self.stats[i];
        if reset {
            st.gate_resets.push(m.t);
        }
        if outcome.rejected {
            st.consecutive_rejections += 1;
        } else {
            st.consecutive_rejections = 0;
        }
        if outcome.rejected {
            *st.refused.entry(Refusal::Gated).or_insert(0) += 1;
            st.gated_times.push(m.t);
        } else {
            st.used += 1;
            st.nis_sum += outcome.nis;
            st.dim_sum += outcome.dim as u64;
        }
        Ok(Event::Update {
            sensor: m.sensor,
            t: m.t,
            outcome,
        })
    }
}

/// Linear interpolation of a navigation state between two IMU times (position along the
/// rotation between the two `c_el` and the height linearly, velocity linearly, attitude along
/// the rotation between them).
pub fn interpolate(a: &NavState, b: &NavState, t: f64) -> NavState {
    if b.t <= a.t || t >= b.t {
        return *b;
    }
    if t <= a.t {
        return *a;
    }
    let w = (t - a.t) / (b.t - a.t);
    let c_el_rel = log_so3(&(a.c_el.matrix().transpose() * b.c_el.matrix()));
    let c_el = Rot::from_matrix_unchecked(a.c_el.matrix() * exp_so3(&(c_el_rel * w)));
    let dv: Vector3<f64> = b.v_eb_l.into_vector() - a.v_eb_l.into_vector();
    let c_lb_rel = log_so3(&(a.c_lb.matrix().transpose() * b.c_lb.matrix()));
    NavState {
        t,
        c_el,
        h: a.h + (b.h - a.h) * w,
        v_eb_l: a.v_eb_l + Vec3::from_vector(dv * w),
        c_lb: Rot::from_matrix_unchecked(a.c_lb.matrix() * exp_so3(&(c_lb_rel * w))),
    }
}
