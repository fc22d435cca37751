//! The simulator process: the scenario's IMU, aiding and truth streams, published as the
//! simulation produces them, in one of three modes: paced by the wall clock (real time),
//! paced N times faster, or in lock-step (after every IMU sample and measurement it waits until
//! the filter acknowledges it, so that a live run is deterministic and equals the offline
//! estimator on the same data).
//!
//! Every message is written in place into its loaned shared-memory sample. Each IMU sample
//! carries its send time and the next sequence number of each measurement stream, which lets
//! the filter take the records in the simulator's order. With `--back-pressure` (what
//! `aidnav live` gives in fast and lock-step modes) no subscriber ever loses a sample: a full
//! one makes the simulator wait, so a `--speed` beyond what the machine carries slows the run
//! down to what it can.
//!
//! A simulator started while the strapdown already integrates a mission on the run (after a
//! `kill -9` of its predecessor) resumes that mission: it regenerates the same scenario from
//! the start without sending, numbering every stream as the first one did, and publishes from
//! the IMU sample after the last one the strapdown integrated, paced on from there. No
//! MISSION_START is sent again. Whether a mission runs is the strapdown's state (a waiting
//! strapdown, or one that integrates), not a timer.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::dataset::records::Record;
use aidnav_core::offline;
use aidnav_core::sim::run::{SimError, simulate};
use aidnav_core::sim::scenario::MAX_EPOCHS;
use aidnav_ipc as m;
use aidnav_service_common::convert::{self, MeasMsg};
use aidnav_service_common::mission;
use aidnav_service_common::{CommonArgs, Ctx, Pub, Sub, Waiter, Waker, monotonic_ns, seconds};
use anyhow::{Result, anyhow, bail};

/// How the simulator paces its output.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Wall-clock pacing at the scenario's rates.
    RealTime,
    /// Wall-clock pacing `--speed` times faster.
    Fast,
    /// Wait until the pipeline has consumed each sample (deterministic).
    LockStep,
}

impl Mode {
    /// The option's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Mode::RealTime => "real-time",
            Mode::Fast => "fast",
            Mode::LockStep => "lock-step",
        }
    }
}

/// Highest `--speed` of `--mode fast` (a 100 Hz IMU at 100 kHz of wall clock; beyond what one
/// core carries, so back-pressure sets the real pace long before).
pub const MAX_SPEED: f64 = 1000.0;

/// The IMU readers of the live pipeline: the strapdown, the aiding filter and the smoother's
/// archive. `aidnav live` starts the simulator with `--wait-subscribers` this many; each of
/// the three creates its IMU subscriber last, once the streams it takes have their publishers
/// and it is connected to them (`aidnav_service_common::StartGate`), so the count means
/// every port of the pipeline exists and is connected (a subscriber not yet connected loses
/// what does not fit its buffer, and a stream with a short history what came before it).
pub const PIPELINE_IMU_READERS: usize = 3;

/// Options of the simulator process.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Connection to the run.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Scenario file or ready-made name.
    #[arg(long)]
    pub scenario: String,
    /// Pacing.
    #[arg(long, value_enum, default_value_t = Mode::RealTime)]
    pub mode: Mode,
    /// Speed-up factor of `--mode fast` (at most 1000).
    #[arg(long, default_value_t = 10.0)]
    pub speed: f64,
    /// Override the scenario's mission length [s].
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Start only when this many subscribers listen to the IMU stream.
    #[arg(long, default_value_t = 1)]
    pub wait_subscribers: usize,
    /// Give up when the pipeline is not ready after this long [s].
    #[arg(long, default_value_t = 60.0)]
    pub startup_timeout_s: f64,
    /// Lock-step: give up when the filter has not acknowledged anything for this long [s]
    /// (a filter process that died).
    #[arg(long, default_value_t = 10.0)]
    pub ack_timeout_s: f64,
}

/// A mission length checked as `aidnav simulate` checks it: positive, finite, and not more
/// epochs than [`MAX_EPOCHS`] at the scenario's rates.
pub fn set_duration(loaded: &mut offline::Loaded, d: f64) -> Result<()> {
    if !(d.is_finite() && d > 0.0) {
        bail!("--duration-s must be a positive number of seconds, got {d}");
    }
    let epochs = d * loaded.scenario.imu_rate_hz
        + loaded
            .scenario
            .sensors
            .iter()
            .map(|s| s.timing.count(d))
            .sum::<f64>();
    if epochs > MAX_EPOCHS {
        bail!("--duration-s {d} asks for {epochs:.3e} epochs, more than {MAX_EPOCHS:e}");
    }
    // Segments beyond the new end are not reached; after the last one the inputs are zero.
    loaded.scenario.trajectory.duration = d;
    Ok(())
}

impl Args {
    /// Check every value (and load the scenario) without starting anything.
    pub fn check(&self) -> Result<offline::Loaded> {
        self.common.check()?;
        let mut loaded = offline::load(&self.scenario)?;
        if let Some(d) = self.duration_s {
            set_duration(&mut loaded, d)?;
        }
        if self.mode == Mode::Fast
            && !(self.speed.is_finite() && self.speed > 0.0 && self.speed <= MAX_SPEED)
        {
            bail!(
                "--speed must be a positive factor up to {MAX_SPEED}, got {}",
                self.speed
            );
        }
        seconds("--startup-timeout-s", self.startup_timeout_s)?;
        seconds("--ack-timeout-s", self.ack_timeout_s)?;
        Ok(loaded)
    }

    /// The options as command-line arguments.
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = self.common.to_argv();
        v.extend([
            format!("--scenario={}", self.scenario),
            format!("--mode={}", self.mode.name()),
            format!("--speed={}", self.speed),
            format!("--wait-subscribers={}", self.wait_subscribers),
            format!("--startup-timeout-s={}", self.startup_timeout_s),
            format!("--ack-timeout-s={}", self.ack_timeout_s),
        ]);
        if let Some(d) = self.duration_s {
            v.push(format!("--duration-s={d}"));
        }
        v
    }
}

/// What the process published.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    /// IMU samples numbered (published, or skipped when resuming).
    pub imu: u64,
    /// Measurements numbered.
    pub measurements: u64,
    /// Truth records numbered.
    pub truth: u64,
    /// When resuming: the last IMU sequence number the strapdown had integrated.
    pub resumed_after: Option<u64>,
    /// Records regenerated but not sent again when resuming.
    pub skipped: u64,
    /// Largest lateness of a paced sample behind its deadline [s] (the source's own pacing
    /// jitter, or back-pressure holding it).
    pub max_late_s: f64,
    /// Messages a full subscriber could not take (without back-pressure) or gave up on.
    pub dropped: u64,
    /// Wall-clock length of the streaming [s].
    pub wall_s: f64,
}

#[derive(Debug)]
struct Stop(String);
impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for Stop {}

struct Out {
    imu: Pub<m::ImuSample>,
    pos: Pub<m::PositionFix>,
    scalar: Pub<m::ScalarMeasurement>,
    dvl: Pub<m::VectorMeasurement>,
    truth: Pub<m::Truth>,
    mission: Pub<m::MissionControl>,
    wake_strapdown: Waker,
    wake_aiding: Waker,
    wake_smoother: Waker,
    ack: Sub<m::FilterAck>,
    latest: Option<m::FilterAck>,
    last_ack: Instant,
    waiter: Waiter,
}

impl Out {
    fn poll_ack(&mut self) -> Result<()> {
        while let Some(r) = self.ack.receive()? {
            self.latest = Some(*r);
            self.last_ack = Instant::now();
        }
        Ok(())
    }

    fn update_connections(&self) {
        self.imu.update_connections();
        self.pos.update_connections();
        self.scalar.update_connections();
        self.dvl.update_connections();
        self.truth.update_connections();
        self.mission.update_connections();
    }

    fn dropped(&self) -> u64 {
        self.imu.dropped()
            + self.pos.dropped()
            + self.scalar.dropped()
            + self.dvl.dropped()
            + self.truth.dropped()
            + self.mission.dropped()
    }

    /// Wait until the filter has taken IMU sample `imu` (if any) and `meas` measurements.
    fn wait_ack(
        &mut self,
        ctx: &Ctx,
        imu: Option<u64>,
        meas: u64,
        run: &mut Option<u64>,
        ack_timeout: Duration,
    ) -> Result<()> {
        let mut since = Instant::now();
        loop {
            self.poll_ack()?;
            if let Some(s) = &self.latest {
                let first_run = *run.get_or_insert(s.run_id) == s.run_id;
                let imu_ok = imu.is_none_or(|i| s.last_imu_seq != u64::MAX && s.last_imu_seq >= i);
                // A restarted filter counts measurements anew; then only the IMU is waited for.
                if imu_ok && (!first_run || s.measurements_consumed >= meas) {
                    return Ok(());
                }
            }
            if ctx.stopping() {
                bail!("stopped by a signal");
            }
            if self.last_ack.elapsed() > ack_timeout {
                bail!(
                    "lock-step: the filter has acknowledged nothing for {} s (--ack-timeout-s): is the aiding process running?",
                    ack_timeout.as_secs_f64()
                );
            }
            if since.elapsed() > mission::LOCK_STEP_NOTICE {
                tracing::warn!(
                    "lock-step: waiting for the pipeline (IMU {imu:?}, measurement {meas})"
                );
                since = Instant::now();
            }
            self.update_connections();
            self.waiter.wait(Duration::from_millis(5));
        }
    }
}

/// Sleep until `deadline`: coarse sleep to 300 us before it, then spin (a 100 Hz stream paced
/// by plain sleeps overshoots by 0.1-3 ms on this kind of machine).
fn sleep_until(deadline: Instant) -> f64 {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return (now - deadline).as_secs_f64();
        }
        let left = deadline - now;
        if left > Duration::from_micros(300) {
            std::thread::sleep(left - Duration::from_micros(300));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Whether the strapdown integrates a running mission: `Some(last integrated IMU sequence
/// number)`, or `None` when it waits for its initial state (a fresh mission).
fn strapdown_state(
    ctx: &Ctx,
    nav: &mut Sub<m::NavigationState>,
    timeout: Duration,
) -> Result<Option<u64>> {
    aidnav_service_common::strapdown_answer(ctx, nav, timeout, |n| {
        if n.flags & m::NAV_WAITING != 0 {
            Some(None)
        } else {
            Some(Some(n.imu_seq))
        }
    })
}

/// Run the simulator process: wait for the pipeline, stream the mission, end it.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let loaded = args.check()?;
    let speed = match args.mode {
        Mode::RealTime => 1.0,
        Mode::Fast => args.speed,
        Mode::LockStep => f64::INFINITY,
    };
    let startup = Duration::from_secs_f64(args.startup_timeout_s);
    let ack_timeout = Duration::from_secs_f64(args.ack_timeout_s);
    let ctx = Ctx::new("simulator", &args.common, stop)?;
    ctx.realtime();
    // The IMU publisher after the others (fields are made in the order written): once the
    // IMU stream has its publisher, so have the simulator's other streams (a process whose
    // start timeout has passed creates its IMU subscriber as soon as the IMU publisher
    // appears, see `StartGate`).
    let mut out = Out {
        pos: ctx.publisher()?,
        scalar: ctx.publisher()?,
        dvl: ctx.publisher()?,
        truth: ctx.publisher()?,
        mission: ctx.publisher()?,
        imu: ctx.publisher()?,
        wake_strapdown: ctx.waker(m::Wake::Strapdown)?,
        wake_aiding: ctx.waker(m::Wake::Aiding)?,
        wake_smoother: ctx.waker(m::Wake::Smoother)?,
        ack: ctx.subscriber()?,
        latest: None,
        last_ack: Instant::now(),
        waiter: ctx.waiter(m::Wake::Simulator)?,
    };
    // Ready: the filter has published its initial state and the IMU stream has its readers.
    let t0 = Instant::now();
    loop {
        out.poll_ack()?;
        let ready = out.latest.is_some_and(|s| s.flags & m::STATUS_READY != 0);
        if ready && out.imu.subscribers() >= args.wait_subscribers {
            break;
        }
        if ctx.stopping() {
            bail!("stopped by a signal before the start");
        }
        if t0.elapsed() > startup {
            bail!(
                "the pipeline was not ready after {} s (filter ready: {ready}, IMU subscribers: {} of {})",
                args.startup_timeout_s,
                out.imu.subscribers(),
                args.wait_subscribers
            );
        }
        out.waiter.wait(Duration::from_millis(10));
    }
    // A strapdown that integrates means a running mission: resume it. The subscriber is
    // dropped once the question is answered (a lossless stream must not wait for a reader that
    // no longer reads).
    let integrated = {
        let mut nav = ctx.subscriber::<m::NavigationState>()?;
        strapdown_state(&ctx, &mut nav, startup)?
    };
    let mission_id = monotonic_ns();
    let rate = loaded.scenario.imu_rate_hz;
    let control = |msg: &mut m::MissionControl, command, imu, meas| {
        msg.command = command;
        msg.mission_id = mission_id;
        msg.imu_published = imu;
        msg.measurements_published = meas;
        msg.imu_rate_hz = rate;
    };
    let mut sum = Summary {
        resumed_after: integrated,
        ..Summary::default()
    };
    match integrated {
        None => {
            out.mission
                .send_with(|c| control(c, m::MISSION_START, 0, 0))?;
        }
        Some(k) => tracing::info!(
            "the strapdown has integrated IMU sample {k}: resuming the running mission after it"
        ),
    }
    // Pacing: the wall clock runs from `start` at mission time `t_start`.
    let mut start = Instant::now();
    let mut t_start = 0.0;
    let mut resuming = integrated.is_some();
    let lock_step = args.mode == Mode::LockStep;
    let mut run_id = None;
    let result = simulate::<Stop>(
        &loaded.scenario,
        |rec| {
            fn go<T>(r: Result<T>) -> Result<T, Stop> {
                r.map_err(|e| Stop(format!("{e:#}")))
            }
            if resuming {
                match &rec {
                    Record::Imu(s) => {
                        if Some(sum.imu) == integrated {
                            resuming = false;
                            start = Instant::now();
                            t_start = s.t;
                            tracing::info!(
                                "resumed at t = {:.3} s ({} records not sent again)",
                                s.t,
                                sum.skipped + 1
                            );
                        }
                        out.imu.skip();
                        sum.imu += 1;
                    }
                    Record::Measurement(meas) => {
                        match convert::meas_msg(meas) {
                            MeasMsg::Position(_) => out.pos.skip(),
                            MeasMsg::Scalar(_) => out.scalar.skip(),
                            MeasMsg::Vector(_) => out.dvl.skip(),
                        }
                        sum.measurements += 1;
                    }
                    Record::Truth(_) => {
                        out.truth.skip();
                        sum.truth += 1;
                    }
                }
                sum.skipped += 1;
                return if ctx.stopping() {
                    Err(Stop("stopped by a signal".into()))
                } else {
                    Ok(())
                };
            }
            match &rec {
                Record::Imu(s) => {
                    if speed.is_finite() {
                        let late =
                            sleep_until(start + Duration::from_secs_f64((s.t - t_start) / speed));
                        sum.max_late_s = sum.max_late_s.max(late);
                    }
                    let next = [
                        out.pos.next_seq(),
                        out.scalar.next_seq(),
                        out.dvl.next_seq(),
                    ];
                    let seq = go(out.imu.send_with(|msg| {
                        convert::write_imu(msg, s);
                        msg.meas_next_seq = next;
                        msg.sent_ns = monotonic_ns();
                    }))?;
                    out.wake_strapdown.wake();
                    out.wake_aiding.wake();
                    sum.imu += 1;
                    if seq % 64 == 0 {
                        out.update_connections();
                        out.wake_smoother.wake();
                    }
                    if lock_step {
                        go(out.wait_ack(
                            &ctx,
                            Some(seq),
                            sum.measurements,
                            &mut run_id,
                            ack_timeout,
                        ))?;
                    } else {
                        go(out.poll_ack())?;
                        if ctx.stopping() {
                            return Err(Stop("stopped by a signal".into()));
                        }
                    }
                }
                Record::Measurement(meas) => {
                    go(match convert::meas_msg(meas) {
                        MeasMsg::Position(p) => out.pos.send(p).map(|_| ()),
                        MeasMsg::Scalar(p) => out.scalar.send(p).map(|_| ()),
                        MeasMsg::Vector(p) => out.dvl.send(p).map(|_| ()),
                    })?;
                    out.wake_aiding.wake();
                    sum.measurements += 1;
                    if lock_step {
                        go(out.wait_ack(&ctx, None, sum.measurements, &mut run_id, ack_timeout))?;
                    }
                }
                Record::Truth(t) => {
                    go(out
                        .truth
                        .send_with(|msg| convert::write_truth(msg, t))
                        .map(|_| ()))?;
                    sum.truth += 1;
                }
            }
            Ok(())
        },
        |_| {},
    );
    sum.wall_s = start.elapsed().as_secs_f64();
    // Stopped by a signal, the data source is gone but the mission is not over: no END (the
    // others keep running, as they would while a sensor driver restarts).
    if !ctx.stopping() {
        let (imu, meas) = (sum.imu, sum.measurements);
        out.mission
            .send_with(|c| control(c, m::MISSION_END, imu, meas))?;
        out.wake_strapdown.wake();
        out.wake_aiding.wake();
        out.wake_smoother.wake();
    }
    sum.dropped = out.dropped();
    match result {
        Ok(_) => {}
        Err(SimError::Sink(e)) => return Err(anyhow!("{e}")),
        Err(e) => return Err(anyhow!("simulating {}: {e}", loaded.scenario.name)),
    }
    tracing::info!(
        "summary: {} IMU samples, {} measurements, {} truth records in {:.1} s ({} dropped; largest lateness {:.3} ms)",
        sum.imu,
        sum.measurements,
        sum.truth,
        sum.wall_s,
        sum.dropped,
        sum.max_late_s * 1e3
    );
    Ok(sum)
}
