//! The strapdown process: integrates every IMU sample with the navigation equations, publishes
//! the navigation state at IMU rate, and applies the filter's corrections.
//!
//! A correction is the corrected state at one IMU epoch plus the IMU error estimates from then
//! on. When it arrives after later samples were already integrated (a late correction), the
//! process goes back to that epoch, takes the corrected state, and integrates the kept samples
//! again with the new compensation, publishing those epochs again (flagged
//! [`aidnav_ipc::NAV_REINTEGRATED`]); so the result is the same as if the correction had been
//! on time. A restarted strapdown process takes the filter's latest correction (the stream keeps
//! it) and the IMU samples after it (the IMU stream keeps the last 512). A stalled IMU stream
//! is noticed with a deadline: the process then publishes its last state flagged
//! [`aidnav_ipc::NAV_DEGRADED`] once per deadline.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::dataset::records::ImuSample;
use aidnav_core::filter::Compensation;
use aidnav_core::filter::TimingOptions;
use aidnav_core::filter::estimator::{LastRates, imu_in_order, imu_steps};
use aidnav_core::frames::Vec3;
use aidnav_core::strapdown::validate;
use aidnav_core::strapdown::{ImuIncrement, NavState, Strapdown};
use aidnav_ipc as m;
use aidnav_service_common::convert::{self, Bad};
use aidnav_service_common::{CommonArgs, Ctx, Pub, Waker, monotonic_ns};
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

/// What the process did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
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
    /// IMU samples missing in the stream.
    pub imu_lost: u64,
    /// Corrections applied.
    pub corrections: u64,
    /// Corrections refused (bad values, stale, unknown epoch).
    pub corrections_refused: u64,
    /// Epochs integrated again after late corrections.
    pub reintegrated: u64,
    /// Deadline misses of the IMU stream.
    pub degraded: u64,
}

/// An integrated epoch, kept so that a late correction can go back to it.
struct Kept {
    seq: u64,
    raw: ImuSample,
    received_ns: u64,
    /// The integrator after this epoch.
    after: Strapdown,
}

/// How many epochs are kept for late corrections (5.12 s at 100 Hz).
const KEPT: usize = 512;

struct State {
    sd: Option<Strapdown>,
    comp: Compensation,
    /// How IMU gaps are bridged (the estimator's defaults).
    timing: TimingOptions,
    /// (run id, correction id) of the last correction taken.
    correction: Option<(u64, u64)>,
    correction_applied_ns: u64,
    kept: VecDeque<Kept>,
    /// Samples received before the first state is known.
    pending: VecDeque<(u64, ImuSample, u64)>,
    /// The IMU epoch a restart started from: samples up to it are covered.
    started_after: Option<u64>,
    summary: Summary,
    nav: Pub<m::NavigationState>,
    wake_aiding: Waker,
}

impl State {
    fn publish(
        &mut self,
        seq: u64,
        s: &NavState,
        inc: &ImuIncrement,
        received_ns: u64,
        flags: u64,
    ) {
        let msg = m::NavigationState {
            header: m::Header {
                seq: 0,
                t_ns: m::t_ns(s.t),
            },
            imu_seq: seq,
            correction_id: self.correction.map_or(0, |c| c.1),
            flags,
            nav: convert::nav_fields(s),
            dtheta_ib_b: inc.dtheta_ib_b.into_vector().into(),
            dv_ib_b: inc.dv_ib_b.into_vector().into(),
            dt_s: inc.dt,
            compensation: convert::compensation_fields(&self.comp),
            imu_received_ns: received_ns,
            correction_applied_ns: self.correction_applied_ns,
        };
        if let Err(e) = self.nav.send(msg) {
            eprintln!("aidnav strapdown: {e:#}");
        }
        self.wake_aiding.wake();
    }

    /// Integrate one sample on the current integrator; `false` if it was refused.
    fn integrate(&mut self, seq: u64, raw: ImuSample, received_ns: u64, flags: u64) -> bool {
        let Some(sd) = self.sd.as_mut() else {
            return false;
        };
        let t_now = sd.state().t;
        if !imu_in_order(raw.t, t_now) || validate(&raw.inc).is_err() {
            self.summary.imu_refused += 1;
            return false;
        }
        // A gap is bridged as the estimator bridges it (same sub-steps and interpolation).
        let last = self.kept.back().map(|k| LastRates::of(&k.raw));
        let Ok((steps, _)) = imu_steps(t_now, last.as_ref(), &raw, &self.timing) else {
            self.summary.imu_refused += 1;
            return false;
        };
        let mut trial = sd.clone();
        let mut total = ImuIncrement {
            dtheta_ib_b: Vec3::zeros(),
            dv_ib_b: Vec3::zeros(),
            dt: 0.0,
        };
        for st in &steps {
            let inc = self.comp.apply(&st.inc);
            if trial.step_to(&inc, st.t_end).is_err() {
                self.summary.imu_refused += 1;
                return false;
            }
            total.dtheta_ib_b += inc.dtheta_ib_b;
            total.dv_ib_b += inc.dv_ib_b;
            total.dt += inc.dt;
        }
        *sd = trial;
        let inc = total;
        let s = *sd.state();
        self.kept.push_back(Kept {
            seq,
            raw,
            received_ns,
            after: sd.clone(),
        });
        while self.kept.len() > KEPT {
            self.kept.pop_front();
        }
        self.publish(seq, &s, &inc, received_ns, flags);
        true
    }

    fn take_imu(&mut self, seq: u64, raw: ImuSample, received_ns: u64) {
        if self.sd.is_none() {
            self.pending.push_back((seq, raw, received_ns));
            while self.pending.len() > KEPT {
                self.pending.pop_front();
            }
            return;
        }
        if self.started_after.is_some_and(|a| seq <= a) {
            self.summary.imu_before_start += 1;
            return;
        }
        if self.integrate(seq, raw, received_ns, 0) {
            self.summary.integrated += 1;
        }
    }

    /// Start from `nav` (a fresh or a restarted process) and integrate the waiting samples
    /// after `after_seq`.
    fn start(&mut self, nav: NavState, after_seq: Option<u64>) {
        self.sd = Some(Strapdown::new(nav));
        self.kept.clear();
        self.started_after = after_seq;
        let pending = std::mem::take(&mut self.pending);
        for (seq, raw, ns) in pending {
            // Covered samples are counted as such (in take_imu); others must be later.
            if raw.t > nav.t || self.started_after.is_some_and(|a| seq <= a) {
                self.take_imu(seq, raw, ns);
            }
        }
    }

    fn apply(&mut self, c: &m::FilterCorrection) -> Result<(), Bad> {
        let nav = convert::nav_state(&c.nav)?;
        let comp = convert::compensation(&c.compensation)?;
        if let Some((run, id)) = self.correction
            && run == c.run_id
            && c.id <= id
        {
            return Err(Bad::OutOfRange("correction id (stale)", c.id as f64));
        }
        let initial = c.epoch_imu_seq == m::EPOCH_INITIAL;
        let at = if initial {
            None
        } else {
            self.kept.iter().position(|k| k.seq == c.epoch_imu_seq)
        };
        self.correction = Some((c.run_id, c.id));
        self.correction_applied_ns = monotonic_ns();
        self.comp = comp;
        match at {
            Some(i) => {
                // Back to epoch i, corrected; integrate the later kept samples again.
                let mut sd = self.kept[i].after.clone();
                sd.set_state(nav);
                self.kept[i].after = sd.clone();
                let later: Vec<Kept> = self.kept.drain(i + 1..).collect();
                self.sd = Some(sd);
                for k in later {
                    if self.integrate(k.seq, k.raw, k.received_ns, m::NAV_REINTEGRATED) {
                        self.summary.reintegrated += 1;
                    }
                }
            }
            None if initial || self.sd.is_none() => {
                if !initial {
                    eprintln!(
                        "aidnav strapdown: starting from the filter's correction {} at IMU epoch {} (t = {:.2} s)",
                        c.id, c.epoch_imu_seq, nav.t
                    );
                }
                self.start(nav, (!initial).then_some(c.epoch_imu_seq));
            }
            None => {
                return Err(Bad::OutOfRange(
                    "correction epoch (not kept)",
                    c.epoch_imu_seq as f64,
                ));
            }
        }
        self.summary.corrections += 1;
        Ok(())
    }
}

/// Run the strapdown process until the mission ends, SHUTDOWN, or SIGINT/SIGTERM.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let ctx = Ctx::new("strapdown", &args.common, stop)?;
    let mut imu = ctx.subscriber::<m::ImuSample>()?;
    let mut corrections = ctx.subscriber::<m::FilterCorrection>()?;
    let mut mission = ctx.subscriber::<m::MissionControl>()?;
    let waiter = ctx.waiter(m::Wake::Strapdown)?;
    let mut st = State {
        sd: None,
        comp: Compensation::default(),
        timing: TimingOptions::default(),
        correction: None,
        correction_applied_ns: 0,
        kept: VecDeque::new(),
        pending: VecDeque::new(),
        started_after: None,
        summary: Summary::default(),
        nav: ctx.publisher::<m::NavigationState>()?,
        wake_aiding: ctx.waker(m::Wake::Aiding)?,
    };
    let deadline = Duration::from_secs_f64(args.imu_deadline_ms.max(1.0) / 1e3);
    let mut last_imu = Instant::now();
    let mut last_degraded = Instant::now();
    let mut end: Option<u64> = None;
    let mut mission_id = None;
    let mut last_seq: Option<u64> = None;
    while !ctx.stopping() {
        waiter.wait(deadline.min(Duration::from_millis(20)));
        st.nav.update_connections();
        while let Some(r) = mission.receive()? {
            let c = r.msg;
            if mission_id.is_some_and(|id| id != c.mission_id) {
                // Another simulator (a new mission, or one resuming this one): its END counts.
                end = None;
            }
            mission_id = Some(c.mission_id);
            match c.command {
                m::MISSION_END => end = Some(c.imu_published),
                m::MISSION_SHUTDOWN => return Ok(finish(st.summary, &imu)),
                _ => {}
            }
        }
        while let Some(r) = corrections.receive()? {
            if let Err(e) = st.apply(&r.msg) {
                st.summary.corrections_refused += 1;
                eprintln!("aidnav strapdown: correction {} refused: {e}", r.msg.id);
            }
        }
        while let Some(r) = imu.receive()? {
            let received_ns = monotonic_ns();
            last_imu = Instant::now();
            match convert::imu_sample(&r.msg) {
                Ok(raw) => {
                    last_seq = Some(r.msg.header.seq);
                    st.take_imu(r.msg.header.seq, raw, received_ns);
                }
                Err(e) => {
                    st.summary.imu_refused += 1;
                    eprintln!(
                        "aidnav strapdown: IMU sample {} refused: {e}",
                        r.msg.header.seq
                    );
                }
            }
        }
        if let Some(total) = end
            && (last_seq.is_some_and(|s| s + 1 >= total)
                || last_imu.elapsed() > Duration::from_secs(1))
        {
            break;
        }
        if end.is_none()
            && last_imu.elapsed() > deadline
            && last_degraded.elapsed() > deadline
            && let Some(sd) = &st.sd
            && let Some(k) = st.kept.back()
        {
            let s = *sd.state();
            let (seq, ns) = (k.seq, k.received_ns);
            let zero = ImuIncrement {
                dtheta_ib_b: Default::default(),
                dv_ib_b: Default::default(),
                dt: 0.0,
            };
            st.publish(seq, &s, &zero, ns, m::NAV_DEGRADED);
            st.summary.degraded += 1;
            last_degraded = Instant::now();
        }
    }
    Ok(finish(st.summary, &imu))
}

fn finish(mut s: Summary, imu: &aidnav_service_common::Sub<m::ImuSample>) -> Summary {
    s.imu_out_of_order = imu.stats.out_of_order;
    s.imu_lost = imu.stats.lost;
    eprintln!(
        "aidnav strapdown: {} samples integrated, {} refused, {} out of order, {} lost, {} from before the start state skipped; {} corrections ({} refused), {} epochs integrated again, {} deadline misses",
        s.integrated,
        s.imu_refused,
        s.imu_out_of_order,
        s.imu_lost,
        s.imu_before_start,
        s.corrections,
        s.corrections_refused,
        s.reintegrated,
        s.degraded
    );
    s
}
