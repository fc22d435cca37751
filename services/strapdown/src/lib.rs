//! The strapdown process: integrates every IMU sample with the navigation equations, publishes
//! the navigation state at IMU rate, and applies the filter's corrections.
//!
//! A correction is the corrected state at one IMU epoch plus the IMU error estimates from then
//! on. When it arrives after later samples were already integrated (a late correction), the
//! process goes back to that epoch, takes the corrected state, and integrates the kept samples
//! again with the new compensation, publishing those epochs again (flagged
//! [`aidnav_ipc::NAV_REINTEGRATED`]); so the result is the same as if the correction had been
//! on time. A correction is checked and its epoch located before anything changes: a refused
//! one (bad values, stale id, an epoch no longer kept, an INITIAL state while integrating)
//! leaves the state, the compensation and the correction id as they were.
//!
//! Until it has its initial state the process publishes [`aidnav_ipc::NAV_WAITING`] states, so
//! that a starting filter process knows the mission has not begun. A restarted strapdown process
//! takes the filter's latest correction (the stream keeps it) and the IMU samples after it (the
//! IMU stream keeps the last 512). A stalled IMU stream is noticed with a deadline: the process
//! then publishes its last state flagged [`aidnav_ipc::NAV_DEGRADED`] once per deadline.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::dataset::records::ImuSample;
use aidnav_core::filter::Compensation;
use aidnav_core::filter::TimingOptions;
use aidnav_core::filter::estimator::{LastRates, imu_in_order, imu_steps};
use aidnav_core::strapdown::{ImuIncrement, NavState, Strapdown};
use aidnav_ipc as m;
use aidnav_service_common::convert::{self, Bad};
use aidnav_service_common::mission::{self, Ending, MissionEnd};
use aidnav_service_common::{
    Cadence, CommonArgs, Ctx, PER_PASS, Pub, Publishers, StartGate, Sub, Waker, monotonic_ns,
    seconds,
};
use anyhow::Result;

/// Options of the strapdown process.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Connection to the run.
    #[command(flatten)]
    pub common: CommonArgs,
    /// IMU deadline [ms]: no sample for this long marks the output degraded.
    #[arg(long, default_value_t = 50.0)]
    pub imu_deadline_ms: f64,
}

impl Args {
    /// Check every value without starting anything.
    pub fn check(&self) -> Result<()> {
        self.common.check()?;
        seconds("--imu-deadline-ms (in seconds)", self.imu_deadline_ms / 1e3)?;
        Ok(())
    }

    /// The options as command-line arguments.
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = self.common.to_argv();
        v.push(format!("--imu-deadline-ms={}", self.imu_deadline_ms));
        v
    }
}

/// What the process did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Summary {
    /// IMU samples integrated (first time).
    pub integrated: u64,
    /// IMU samples refused (bad values, not later than the state).
    pub imu_refused: u64,
    /// IMU samples at or before the epoch a restarted process started from (the stream's
    /// history, already covered by the filter's correction): skipped, not refused.
    pub imu_before_start: u64,
    /// IMU samples refused by their sequence number (repeated, out of order).
    pub imu_out_of_order: u64,
    /// IMU samples missing in the stream (sequence gaps, and what END announced but never came).
    pub imu_lost: u64,
    /// Navigation states a full subscriber could not take (without back-pressure) or gave up on.
    pub nav_dropped: u64,
    /// Corrections applied.
    pub corrections: u64,
    /// Corrections refused (bad values, stale, unknown epoch, INITIAL while integrating).
    pub corrections_refused: u64,
    /// Epochs integrated again after late corrections.
    pub reintegrated: u64,
    /// Deadline misses of the IMU stream.
    pub degraded: u64,
}

/// An integrated epoch, kept so that a late correction can go back to it.
#[derive(Clone, Debug)]
struct Kept {
    seq: u64,
    raw: ImuSample,
    received_ns: u64,
    sent_ns: u64,
    /// The integrator after this epoch.
    after: Strapdown,
}

/// How many epochs are kept for late corrections (5.12 s at 100 Hz).
pub const KEPT: usize = 512;

/// One epoch to publish.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Epoch {
    /// IMU sequence number.
    pub seq: u64,
    /// The state after it.
    pub state: NavState,
    /// The compensated increment integrated.
    pub inc: ImuIncrement,
    /// When the IMU sample came [ns].
    pub received_ns: u64,
    /// When its source sent it [ns].
    pub sent_ns: u64,
    /// `NAV_*` flags.
    pub flags: u64,
}

/// An IMU sample as received.
#[derive(Clone, Copy, Debug)]
pub struct Input {
    /// Sequence number.
    pub seq: u64,
    /// The checked sample.
    pub raw: ImuSample,
    /// When it came [ns].
    pub received_ns: u64,
    /// When its source sent it [ns].
    pub sent_ns: u64,
}

/// The integrator, its kept epochs and its corrections: the process's state without any IPC,
/// so that its rules can be tested directly.
#[derive(Debug)]
pub struct Core {
    sd: Option<Strapdown>,
    comp: Compensation,
    /// (run id, correction id) of the last correction taken.
    correction: Option<(u64, u64)>,
    correction_applied_ns: u64,
    kept: VecDeque<Kept>,
    /// Samples received before the first state is known.
    pending: VecDeque<Input>,
    /// The IMU epoch a restart started from: samples up to it are covered.
    started_after: Option<u64>,
    /// Checked corrections for epochs not integrated yet, in id order.
    parked: VecDeque<Checked>,
    /// Every epoch since a fresh start is kept (so the initial state can still be corrected).
    start_kept: bool,
    /// Counts.
    pub summary: Summary,
}

/// Where a checked correction applies.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Epoch_ {
    Initial,
    At(u64),
}

/// A correction that passed every check.
#[derive(Clone, Debug, PartialEq)]
struct Checked {
    nav: NavState,
    comp: Compensation,
    run_id: u64,
    id: u64,
    epoch: Epoch_,
}

impl Default for Core {
    fn default() -> Self {
        Self::new()
    }
}

impl Core {
    /// Waiting for the initial state.
    pub fn new() -> Self {
        Self {
            sd: None,
            comp: Compensation::default(),
            correction: None,
            correction_applied_ns: 0,
            kept: VecDeque::new(),
            pending: VecDeque::new(),
            started_after: None,
            parked: VecDeque::new(),
            start_kept: false,
            summary: Summary::default(),
        }
    }

    /// The current state (none before the initial state).
    pub fn state(&self) -> Option<&NavState> {
        self.sd.as_ref().map(Strapdown::state)
    }
    /// The compensation in use.
    pub fn compensation(&self) -> &Compensation {
        &self.comp
    }
    /// Id of the last correction taken (0 before any).
    pub fn correction_id(&self) -> u64 {
        self.correction.map_or(0, |c| c.1)
    }
    /// When that correction was applied [ns].
    pub fn correction_applied_ns(&self) -> u64 {
        self.correction_applied_ns
    }
    /// Whether samples were integrated since the state was set (the mission runs).
    pub fn integrating(&self) -> bool {
        self.sd.as_ref().is_some_and(|sd| sd.steps() > 0)
    }
    /// The newest kept epoch: sequence number, receive and send times.
    pub fn newest(&self) -> Option<(u64, u64, u64)> {
        self.kept.back().map(|k| (k.seq, k.received_ns, k.sent_ns))
    }

    /// Integrate one sample on the current integrator; `None` if it was refused.
    fn integrate(&mut self, i: Input, flags: u64) -> Option<Epoch> {
        let sd = self.sd.as_mut()?;
        let t_now = sd.state().t;
        if !imu_in_order(i.raw.t, t_now) || aidnav_core::strapdown::validate(&i.raw.inc).is_err() {
            self.summary.imu_refused += 1;
            return None;
        }
        // A gap in the stamps is bridged as the estimator bridges it (the same sub-steps and
        // interpolated rates), so that time follows the stamps.
        let last = self.kept.back().map(|k| LastRates::of(&k.raw));
        let Ok((steps, _)) = imu_steps(t_now, last.as_ref(), &i.raw, &TimingOptions::default())
        else {
            self.summary.imu_refused += 1;
            return None;
        };
        let mut trial = sd.clone();
        let mut inc = aidnav_core::strapdown::ImuIncrement {
            dtheta_ib_b: aidnav_core::frames::Vec3::zeros(),
            dv_ib_b: aidnav_core::frames::Vec3::zeros(),
            dt: 0.0,
        };
        for st in &steps {
            let c = self.comp.apply(&st.inc);
            if trial.step_to(&c, st.t_end).is_err() {
                self.summary.imu_refused += 1;
                return None;
            }
            inc.dtheta_ib_b += c.dtheta_ib_b;
            inc.dv_ib_b += c.dv_ib_b;
            inc.dt += c.dt;
        }
        *sd = trial;
        let state = *sd.state();
        self.kept.push_back(Kept {
            seq: i.seq,
            raw: i.raw,
            received_ns: i.received_ns,
            sent_ns: i.sent_ns,
            after: sd.clone(),
        });
        while self.kept.len() > KEPT {
            self.kept.pop_front();
            self.start_kept = false;
        }
        Some(Epoch {
            seq: i.seq,
            state,
            inc,
            received_ns: i.received_ns,
            sent_ns: i.sent_ns,
            flags,
        })
    }

    /// Take one IMU sample; returns the epochs to publish.
    pub fn take_imu(&mut self, i: Input) -> Vec<Epoch> {
        if self.sd.is_none() {
            self.pending.push_back(i);
            while self.pending.len() > KEPT {
                self.pending.pop_front();
            }
            return Vec::new();
        }
        if self.started_after.is_some_and(|a| i.seq <= a) {
            self.summary.imu_before_start += 1;
            return Vec::new();
        }
        match self.integrate(i, 0) {
            Some(e) => {
                self.summary.integrated += 1;
                let mut out = vec![e];
                out.extend(self.unpark(i.seq, monotonic_ns()));
                out
            }
            None => Vec::new(),
        }
    }

    /// Take a correction; returns the epochs to publish (the waiting samples after a start,
    /// the kept ones integrated again after a late correction). Every check comes first: on
    /// `Err` nothing has changed. A correction for an epoch not integrated yet (the filter
    /// took the IMU sample before this process) is checked and parked, and applied when that
    /// epoch is integrated.
    pub fn apply(&mut self, c: &m::FilterCorrection, now_ns: u64) -> Result<Vec<Epoch>, Bad> {
        let checked = self.check(c)?;
        let newest = self.kept.back().map(|k| k.seq);
        if let Epoch_::At(seq) = checked.epoch
            && self.sd.is_some()
            && newest.is_none_or(|n| seq > n)
            && self.started_after.is_none_or(|a| seq > a)
        {
            self.parked.push_back(checked);
            return Ok(Vec::new());
        }
        Ok(self.commit(checked, now_ns))
    }

    /// Validate and locate a correction (no change).
    fn check(&self, c: &m::FilterCorrection) -> Result<Checked, Bad> {
        let nav = convert::nav_state(&c.nav)?;
        let comp = convert::compensation(&c.compensation)?;
        let latest = self
            .parked
            .back()
            .map(|p| (p.run_id, p.id))
            .or(self.correction);
        if let Some((run, id)) = latest
            && run == c.run_id
            && c.id <= id
        {
            return Err(Bad::OutOfRange("correction id (stale)", c.id as f64));
        }
        let initial = c.epoch_imu_seq == m::EPOCH_INITIAL;
        let kind_ok = match c.kind {
            m::CORRECTION_INITIAL => initial,
            m::CORRECTION_UPDATE => true,
            m::CORRECTION_RESTART | m::CORRECTION_RESYNC => !initial,
            _ => false,
        };
        if !kind_ok {
            return Err(Bad::UnknownKind(c.kind));
        }
        if initial && self.integrating() {
            // A new mission's initial state while this one runs: refused. An update of the
            // initial state (a measurement taken before the first IMU sample, which the
            // filter took before this process integrated on) goes back to the start, if every
            // epoch since is still kept.
            if c.kind == m::CORRECTION_INITIAL {
                return Err(Bad::OutOfRange(
                    "INITIAL correction while integrating (mission running)",
                    c.id as f64,
                ));
            }
            if !self.start_kept {
                return Err(Bad::OutOfRange(
                    "correction epoch (the initial state, not kept)",
                    c.id as f64,
                ));
            }
        }
        let epoch = if initial {
            Epoch_::Initial
        } else {
            let newest = self.kept.back().map(|k| k.seq);
            let future = newest.is_none_or(|n| c.epoch_imu_seq > n);
            if self.sd.is_some() && !future && !self.kept.iter().any(|k| k.seq == c.epoch_imu_seq) {
                return Err(Bad::OutOfRange(
                    "correction epoch (not kept)",
                    c.epoch_imu_seq as f64,
                ));
            }
            Epoch_::At(c.epoch_imu_seq)
        };
        Ok(Checked {
            nav,
            comp,
            run_id: c.run_id,
            id: c.id,
            epoch,
        })
    }

    /// Apply a checked correction: the only place that changes state for one.
    fn commit(&mut self, c: Checked, now_ns: u64) -> Vec<Epoch> {
        let at = match c.epoch {
            Epoch_::Initial => None,
            Epoch_::At(seq) => self.kept.iter().position(|k| k.seq == seq),
        };
        let restart_from_initial = c.epoch == Epoch_::Initial && self.integrating();
        self.correction = Some((c.run_id, c.id));
        self.correction_applied_ns = now_ns;
        self.comp = c.comp;
        self.summary.corrections += 1;
        if restart_from_initial || at.is_some() {
            let later: Vec<Kept> = match at {
                Some(i) => {
                    // Back to epoch i, corrected; integrate the later kept samples again.
                    let mut sd = self.kept[i].after.clone();
                    sd.set_state(c.nav);
                    self.kept[i].after = sd.clone();
                    self.sd = Some(sd);
                    self.kept.drain(i + 1..).collect()
                }
                None => {
                    // Back to the start, corrected; every kept sample again.
                    self.sd = Some(Strapdown::new(c.nav));
                    self.kept.drain(..).collect()
                }
            };
            let mut out = Vec::with_capacity(later.len());
            for k in later {
                let input = Input {
                    seq: k.seq,
                    raw: k.raw,
                    received_ns: k.received_ns,
                    sent_ns: k.sent_ns,
                };
                if let Some(e) = self.integrate(input, m::NAV_REINTEGRATED) {
                    self.summary.reintegrated += 1;
                    out.push(e);
                }
            }
            out
        } else {
            let after = match c.epoch {
                Epoch_::Initial => None,
                Epoch_::At(seq) => {
                    tracing::info!(
                        "starting from the filter's correction {} at IMU epoch {seq} (t = {:.2} s)",
                        c.id,
                        c.nav.t
                    );
                    Some(seq)
                }
            };
            self.start(c.nav, after)
        }
    }

    /// After epoch `seq` was integrated: the parked corrections for it are applied now (on
    /// time), those for epochs that were skipped are refused.
    fn unpark(&mut self, seq: u64, now_ns: u64) -> Vec<Epoch> {
        let mut out = Vec::new();
        while let Some(p) = self.parked.front() {
            let Epoch_::At(at) = p.epoch else { break };
            if at > seq {
                break;
            }
            let p = self.parked.pop_front().unwrap();
            if at == seq {
                out.extend(self.commit(p, now_ns));
            } else {
                self.summary.corrections_refused += 1;
                tracing::warn!("correction {} refused: its epoch {at} never came", p.id);
            }
        }
        out
    }

    /// Start from `nav` (a fresh or a restarted process) and integrate the waiting samples
    /// after `after_seq`.
    fn start(&mut self, nav: NavState, after_seq: Option<u64>) -> Vec<Epoch> {
        self.sd = Some(Strapdown::new(nav));
        self.kept.clear();
        self.started_after = after_seq;
        self.start_kept = after_seq.is_none();
        let pending = std::mem::take(&mut self.pending);
        let mut out = Vec::new();
        for i in pending {
            // Covered samples are counted as such (in take_imu); others must be later.
            if i.raw.t > nav.t || self.started_after.is_some_and(|a| i.seq <= a) {
                out.extend(self.take_imu(i));
            }
        }
        out
    }
}

struct Io {
    nav: Pub<m::NavigationState>,
    wake_aiding: Waker,
}

impl Io {
    fn publish(&mut self, core: &Core, e: &Epoch) -> Result<()> {
        let correction_id = core.correction_id();
        let applied = core.correction_applied_ns();
        let comp = convert::compensation_fields(core.compensation());
        self.nav.send_with(|msg| {
            msg.header.t_ns = m::t_ns(e.state.t);
            msg.imu_seq = e.seq;
            msg.correction_id = correction_id;
            msg.flags = e.flags;
            convert::write_nav_fields(&mut msg.nav, &e.state);
            msg.dtheta_ib_b = e.inc.dtheta_ib_b.into_vector().into();
            msg.dv_ib_b = e.inc.dv_ib_b.into_vector().into();
            msg.dt_s = e.inc.dt;
            msg.compensation = comp;
            msg.imu_received_ns = e.received_ns;
            msg.correction_applied_ns = applied;
            msg.imu_sent_ns = e.sent_ns;
            msg.published_ns = monotonic_ns();
        })?;
        self.wake_aiding.wake();
        Ok(())
    }

    fn publish_all(&mut self, core: &Core, epochs: &[Epoch]) -> Result<()> {
        for e in epochs {
            self.publish(core, e)?;
        }
        Ok(())
    }
}

/// Run the strapdown process until the mission ends, SHUTDOWN, or SIGINT/SIGTERM.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    args.check()?;
    let ctx = Ctx::new("strapdown", &args.common, stop)?;
    ctx.realtime();
    // The publisher first: the filter and the archive wait for it before they count as IMU
    // readers.
    let mut io = Io {
        nav: ctx.publisher::<m::NavigationState>()?,
        wake_aiding: ctx.waker(m::Wake::Aiding)?,
    };
    let mut corrections = ctx.subscriber::<m::FilterCorrection>()?;
    let mut mission = ctx.subscriber::<m::MissionControl>()?;
    // The filter's acknowledgement: at the end, its FINISHED says every correction was sent.
    let mut ack = ctx.subscriber::<m::FilterAck>()?;
    // The IMU subscriber last, in the loop below once the IMU stream has its publisher (so
    // that it is connected as it is created): the simulator starts when it counts the
    // pipeline's IMU readers (`aidnav_service_simulator::PIPELINE_IMU_READERS`), so every
    // other port exists by then. Until then the loop publishes the waiting state (a live view
    // may wait for it before the simulator is started) and takes corrections. A strapdown
    // runs without a filter (dead reckoning): it waits for the IMU only, and connects to a
    // correction publisher that comes later at its next read, which it does between every two
    // samples.
    let imu_probe = ctx.probe::<m::ImuSample>()?;
    let mut gate = StartGate::new(None);
    let mut imu: Option<Sub<m::ImuSample>> = None;
    let mut filter_finished = false;
    let mut waiter = ctx.waiter(m::Wake::Strapdown)?;
    let mut core = Core::new();
    let deadline = Duration::from_secs_f64(args.imu_deadline_ms / 1e3);
    let mut last_imu = Instant::now();
    let mut last_degraded = Instant::now();
    let mut last_waiting: Option<Instant> = None;
    let mut end = MissionEnd::new();
    let mut next_seq = 0u64;
    let mut cadence = Cadence::default();
    let mut ending = None;
    let mut more = false;
    while !ctx.stopping() {
        if !more {
            waiter.wait(deadline.min(mission::IDLE_WAIT));
        }
        more = false;
        io.nav.update_connections();
        while let Some(r) = mission.receive()? {
            end.take(&r);
        }
        drain_corrections(&mut corrections, &mut core, &mut io)?;
        if core.state().is_none()
            && last_waiting.is_none_or(|t| t.elapsed() > mission::WAITING_PERIOD)
        {
            io.nav.send_with(|msg| msg.flags = m::NAV_WAITING)?;
            io.wake_aiding.wake();
            last_waiting = Some(Instant::now());
        }
        let mut taken = 0;
        if imu.is_none() && gate.open(&[&imu_probe], &[])? {
            for s in [&corrections as &dyn Publishers, &mission, &ack] {
                s.connect()?;
            }
            imu = Some(ctx.subscriber::<m::ImuSample>()?);
        }
        while let Some(r) = match imu.as_mut() {
            Some(imu) => imu.receive()?,
            None => None,
        } {
            taken += 1;
            more = taken >= PER_PASS;
            let received_ns = monotonic_ns();
            let now = Instant::now();
            last_imu = now;
            cadence.arrived(now);
            end.input();
            let seq = r.header.seq;
            next_seq = next_seq.max(seq + 1);
            let checked = convert::imu_sample(&r);
            let sent_ns = r.sent_ns;
            drop(r);
            match checked {
                Ok(raw) => {
                    let epochs = core.take_imu(Input {
                        seq,
                        raw,
                        received_ns,
                        sent_ns,
                    });
                    io.publish_all(&core, &epochs)?;
                }
                Err(e) => {
                    core.summary.imu_refused += 1;
                    tracing::warn!("IMU sample {seq} refused: {e}");
                }
            }
            // Corrections between samples: the filter never waits long for room.
            drain_corrections(&mut corrections, &mut core, &mut io)?;
            if more {
                // The mission stream and the filter's acknowledgement in turn.
                break;
            }
        }
        waiter.expect(cadence.next());
        while let Some(a) = ack.receive()? {
            filter_finished |= a.flags & m::STATUS_FINISHED != 0;
        }
        match end.ending(next_seq, None) {
            // Every sample is here; the filter's last corrections follow its last sample:
            // wait for its FINISHED (or silence).
            Some(Ending::Complete) if !filter_finished && !end.silent() => {}
            Some(e) => {
                drain_corrections(&mut corrections, &mut core, &mut io)?;
                ending = Some(e);
                break;
            }
            None => {}
        }
        if end.announced().is_none()
            && last_imu.elapsed() > deadline
            && last_degraded.elapsed() > deadline
            && let Some(&s) = core.state()
            && let Some((seq, received_ns, sent_ns)) = core.newest()
        {
            let zero = ImuIncrement {
                dtheta_ib_b: Default::default(),
                dv_ib_b: Default::default(),
                dt: 0.0,
            };
            io.publish(
                &core,
                &Epoch {
                    seq,
                    state: s,
                    inc: zero,
                    received_ns,
                    sent_ns,
                    flags: m::NAV_DEGRADED,
                },
            )?;
            core.summary.degraded += 1;
            last_degraded = Instant::now();
        }
    }
    let mut s = core.summary;
    if !core.parked.is_empty() {
        tracing::warn!(
            "{} corrections for epochs never integrated",
            core.parked.len()
        );
        s.corrections_refused += core.parked.len() as u64;
    }
    let stats = imu.map(|imu| imu.stats).unwrap_or_default();
    s.imu_out_of_order = stats.out_of_order;
    s.imu_lost = stats.lost;
    if let Some(Ending::Silent { imu_missing, .. }) = ending {
        tracing::warn!("the mission ended without {imu_missing} announced IMU samples");
        s.imu_lost += imu_missing;
    }
    s.nav_dropped = io.nav.dropped();
    if ctx.stopping() {
        tracing::info!("stopped by a signal");
    }
    tracing::info!(
        "summary: {} samples integrated, {} refused, {} out of order, {} lost, {} from before the start state skipped; {} navigation states dropped; {} corrections ({} refused), {} epochs integrated again, {} deadline misses",
        s.integrated,
        s.imu_refused,
        s.imu_out_of_order,
        s.imu_lost,
        s.imu_before_start,
        s.nav_dropped,
        s.corrections,
        s.corrections_refused,
        s.reintegrated,
        s.degraded
    );
    Ok(s)
}

fn drain_corrections(
    sub: &mut aidnav_service_common::Sub<m::FilterCorrection>,
    core: &mut Core,
    io: &mut Io,
) -> Result<()> {
    while let Some(r) = sub.receive()? {
        match core.apply(&r, monotonic_ns()) {
            Ok(epochs) => io.publish_all(core, &epochs)?,
            Err(e) => {
                core.summary.corrections_refused += 1;
                tracing::warn!("correction {} refused: {e}", r.id);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aidnav_core::frames::Vec3;
    use aidnav_core::nvector::Position;
    use aidnav_core::rotation::Euler;

    fn start_state() -> NavState {
        NavState::new(
            0.0,
            Position::from_lat_lon(89.9f64.to_radians(), 179.9f64.to_radians(), -30.0).unwrap(),
            Vec3::new(1.5, 0.2, 0.0),
            Euler {
                roll: 0.01,
                pitch: -0.02,
                yaw: 2.0,
            },
            0.3,
        )
    }

    fn sample(seq: u64) -> Input {
        let t = (seq + 1) as f64 * 0.01;
        Input {
            seq,
            raw: ImuSample {
                t,
                inc: ImuIncrement {
                    dtheta_ib_b: Vec3::new(1e-5, -2e-5, 3e-4),
                    dv_ib_b: Vec3::new(0.01, 0.0, -0.0981),
                    dt: 0.01,
                },
            },
            received_ns: seq,
            sent_ns: seq,
        }
    }

    fn correction(kind: u64, id: u64, epoch: u64, nav: &NavState) -> m::FilterCorrection {
        m::FilterCorrection {
            id,
            epoch_imu_seq: epoch,
            kind,
            run_id: 7,
            nav: convert::nav_fields(nav),
            compensation: convert::compensation_fields(&Compensation::default()),
            ..Default::default()
        }
    }

    /// A strapdown started, N samples integrated, and a correction at epoch C applied.
    fn running() -> Core {
        let mut c = Core::new();
        c.apply(
            &correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &start_state()),
            1,
        )
        .unwrap();
        for k in 0..N {
            assert_eq!(c.take_imu(sample(k)).len(), 1);
        }
        let i = c.kept.iter().position(|k| k.seq == C).unwrap();
        let mut at_c = c.kept[i].after.state().to_owned();
        at_c.h += 1.0;
        let re = c
            .apply(&correction(m::CORRECTION_UPDATE, 1, C, &at_c), 2)
            .unwrap();
        assert_eq!(
            re.len() as u64,
            N - C - 1,
            "the later epochs integrated again"
        );
        c
    }

    /// Samples `running` integrates (more than are kept, so the first ones are gone).
    const N: u64 = KEPT as u64 + 20;
    /// Its correction's epoch.
    const C: u64 = N - 10;

    #[derive(Debug, PartialEq)]
    struct Snapshot {
        state: Option<NavState>,
        comp: Compensation,
        correction: Option<(u64, u64)>,
        applied_ns: u64,
        kept: Vec<(u64, NavState)>,
        started_after: Option<u64>,
        parked: usize,
    }

    fn snapshot(c: &Core) -> Snapshot {
        Snapshot {
            state: c.state().copied(),
            comp: c.comp,
            correction: c.correction,
            applied_ns: c.correction_applied_ns,
            kept: c.kept.iter().map(|k| (k.seq, *k.after.state())).collect(),
            started_after: c.started_after,
            parked: c.parked.len(),
        }
    }

    #[test]
    fn a_refused_correction_changes_nothing() {
        let base = running();
        let good_state = *base.state().unwrap();
        let mut big_bias = convert::compensation_fields(&Compensation::default());
        big_bias.gyro_bias = [0.5, 0.0, 0.0];
        let cases: Vec<(&str, m::FilterCorrection)> = vec![
            ("epoch not kept", {
                let mut c = correction(m::CORRECTION_UPDATE, 2, 5, &good_state);
                c.compensation = big_bias;
                c
            }),
            ("stale id", {
                let mut c = correction(m::CORRECTION_UPDATE, 1, N - 5, &good_state);
                c.compensation = big_bias;
                c
            }),
            ("NaN attitude", {
                let mut c = correction(m::CORRECTION_UPDATE, 2, N - 5, &good_state);
                c.nav.c_lb[0] = f64::NAN;
                c.compensation = big_bias;
                c
            }),
            ("bias out of range", {
                let mut c = correction(m::CORRECTION_UPDATE, 2, N - 5, &good_state);
                c.compensation.accel_bias = [1e3, 0.0, 0.0];
                c
            }),
            ("INITIAL while integrating", {
                let mut c = correction(m::CORRECTION_INITIAL, 2, m::EPOCH_INITIAL, &start_state());
                c.compensation = big_bias;
                c
            }),
            ("update of an initial state no longer kept", {
                let mut c = correction(m::CORRECTION_UPDATE, 2, m::EPOCH_INITIAL, &good_state);
                c.compensation = big_bias;
                c
            }),
            ("kind and epoch disagree", {
                let mut c = correction(m::CORRECTION_INITIAL, 2, N - 5, &good_state);
                c.compensation = big_bias;
                c
            }),
        ];
        for (name, c) in cases {
            let mut core = running();
            let before = snapshot(&core);
            assert!(core.apply(&c, 99).is_err(), "{name}: accepted");
            assert_eq!(snapshot(&core), before, "{name}: state changed");
            // And the next sample goes on from the unchanged state with the old compensation.
            let mut twin = running();
            assert_eq!(core.take_imu(sample(N)), twin.take_imu(sample(N)), "{name}");
        }
    }

    #[test]
    fn an_accepted_late_correction_equals_an_on_time_one() {
        // Late: integrated to N - 1, corrected at C (in `running`), then N.
        let mut late = running();
        late.take_imu(sample(N));
        // On time: the same correction applied right after epoch 10.
        let mut on_time = Core::new();
        on_time
            .apply(
                &correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &start_state()),
                1,
            )
            .unwrap();
        for k in 0..=C {
            on_time.take_imu(sample(k));
        }
        let mut at_c = *on_time.state().unwrap();
        at_c.h += 1.0;
        on_time
            .apply(&correction(m::CORRECTION_UPDATE, 1, C, &at_c), 2)
            .unwrap();
        for k in C + 1..=N {
            on_time.take_imu(sample(k));
        }
        assert_eq!(late.state(), on_time.state());
        assert_eq!(late.correction_id(), 1);
    }

    #[test]
    fn a_correction_ahead_of_the_integration_waits_for_its_epoch() {
        // The filter took IMU sample 10 before this process did: its correction at epoch 10
        // is parked, then applied as sample 10 is integrated, as if on time.
        let mut early = Core::new();
        early
            .apply(
                &correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &start_state()),
                1,
            )
            .unwrap();
        for k in 0..5 {
            early.take_imu(sample(k));
        }
        let mut reference = Core::new();
        reference
            .apply(
                &correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &start_state()),
                1,
            )
            .unwrap();
        for k in 0..=10 {
            reference.take_imu(sample(k));
        }
        let mut at10 = *reference.state().unwrap();
        at10.h += 2.0;
        let c = correction(m::CORRECTION_UPDATE, 1, 10, &at10);
        reference.apply(&c, 2).unwrap();
        assert!(early.apply(&c, 2).unwrap().is_empty());
        assert_eq!(early.correction_id(), 0, "not applied before its epoch");
        for k in 5..=12 {
            early.take_imu(sample(k));
        }
        for k in 11..=12 {
            reference.take_imu(sample(k));
        }
        assert_eq!(early.state(), reference.state());
        assert_eq!(early.correction_id(), 1);
    }

    #[test]
    fn an_update_of_the_initial_state_after_integrating_goes_back_to_the_start() {
        // A measurement before the first IMU sample corrects the initial state; the filter
        // took it before this process integrated on.
        let mut late = Core::new();
        late.apply(
            &correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &start_state()),
            1,
        )
        .unwrap();
        for k in 0..8 {
            late.take_imu(sample(k));
        }
        let mut moved = start_state();
        moved.h += 3.0;
        let re = late
            .apply(
                &correction(m::CORRECTION_UPDATE, 1, m::EPOCH_INITIAL, &moved),
                2,
            )
            .unwrap();
        assert_eq!(re.len(), 8);
        let mut on_time = Core::new();
        on_time
            .apply(
                &correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &moved),
                1,
            )
            .unwrap();
        for k in 0..8 {
            on_time.take_imu(sample(k));
        }
        assert_eq!(late.state(), on_time.state());
    }

    #[test]
    fn an_initial_state_before_the_first_sample_may_be_replaced() {
        let mut c = Core::new();
        c.apply(
            &correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &start_state()),
            1,
        )
        .unwrap();
        let mut other = start_state();
        other.h = 5.0;
        let mut second = correction(m::CORRECTION_INITIAL, 0, m::EPOCH_INITIAL, &other);
        second.run_id = 8;
        c.apply(&second, 2).unwrap();
        assert_eq!(c.state().unwrap().h, 5.0);
    }
}
