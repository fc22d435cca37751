//! The simulator process: the scenario's IMU, aiding and truth streams, published as the
//! simulation produces them, in one of three modes: paced by the wall clock (real time),
//! paced N times faster, or in lock-step (after every IMU sample and measurement it waits until
//! the filter's status says the pipeline has consumed it, so that a live run is
//! deterministic and equals the offline estimator on the same data).
//!
//! A simulator started while the strapdown already integrates a mission on the run (after a
//! `kill -9` of its predecessor) resumes that mission: it regenerates the same scenario from
//! the start without sending, numbering every stream as the first one did, and publishes from
//! the IMU sample after the last one the strapdown integrated, paced on from there. No
//! MISSION_START is sent again.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::dataset::records::Record;
use aidnav_core::offline;
use aidnav_core::sim::run::{SimError, simulate};
use aidnav_ipc as m;
use aidnav_service_common::convert::{self, MeasMsg};
use aidnav_service_common::{CommonArgs, Ctx, Pub, Sub, Waiter, Waker, monotonic_ns};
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
    /// Speed-up factor of `--mode fast`.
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
}

/// What the process published.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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
    /// Largest lateness of a paced sample behind its deadline [s].
    pub max_late_s: f64,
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
    dvl: Pub<m::DvlVelocity>,
    truth: Pub<m::Truth>,
    wake_strapdown: Waker,
    wake_aiding: Waker,
    status: Sub<m::FilterStatus>,
    latest: Option<m::FilterStatus>,
    waiter: Waiter,
}

impl Out {
    fn poll_status(&mut self) -> Result<()> {
        while let Some(r) = self.status.receive()? {
            self.latest = Some(r.msg);
        }
        Ok(())
    }

    /// Wait until the filter has taken IMU sample `imu` (if any) and `meas` measurements.
    fn wait_ack(
        &mut self,
        ctx: &Ctx,
        imu: Option<u64>,
        meas: u64,
        run: &mut Option<u64>,
    ) -> Result<()> {
        let mut since = Instant::now();
        loop {
            self.poll_status()?;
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
            if since.elapsed() > Duration::from_secs(30) {
                eprintln!(
                    "aidnav simulator: lock-step: waiting for the pipeline (IMU {imu:?}, measurement {meas})"
                );
                since = Instant::now();
            }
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

/// Run the simulator process: wait for the pipeline, stream the mission, end it.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let mut loaded = offline::load(&args.scenario)?;
    if let Some(d) = args.duration_s {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration-s must be a positive number of seconds, got {d}");
        }
        loaded.scenario.trajectory.duration = d;
    }
    let speed = match args.mode {
        Mode::RealTime => 1.0,
        Mode::Fast if args.speed.is_finite() && args.speed > 0.0 => args.speed,
        Mode::Fast => bail!("--speed must be positive, got {}", args.speed),
        Mode::LockStep => f64::INFINITY,
    };
    let ctx = Ctx::new("simulator", &args.common, stop)?;
    let mut mission = ctx.publisher::<m::MissionControl>()?;
    let mut out = Out {
        imu: ctx.publisher()?,
        pos: ctx.publisher()?,
        scalar: ctx.publisher()?,
        dvl: ctx.publisher()?,
        truth: ctx.publisher()?,
        wake_strapdown: ctx.waker(m::Wake::Strapdown)?,
        wake_aiding: ctx.waker(m::Wake::Aiding)?,
        status: ctx.subscriber()?,
        latest: None,
        waiter: ctx.waiter(m::Wake::Simulator)?,
    };
    let wake_smoother = ctx.waker(m::Wake::Smoother)?;
    // A strapdown that publishes states integrates a running mission: resume it.
    let mut nav = ctx.subscriber::<m::NavigationState>()?;
    let mut integrated: Option<u64> = None;
    let mut poll_nav = |integrated: &mut Option<u64>| -> Result<()> {
        while let Some(r) = nav.receive()? {
            let s = r.msg.imu_seq;
            *integrated = Some(integrated.map_or(s, |x: u64| x.max(s)));
        }
        Ok(())
    };
    // Ready: the filter has published its initial state and the IMU stream has its readers.
    let t0 = Instant::now();
    loop {
        out.poll_status()?;
        let ready = out.latest.is_some_and(|s| s.flags & m::STATUS_READY != 0);
        if ready && out.imu.subscribers() >= args.wait_subscribers {
            break;
        }
        if ctx.stopping() {
            bail!("stopped by a signal before the start");
        }
        if t0.elapsed().as_secs_f64() > args.startup_timeout_s {
            bail!(
                "the pipeline was not ready after {} s (filter ready: {ready}, IMU subscribers: {} of {})",
                args.startup_timeout_s,
                out.imu.subscribers(),
                args.wait_subscribers
            );
        }
        poll_nav(&mut integrated)?;
        out.waiter.wait(Duration::from_millis(10));
    }
    // The stream's latest states reach a new subscriber when the strapdown next updates its
    // connections (at least every 20 ms while it runs).
    let t_nav = Instant::now();
    while integrated.is_none() && t_nav.elapsed() < Duration::from_millis(500) {
        poll_nav(&mut integrated)?;
        std::thread::sleep(Duration::from_millis(5));
    }
    let mission_id = monotonic_ns();
    let control = |command, imu, meas| m::MissionControl {
        header: m::Header::default(),
        command,
        mission_id,
        imu_published: imu,
        measurements_published: meas,
        imu_rate_hz: loaded.scenario.imu_rate_hz,
    };
    let mut sum = Summary {
        resumed_after: integrated,
        ..Summary::default()
    };
    match integrated {
        None => mission.send(control(m::MISSION_START, 0, 0)).map(|_| ())?,
        Some(k) => eprintln!(
            "aidnav simulator: the strapdown has integrated IMU sample {k}: resuming the running mission after it"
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
                            eprintln!(
                                "aidnav simulator: resumed at t = {:.3} s ({} records not sent again)",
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
                            MeasMsg::Dvl(_) => out.dvl.skip(),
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
                    let seq = go(out.imu.send(convert::imu_msg(s)))?;
                    out.wake_strapdown.wake();
                    sum.imu += 1;
                    if lock_step {
                        go(out.wait_ack(&ctx, Some(seq), sum.measurements, &mut run_id))?;
                    } else if ctx.stopping() {
                        return Err(Stop("stopped by a signal".into()));
                    }
                }
                Record::Measurement(meas) => {
                    go(match convert::meas_msg(meas) {
                        MeasMsg::Position(p) => out.pos.send(p).map(|_| ()),
                        MeasMsg::Scalar(p) => out.scalar.send(p).map(|_| ()),
                        MeasMsg::Dvl(p) => out.dvl.send(p).map(|_| ()),
                    })?;
                    out.wake_aiding.wake();
                    sum.measurements += 1;
                    if lock_step {
                        go(out.wait_ack(&ctx, None, sum.measurements, &mut run_id))?;
                    }
                }
                Record::Truth(t) => {
                    go(out.truth.send(convert::truth_msg(t)).map(|_| ()))?;
                    sum.truth += 1;
                }
            }
            Ok(())
        },
        |_| {},
    );
    // Stopped by a signal, the data source is gone but the mission is not over: no END (the
    // others keep running, as they would while a sensor driver restarts).
    if !ctx.stopping() {
        let end = control(m::MISSION_END, sum.imu, sum.measurements);
        mission.send(end)?;
        out.wake_strapdown.wake();
        out.wake_aiding.wake();
        wake_smoother.wake();
    }
    match result {
        Ok(_) => {}
        Err(SimError::Sink(e)) => return Err(anyhow!("{e}")),
        Err(e) => return Err(anyhow!("simulating {}: {e}", loaded.scenario.name)),
    }
    eprintln!(
        "aidnav simulator: {} IMU samples, {} measurements, {} truth records in {:.1} s (largest lateness {:.3} ms)",
        sum.imu,
        sum.measurements,
        sum.truth,
        start.elapsed().as_secs_f64(),
        sum.max_late_s * 1e3
    );
    Ok(sum)
}
