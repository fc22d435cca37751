//! The aiding process: the Kalman filter of `aidnav estimate`, fed the raw IMU stream and the
//! aiding measurement streams exactly as `aidnav estimate` is fed a dataset's records.
//!
//! Order: every IMU sample carries the next sequence number of each measurement stream at the
//! time the source published it ([`aidnav_ipc::ImuSample::meas_next_seq`]). Before an IMU
//! sample is fed, the measurements published before it are fed (they may still be in flight
//! on their own streams: the sample waits for them, up to [`mission::ORDER_WAIT`]), so the
//! filter sees the source's record order whatever the streams' relative delays, and
//! `live-filter.csv` equals `aidnav estimate` on the same records by construction. A source
//! that does not order its streams (a sensor driver) is taken in arrival order; the estimator
//! handles late measurements itself.
//!
//! After an update the process publishes the corrected state of that epoch and the IMU error
//! estimates as a correction, which the strapdown process applies (going back to that epoch
//! when it is already past it). The strapdown's states are watched: states published well after
//! a correction was sent that still carry an older correction id, for
//! [`Args::resync_after_epochs`] epochs in a row, make the process send its current state
//! again (a resynchronisation, counted). Whether the mission runs is the strapdown's to say: a
//! strapdown waiting for its initial state ([`aidnav_ipc::NAV_WAITING`]) means a fresh mission
//! (the process publishes the initial state); one that integrates means this process restarted
//! mid-mission, and it takes over from the strapdown's latest state with inflated covariance.
//! Every consumed input is acknowledged on the overwriting `filter/ack` stream (what a
//! lock-step source waits for), and the filter status is published after every input.

use std::collections::VecDeque;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::dataset::records::{ImuSample, Measurement, Record};
use aidnav_core::filter::estimator::{
    Estimator, EstimatorOptions, Event, MeasurementVerdict, Verdict,
};
use aidnav_core::filter::models::Refusal;
use aidnav_core::filter::output::{Column, header, state_columns, write_state_row};
use aidnav_core::filter::{Filter, FilterConfig};
use aidnav_core::offline;
use aidnav_ipc as m;
use aidnav_service_common::convert::{self, Bad};
use aidnav_service_common::mission::{self, Ending, MissionEnd};
use aidnav_service_common::{
    Ctx, MissionArgs, PER_PASS, Pub, StartGate, Sub, Waker, monotonic_ns, seconds,
};
use anyhow::{Context, Result, bail};

/// Options of the aiding process.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Connection to the run, scenario, output directory.
    #[command(flatten)]
    pub mission: MissionArgs,
    /// After a restart mid-mission, the initial navigation sigmas are the configured ones
    /// times this factor.
    #[arg(long, default_value_t = 3.0)]
    pub restart_inflation: f64,
    /// Resynchronise after this many consecutive strapdown states that carry an older
    /// correction id than the last one sent (published more than 100 ms after it).
    #[arg(long, default_value_t = 50)]
    pub resync_after_epochs: u64,
    /// Give up when no strapdown process answers after this long; also the longest wait for
    /// a publisher of every stream the filter takes before taking the IMU stream (then it goes
    /// on without the missing ones; the IMU stream itself is waited for without a limit) [s].
    #[arg(long, default_value_t = 60.0)]
    pub startup_timeout_s: f64,
}

impl Args {
    /// Check every value (and load the scenario) without starting anything.
    pub fn check(&self) -> Result<offline::Setup> {
        let (_, setup) = self.mission.check()?;
        seconds("--startup-timeout-s", self.startup_timeout_s)?;
        if !(self.restart_inflation.is_finite() && (1.0..=1e3).contains(&self.restart_inflation)) {
            bail!(
                "--restart-inflation must be between 1 and 1000, got {}",
                self.restart_inflation
            );
        }
        if self.resync_after_epochs == 0 {
            bail!("--resync-after-epochs must be at least 1");
        }
        Ok(setup)
    }

    /// The options as command-line arguments.
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = self.mission.to_argv();
        v.extend([
            format!("--restart-inflation={}", self.restart_inflation),
            format!("--resync-after-epochs={}", self.resync_after_epochs),
            format!("--startup-timeout-s={}", self.startup_timeout_s),
        ]);
        v
    }
}

/// A strapdown state is evidence of a lost or refused correction only when it was published
/// this long after the correction was sent.
pub const RESYNC_GRACE: Duration = Duration::from_millis(100);

/// What the process did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    /// IMU samples fed to the filter.
    pub epochs: u64,
    /// IMU samples refused (bad values, not later than the state).
    pub imu_refused: u64,
    /// IMU samples refused by their sequence number.
    pub imu_out_of_order: u64,
    /// IMU samples missing (sequence gaps, and announced ones that never came).
    pub imu_lost: u64,
    /// IMU samples from before a restart's start epoch (the stream's history): skipped.
    pub imu_before_start: u64,
    /// Navigation states refused (bad values).
    pub nav_refused: u64,
    /// Degraded-state notices from the strapdown.
    pub degraded: u64,
    /// Measurements refused as malformed (bad values, unknown sensor or kind).
    pub meas_malformed: u64,
    /// Measurements refused as out of order (repeated or out-of-order sequence numbers,
    /// times not after the sensor's previous one, before the first IMU sample).
    pub meas_out_of_order: u64,
    /// Measurements the models could not use (range without transponder, heading at a pole).
    pub meas_unusable: u64,
    /// Measurements from before a restart's start (the streams' history): skipped.
    pub meas_before_start: u64,
    /// Measurements missing (sequence gaps, announced ones that never came).
    pub meas_lost: u64,
    /// Measurements used.
    pub used: u64,
    /// Measurements rejected by the gate (wild points: reported, not a failure).
    pub gated: u64,
    /// Corrections published.
    pub corrections: u64,
    /// Corrections sent again because the strapdown kept an older correction id.
    pub resyncs: u64,
    /// IMU samples fed before the measurements published before them had arrived (after
    /// [`mission::ORDER_WAIT`]).
    pub order_timeouts: u64,
    /// Corrections and status messages a full subscriber could not take.
    pub dropped: u64,
    /// Whether this process took over mid-mission.
    pub restarted: bool,
}

/// The filter's output file: the estimator's real-time rows, as `aidnav estimate` writes
/// `filter.csv`.
struct Output {
    csv: BufWriter<File>,
    columns: Vec<Column>,
    layout: aidnav_core::filter::StateLayout,
    rows: u64,
}

impl Output {
    fn rows(&mut self, events: &[Event]) -> Result<()> {
        for e in events {
            if let Event::Row(snap) = e {
                write_state_row(
                    &mut self.csv,
                    &self.layout,
                    &snap.nav,
                    &snap.est,
                    &snap.p,
                    snap.flags,
                    &self.columns,
                )?;
                self.rows += 1;
            }
        }
        Ok(())
    }
}

/// A measurement waiting to be fed: stream index (0 position, 1 scalar, 2 DVL), sequence
/// number, and the checked record.
struct Waiting {
    stream: usize,
    seq: u64,
    meas: Result<Measurement, Bad>,
}

/// An IMU sample waiting for the measurements published before it.
struct WaitingImu {
    seq: u64,
    sample: Result<ImuSample, Bad>,
    next_seq: [u64; 3],
    since: Instant,
}

/// Watches the strapdown's correction ids: a state published at time P should carry at least
/// the id of the last correction sent before P - [`RESYNC_GRACE`] (and never one this filter
/// did not send); `after` such stale states in a row call for a resynchronisation.
#[derive(Clone, Debug, Default)]
pub struct Resync {
    /// Recent corrections: (sent [ns], id), oldest first.
    sent: VecDeque<(u64, u64)>,
    /// Consecutive stale states.
    run: u64,
}

impl Resync {
    /// Correction `id` was sent at `now_ns`.
    pub fn sent(&mut self, now_ns: u64, id: u64) {
        self.sent.push_back((now_ns, id));
        while self.sent.len() > 256 {
            self.sent.pop_front();
        }
    }

    /// A strapdown state carrying `id`, published at `published_ns`: whether to
    /// resynchronise now.
    pub fn observe(&mut self, id: u64, published_ns: u64, after: u64) -> bool {
        let grace = RESYNC_GRACE.as_nanos() as u64;
        let latest = self.sent.back().map_or(0, |s| s.1);
        let due = self
            .sent
            .iter()
            .rev()
            .find(|(t, _)| t.saturating_add(grace) < published_ns)
            .map(|s| s.1);
        let stale = id > latest || due.is_some_and(|d| id < d);
        self.run = if stale { self.run + 1 } else { 0 };
        if self.run >= after {
            self.run = 0;
            return true;
        }
        false
    }
}

struct Live {
    est: Estimator,
    out: Output,
    correction_pub: Pub<m::FilterCorrection>,
    status_pub: Pub<m::FilterStatus>,
    innovation_pub: Pub<m::FilterInnovation>,
    ack_pub: Pub<m::FilterAck>,
    wake_strapdown: Waker,
    run_id: u64,
    next_id: u64,
    last_imu_seq: Option<u64>,
    nav_received_ns: u64,
    summary: Summary,
    flags: u64,
    ignored: Vec<bool>,
    /// Measurements older than this are skipped: a restarted filter receives the streams'
    /// history, which it must not apply again [s].
    not_before: f64,
    /// IMU samples up to this sequence number are covered by the state a restart took over.
    imu_after: Option<u64>,
    /// Measurement messages consumed (fed or refused), for the acknowledgement.
    consumed: u64,
    resync: Resync,
    waiting_resync: Option<Instant>,
    lost_seen: u64,
}

impl Live {
    fn last_id(&self) -> u64 {
        self.next_id - 1
    }

    fn correct(&mut self, kind: u64, epoch: u64) -> Result<()> {
        let f = self.est.filter();
        let (id, run_id, nav_received_ns) = (self.next_id, self.run_id, self.nav_received_ns);
        let nav = *f.nav();
        let comp = convert::compensation_fields(&f.compensation());
        self.correction_pub.send_with(|c| {
            c.header.t_ns = m::t_ns(nav.t);
            c.id = id;
            c.epoch_imu_seq = epoch;
            c.kind = kind;
            c.run_id = run_id;
            convert::write_nav_fields(&mut c.nav, &nav);
            c.compensation = comp;
            c.nav_received_ns = nav_received_ns;
        })?;
        self.resync.sent(monotonic_ns(), id);
        self.next_id += 1;
        self.summary.corrections += u64::from(kind == m::CORRECTION_UPDATE);
        self.wake_strapdown.wake();
        Ok(())
    }

    fn status(&mut self) -> Result<()> {
        let f = self.est.filter();
        let t = f.nav().t;
        let sigmas = f.nav_sigmas();
        let s = &self.summary;
        let status = m::FilterStatus {
            header: m::Header {
                seq: 0,
                t_ns: m::t_ns(t),
            },
            last_imu_seq: self.last_imu_seq.unwrap_or(u64::MAX),
            measurements_consumed: self.consumed,
            used: s.used,
            gated: s.gated,
            refused: s.meas_malformed + s.meas_out_of_order + s.meas_unusable,
            nav_refused: s.nav_refused,
            imu_refused: s.imu_refused + s.imu_out_of_order,
            lost: self.lost_seen,
            resyncs: s.resyncs,
            last_correction_id: self.last_id(),
            run_id: self.run_id,
            flags: self.flags,
            sigmas,
        };
        // The publisher numbers each message in its header.
        self.status_pub.send_with(|st| *st = status)?;
        self.ack_pub
            .send_with(|a| *a = m::FilterAck::from(&status))?;
        Ok(())
    }

    /// Count what happened; `true` when the state was corrected.
    fn events(&mut self, events: &[Event]) -> Result<bool> {
        let mut corrected = false;
        // The measurements applied again in a replay are not counted a second time.
        let again = aidnav_core::filter::estimator::reapplied(events);
        for (e, &again) in events.iter().zip(&again) {
            self.innovation(e, again)?;
            match e {
                Event::Measurement(_) if again => {}
                Event::Measurement(v) => match v.verdict {
                    Verdict::Update(outcome) if outcome.rejected => self.summary.gated += 1,
                    Verdict::Update(_) => {
                        self.summary.used += 1;
                        corrected = true;
                    }
                    Verdict::Refused(
                        Refusal::NotFinite
                        | Refusal::BadSigma
                        | Refusal::Absurd
                        | Refusal::UnknownSensor,
                    ) => self.summary.meas_malformed += 1,
                    Verdict::Refused(
                        Refusal::Duplicate
                        | Refusal::BeforeStart
                        | Refusal::TooLate
                        | Refusal::Future,
                    ) => self.summary.meas_out_of_order += 1,
                    Verdict::Refused(_) => self.summary.meas_unusable += 1,
                },
                // A late measurement replayed, or a gate recovery's re-run: the state changed.
                Event::Replayed { .. } | Event::Recovered { .. } => corrected = true,
                Event::Row(_) => {}
            }
        }
        Ok(corrected)
    }

    /// Publish a measurement's outcome (the live view's innovations); `again`: applied again
    /// in a replay for another, late measurement.
    fn innovation(&mut self, e: &Event, again: bool) -> Result<()> {
        let Event::Measurement(MeasurementVerdict { sensor, t, verdict }) = *e else {
            return Ok(());
        };
        let (outcome, dim, nis, refusal, inflation) = match verdict {
            Verdict::Update(outcome) => (
                if outcome.rejected {
                    m::INNOVATION_GATED
                } else {
                    m::INNOVATION_USED
                },
                outcome.dim as u64,
                outcome.nis,
                0,
                outcome.inflation.unwrap_or(0.0),
            ),
            Verdict::Refused(reason) => {
                (m::INNOVATION_REFUSED, 0, f64::NAN, reason as u64 + 1, 0.0)
            }
        };
        self.innovation_pub.send_with(|i| {
            i.header.t_ns = m::t_ns(t);
            i.t_s = t;
            i.sensor = u64::from(sensor);
            i.outcome = outcome;
            i.dim = dim;
            i.nis = nis;
            i.refusal = refusal;
            i.inflation = inflation;
            i.replayed = u64::from(again);
        })?;
        Ok(())
    }

    /// The one place where records reach the estimator (as in `aidnav estimate`'s loop):
    /// ignored sensors skipped, the events counted, a correction after an update, a row of
    /// `live-filter.csv` after an IMU sample when one is due.
    fn feed(&mut self, rec: &Record) -> Result<()> {
        if let Record::Measurement(mm) = rec
            && self
                .ignored
                .get(mm.sensor as usize)
                .copied()
                .unwrap_or(false)
        {
            return Ok(());
        }
        let events = self
            .est
            .feed(rec)
            .with_context(|| format!("estimating at t = {} s", rec.t()))?;
        if self.events(&events)? {
            let epoch = self.last_imu_seq.unwrap_or(m::EPOCH_INITIAL);
            self.correct(m::CORRECTION_UPDATE, epoch)?;
        }
        self.out.rows(&events)?;
        // The final stream (for the smoother and the innovation record) is not this
        // process's: the archiver's after-mission pass makes it.
        self.est.take_final().for_each(drop);
        Ok(())
    }

    fn measurement(&mut self, w: Waiting) -> Result<()> {
        let mm = match w.meas {
            Ok(mm) => mm,
            Err(e) => {
                self.summary.meas_malformed += 1;
                tracing::warn!("measurement {} refused: {e}", w.seq);
                return Ok(());
            }
        };
        let sensors = &self.est.filter().config().sensors;
        let Some(s) = sensors.get(mm.sensor as usize) else {
            self.summary.meas_malformed += 1;
            tracing::warn!("measurement of unknown sensor {} refused", mm.sensor);
            return Ok(());
        };
        if s.info.kind != mm.value.kind() {
            self.summary.meas_malformed += 1;
            tracing::warn!(
                "a {} measurement for sensor {} ({}) refused",
                mm.value.kind().name(),
                s.info.name,
                s.info.kind.name()
            );
            return Ok(());
        }
        if mm.t < self.not_before {
            self.summary.meas_before_start += 1;
            return Ok(());
        }
        self.feed(&Record::Measurement(mm))
    }

    fn imu(&mut self, w: WaitingImu) -> Result<()> {
        if self.imu_after.is_some_and(|a| w.seq <= a) {
            self.summary.imu_before_start += 1;
            return Ok(());
        }
        let s = match w.sample {
            Ok(s) => s,
            Err(e) => {
                self.summary.imu_refused += 1;
                tracing::warn!("IMU sample {} refused: {e}", w.seq);
                return Ok(());
            }
        };
        let before = self.est.imu_stats().refused();
        self.last_imu_seq = Some(w.seq);
        self.feed(&Record::Imu(s))?;
        if self.est.imu_stats().refused() > before {
            self.summary.imu_refused += 1;
        } else {
            self.summary.epochs += 1;
        }
        Ok(())
    }
}

/// The inputs waiting to be fed in the source's order.
#[derive(Default)]
struct Queue {
    imu: VecDeque<WaitingImu>,
    meas: Vec<Waiting>,
    /// Per measurement stream: the next sequence number after the highest received.
    received: [u64; 3],
    /// The latest IMU sample came from a source that does not order its streams: its
    /// measurements are fed as they arrive.
    unordered: bool,
}

impl Queue {
    /// Whether every measurement published before an IMU sample with `next_seq` is here.
    fn covered(&self, next_seq: &[u64; 3]) -> bool {
        (0..3).all(|k| next_seq[k] == m::ORDER_UNKNOWN || self.received[k] >= next_seq[k])
    }

    /// Feed what can be fed: for each IMU sample in turn, the measurements published before it
    /// (by time, then sensor), then the sample; measurements of an unordered source at once.
    /// `all` (the end): everything left.
    fn feed(&mut self, live: &mut Live, all: bool) -> Result<u64> {
        let mut fed = 0;
        while let Some(head) = self.imu.front() {
            let ordered = head.next_seq.iter().all(|&s| s != m::ORDER_UNKNOWN);
            if ordered && !self.covered(&head.next_seq) {
                if !all && head.since.elapsed() < mission::ORDER_WAIT {
                    break;
                }
                live.summary.order_timeouts += 1;
                tracing::warn!(
                    "IMU sample {} fed before the measurements published before it arrived",
                    head.seq
                );
            }
            let head = self.imu.pop_front().unwrap();
            let next = head.next_seq;
            let (mut due, keep): (Vec<Waiting>, Vec<Waiting>) = std::mem::take(&mut self.meas)
                .into_iter()
                .partition(|w| !ordered || w.seq < next[w.stream]);
            self.meas = keep;
            fed += feed_measurements(live, &mut due)?;
            live.imu(head)?;
            fed += 1;
        }
        if all || (self.unordered && self.imu.is_empty()) {
            let mut rest = std::mem::take(&mut self.meas);
            fed += feed_measurements(live, &mut rest)?;
        }
        Ok(fed)
    }
}

fn feed_measurements(live: &mut Live, due: &mut Vec<Waiting>) -> Result<u64> {
    let key = |w: &Waiting| match &w.meas {
        Ok(mm) => (mm.t, mm.sensor),
        Err(_) => (f64::NEG_INFINITY, 0),
    };
    due.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0).then(ka.1.cmp(&kb.1))
    });
    let n = due.len() as u64;
    for w in due.drain(..) {
        live.measurement(w)?;
    }
    Ok(n)
}

fn receive_measurements<T: m::Stream>(
    sub: &mut Sub<T>,
    stream: usize,
    q: &mut Queue,
    live: &mut Live,
    conv: impl Fn(&T) -> Result<Measurement, Bad>,
) -> Result<u64> {
    let mut n = 0;
    loop {
        let before = sub.stats.out_of_order;
        let next = sub.receive()?;
        let refused = sub.stats.out_of_order - before;
        live.summary.meas_out_of_order += refused;
        live.consumed += refused;
        let Some(r) = next else { break };
        let seq = r.header().seq;
        q.received[stream] = q.received[stream].max(seq + 1);
        q.meas.push(Waiting {
            stream,
            seq,
            meas: conv(&r),
        });
        live.consumed += 1;
        n += 1;
    }
    Ok(n)
}

/// How the process starts: fresh (the strapdown waits for its initial state) or taking over
/// from the state of a strapdown that integrates.
fn decide_start(
    ctx: &Ctx,
    nav_sub: &mut Sub<m::NavigationState>,
    timeout: Duration,
) -> Result<Option<m::NavigationState>> {
    aidnav_service_common::strapdown_answer(ctx, nav_sub, timeout, |n| {
        if n.flags & m::NAV_WAITING != 0 {
            Some(None)
        } else if n.flags & m::NAV_DEGRADED == 0 || convert::nav_state(&n.nav).is_ok() {
            Some(Some(*n))
        } else {
            None
        }
    })
}

/// Run the aiding process until the mission ends, SHUTDOWN, or SIGINT/SIGTERM.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let setup = args.check()?;
    let ctx = Ctx::new("aiding", &args.mission.common, stop)?;
    ctx.realtime();
    // The publishers first: the strapdown and the archive wait for them before they count as
    // IMU readers.
    let correction_pub = ctx.publisher::<m::FilterCorrection>()?;
    let status_pub = ctx.publisher::<m::FilterStatus>()?;
    let innovation_pub = ctx.publisher::<m::FilterInnovation>()?;
    let ack_pub = ctx.publisher::<m::FilterAck>()?;
    let mut nav_sub = ctx.subscriber::<m::NavigationState>()?;
    let mut aiding = ctx.aiding_subscribers()?;
    let mut mission_sub = ctx.subscriber::<m::MissionControl>()?;
    // The IMU subscriber last, in the loop below (which reads the strapdown's states and the
    // measurements all along) once the IMU stream has its publisher and every other stream
    // the filter takes has one too (see `StartGate`): the simulator counts IMU readers before
    // it starts, and waits for the filter's READY, which comes first.
    let imu_probe = ctx.probe::<m::ImuSample>()?;
    let mut start_gate = StartGate::new(Some(Duration::from_secs_f64(args.startup_timeout_s)));
    let mut imu_sub: Option<Sub<m::ImuSample>> = None;
    // Joining a running mission (a restart), every publisher is there: the subscriber now,
    // before the strapdown's state is taken, so that the samples after that state are kept.
    {
        let [pos, scalar, dvl] = aiding.all();
        if start_gate.open(&[&imu_probe], &[&nav_sub, pos, scalar, dvl, &mission_sub])? {
            imu_sub = Some(ctx.subscriber::<m::ImuSample>()?);
        }
    }
    let wake_strapdown = ctx.waker(m::Wake::Strapdown)?;
    let wake_sim = ctx.waker(m::Wake::Simulator)?;
    let mut waiter = ctx.waiter(m::Wake::Aiding)?;
    let run_id = monotonic_ns() ^ (u64::from(std::process::id()) << 40);

    let restart = decide_start(
        &ctx,
        &mut nav_sub,
        Duration::from_secs_f64(args.startup_timeout_s),
    )?;
    let cfg = setup.settings.filter.clone();
    let gate = cfg.gate_probability.is_some();
    let filter = match restart.map(|n| (convert::nav_state(&n.nav), n)) {
        Some((Ok(nav), n)) => {
            let mut c: FilterConfig = cfg.clone();
            let k = args.restart_inflation;
            c.initial.horizontal_m *= k;
            c.initial.vertical_m *= k;
            c.initial.velocity_mps *= k;
            c.initial.level_rad *= k;
            c.initial.heading_rad *= k;
            let mut f = Filter::new(nav, c);
            if let Ok(comp) = convert::compensation(&n.compensation) {
                f.seed_compensation(&comp);
            }
            f
        }
        Some((Err(e), n)) => bail!(
            "the strapdown's latest state (IMU epoch {}) is not a valid state to take over from: {e}",
            n.imu_seq
        ),
        None => Filter::new(offline::initial_state(&setup), cfg.clone()),
    };
    fs::create_dir_all(&args.mission.output)
        .with_context(|| format!("creating {}", args.mission.output.display()))?;
    let csv_tmp = args.mission.output.join("live-filter.csv.partial");
    let mut csv = BufWriter::new(
        File::create(&csv_tmp).with_context(|| format!("creating {}", csv_tmp.display()))?,
    );
    let columns = state_columns(&filter);
    writeln!(csv, "{}", header(&columns))?;
    let layout = filter.layout().clone();
    let mut live = Live {
        est: Estimator::with_options(
            filter,
            EstimatorOptions {
                gate,
                output_rate_hz: setup.settings.output_rate_hz,
                smoother_outputs: false,
                start_exclusive: setup.settings.start_s.is_some() && restart.is_none(),
            },
        )
        .with_rest(setup.settings.rest.as_ref().and_then(|r| r.resolved)),
        out: Output {
            csv,
            columns,
            layout,
            rows: 0,
        },
        correction_pub,
        status_pub,
        innovation_pub,
        ack_pub,
        wake_strapdown,
        run_id,
        next_id: restart.map_or(0, |n| n.correction_id + 1),
        last_imu_seq: restart.map(|n| n.imu_seq),
        nav_received_ns: 0,
        summary: Summary {
            restarted: restart.is_some(),
            ..Default::default()
        },
        flags: m::STATUS_READY
            | if restart.is_some() {
                m::STATUS_RESTARTED
            } else {
                0
            },
        ignored: setup.settings.ignored.clone(),
        not_before: restart.map_or(f64::NEG_INFINITY, |n| n.nav.t_s),
        imu_after: restart.map(|n| n.imu_seq),
        consumed: 0,
        resync: Resync::default(),
        waiting_resync: None,
        lost_seen: 0,
    };
    match restart {
        Some(n) => {
            tracing::info!(
                "restarted at IMU epoch {} (t = {:.2} s) with {}x the initial sigmas",
                n.imu_seq,
                n.nav.t_s,
                args.restart_inflation
            );
            live.correct(m::CORRECTION_RESTART, n.imu_seq)?;
        }
        None => {
            live.correct(m::CORRECTION_INITIAL, m::EPOCH_INITIAL)?;
        }
    }
    live.status()?;
    wake_sim.wake();
    let mut end = MissionEnd::new();
    let mut q = Queue::default();
    let mut last_status = Instant::now();
    let mut imu_next = 0u64;
    let mut ending = None;
    let mut cadence = aidnav_service_common::Cadence::default();
    let mut more = false;
    while !ctx.stopping() {
        if !more {
            waiter.wait(mission::IDLE_WAIT);
        }
        more = false;
        live.correction_pub.update_connections();
        live.status_pub.update_connections();
        live.innovation_pub.update_connections();
        while let Some(r) = mission_sub.receive()? {
            end.take(&r);
        }
        let mut any = 0;
        // The strapdown's states: correction ids, takeover notices. Drained first, and between
        // inputs, so that the strapdown never waits for room while the filter sends to it.
        watch_nav(&mut nav_sub, &mut live, args.resync_after_epochs)?;
        if imu_sub.is_none() {
            let [pos, scalar, dvl] = aiding.all();
            if start_gate.open(&[&imu_probe], &[&nav_sub, pos, scalar, dvl, &mission_sub])? {
                imu_sub = Some(ctx.subscriber::<m::ImuSample>()?);
            }
        }
        while let Some(imu_sub) = imu_sub.as_mut() {
            if any >= PER_PASS as u64 {
                // The measurements in turn.
                more = true;
                break;
            }
            let before = imu_sub.stats.out_of_order;
            let Some(r) = imu_sub.receive()? else {
                live.summary.imu_out_of_order += imu_sub.stats.out_of_order - before;
                break;
            };
            live.summary.imu_out_of_order += imu_sub.stats.out_of_order - before;
            let seq = r.header.seq;
            imu_next = imu_next.max(seq + 1);
            q.unordered = r.meas_next_seq.contains(&m::ORDER_UNKNOWN);
            cadence.arrived(Instant::now());
            q.imu.push_back(WaitingImu {
                seq,
                sample: convert::imu_sample(&r),
                next_seq: r.meas_next_seq,
                since: Instant::now(),
            });
            any += 1;
        }
        any += receive_measurements(&mut aiding.pos, 0, &mut q, &mut live, convert::position)?;
        any += receive_measurements(&mut aiding.scalar, 1, &mut q, &mut live, convert::scalar)?;
        any += receive_measurements(&mut aiding.dvl, 2, &mut q, &mut live, convert::vector)?;
        live.lost_seen = imu_lost(&imu_sub) + aiding.lost();
        if any > 0 {
            end.input();
            live.nav_received_ns = monotonic_ns();
        }
        waiter.expect(cadence.next());
        let fed = q.feed(&mut live, false)?;
        watch_nav(&mut nav_sub, &mut live, args.resync_after_epochs)?;
        if any > 0 || fed > 0 {
            live.status()?;
            wake_sim.wake();
            last_status = Instant::now();
        } else if last_status.elapsed() > mission::HEARTBEAT {
            // A heartbeat: the status (READY) reaches a source that subscribed after it was
            // sent, and shows the filter is alive.
            live.status()?;
            wake_sim.wake();
            last_status = Instant::now();
        }
        let meas_next = q.received.iter().sum::<u64>();
        if let Some(e) = end.ending(imu_next, Some(meas_next))
            && q.imu.is_empty()
        {
            ending = Some(e);
            break;
        }
    }
    // What is left (measurements after the last IMU sample) goes to the estimator as
    // `aidnav estimate` gives it the records after the last IMU record.
    q.feed(&mut live, true)?;
    // The standstill detector's last ZARU, if any, is applied at the end: counted and its
    // innovations published before the final status, no correction sent (the mission is over).
    let last = live.est.finish()?;
    live.events(&last)?;
    // Done: every correction is sent; the strapdown and the archiver wait for this.
    live.flags |= m::STATUS_FINISHED;
    live.status()?;
    live.wake_strapdown.wake();
    wake_sim.wake();
    live.summary.dropped =
        live.correction_pub.dropped() + live.status_pub.dropped() + live.innovation_pub.dropped();
    live.out.rows(&last)?;
    live.est.take_final().for_each(drop);
    let Live {
        est,
        mut out,
        mut summary,
        ..
    } = live;
    summary.imu_lost = imu_lost(&imu_sub);
    summary.meas_lost = aiding.lost();
    if let Some((imu_missing, measurements_missing)) = ending.as_ref().and_then(Ending::missing) {
        summary.imu_lost += imu_missing;
        summary.meas_lost += measurements_missing;
    }
    out.csv.flush()?;
    let rows = out.rows;
    drop(out);
    fs::rename(&csv_tmp, args.mission.output.join("live-filter.csv"))?;
    let text = offline::summary_text("live streams", &setup, &est, rows, None);
    fs::write(args.mission.output.join("live-summary.txt"), &text)?;
    if ctx.stopping() {
        tracing::info!("stopped by a signal");
    }
    let s = summary;
    tracing::info!(
        "summary: {} epochs ({} IMU refused, {} out of order, {} lost, {} before the start), {} navigation states refused, {} measurements used, {} gated, {} malformed, {} out of order, {} unusable, {} lost; {} corrections, {} resynchronisations, {} order timeouts, {} dropped",
        s.epochs,
        s.imu_refused,
        s.imu_out_of_order,
        s.imu_lost,
        s.imu_before_start,
        s.nav_refused,
        s.used,
        s.gated,
        s.meas_malformed,
        s.meas_out_of_order,
        s.meas_unusable,
        s.meas_lost,
        s.corrections,
        s.resyncs,
        s.order_timeouts,
        s.dropped
    );
    Ok(s)
}

/// IMU samples lost so far (none before the subscriber exists).
fn imu_lost(sub: &Option<Sub<m::ImuSample>>) -> u64 {
    sub.as_ref().map_or(0, |s| s.stats.lost)
}

fn watch_nav(sub: &mut Sub<m::NavigationState>, live: &mut Live, after: u64) -> Result<()> {
    while let Some(r) = sub.receive()? {
        if r.flags & m::NAV_DEGRADED != 0 {
            live.summary.degraded += 1;
            continue;
        }
        if r.flags & m::NAV_WAITING != 0 {
            // A strapdown (re)started and waits for a state while this filter runs: send it
            // the current one (at most once per grace period).
            drop(r);
            if live.summary.epochs > 0
                && live
                    .waiting_resync
                    .is_none_or(|t| t.elapsed() > RESYNC_GRACE * 5)
            {
                live.waiting_resync = Some(Instant::now());
                resync(live)?;
            }
            continue;
        }
        if let Err(e) = convert::nav_state(&r.nav) {
            live.summary.nav_refused += 1;
            tracing::warn!("navigation state {} refused: {e}", r.imu_seq);
            continue;
        }
        let (id, published) = (r.correction_id, r.published_ns);
        drop(r);
        if live.last_imu_seq.is_some() && live.resync.observe(id, published, after) {
            // Past whatever id the strapdown holds, so that it takes this one.
            live.next_id = live.next_id.max(id.saturating_add(1));
            resync(live)?;
        }
    }
    Ok(())
}

fn resync(live: &mut Live) -> Result<()> {
    let epoch = live.last_imu_seq.unwrap_or(m::EPOCH_INITIAL);
    if epoch == m::EPOCH_INITIAL {
        return Ok(());
    }
    tracing::warn!(
        "the strapdown's states keep an older correction id: sending the current state again (correction {}, IMU epoch {epoch})",
        live.next_id
    );
    live.correct(m::CORRECTION_RESYNC, epoch)?;
    live.summary.resyncs += 1;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stale_ids_trigger_a_resync_only_after_the_grace_and_the_count() {
        let ms = 1_000_000u64;
        let mut r = Resync::default();
        r.sent(1000 * ms, 4);
        r.sent(1050 * ms, 5);
        // Within the grace of correction 5, id 4 is current enough; 3 is not once 4 is due.
        for k in 0..10 {
            assert!(!r.observe(4, 1100 * ms + k * ms, 3));
        }
        assert!(!r.observe(3, 1120 * ms, 3));
        assert!(!r.observe(3, 1121 * ms, 3));
        assert!(r.observe(3, 1122 * ms, 3), "three stale states in a row");
        // After 5's grace, 4 is stale too; a current state breaks the run.
        assert!(!r.observe(4, 1200 * ms, 3));
        assert!(!r.observe(5, 1201 * ms, 3));
        assert!(!r.observe(4, 1202 * ms, 3));
        assert!(!r.observe(4, 1203 * ms, 3));
        assert!(r.observe(4, 1204 * ms, 3));
        // An id this filter never sent is stale at once, grace or not.
        assert!(!r.observe(900, 1051 * ms, 2));
        assert!(r.observe(900, 1052 * ms, 2));
        // Corrections sent faster than they come back do not look stale: each state carries
        // one that was due.
        let mut f = Resync::default();
        for k in 0..100u64 {
            f.sent(k * 50 * ms, k);
            if k >= 3 {
                assert!(!f.observe(k - 2, k * 50 * ms, 1), "k = {k}");
            }
        }
    }
}
