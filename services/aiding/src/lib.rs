//! The aiding process: the Kalman filter of `aidnav estimate` run against the strapdown
//! process's navigation states and the aiding measurement streams.
//!
//! Each navigation state carries the compensated increment it was integrated with, so the
//! filter accumulates exactly the error dynamics it would have integrated itself; measurements
//! are processed at their own time (the estimator keeps the recent epochs, so a delayed
//! measurement is compared with the state at its time). After an update the process publishes
//! the corrected state of that epoch and the IMU error estimates as a correction; states the
//! strapdown integrated before it took that correction are stale and skipped (it publishes those
//! epochs again). A restarted aiding process takes over from the strapdown's latest state with
//! inflated covariance. Every consumed input is acknowledged in the status stream, which is
//! what the simulator waits for in lock-step.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::dataset::records::{Measurement, Record};
use aidnav_core::filter::estimator::{Estimator, Event};
use aidnav_core::filter::output::{header, state_columns, write_state_row};
use aidnav_core::filter::{Filter, FilterConfig};
use aidnav_core::offline;
use aidnav_ipc as m;
use aidnav_service_common::convert::{self, Bad};
use aidnav_service_common::{CommonArgs, Ctx, Pub, Sub, monotonic_ns};
use anyhow::{Context, Result, bail};

/// Options of the aiding process.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Connection to the run.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Scenario (file or ready-made name): the sensor and error models and the [estimator]
    /// settings, as `aidnav estimate` takes them from a dataset.
    #[arg(long)]
    pub scenario: String,
    /// Output directory: live-filter.csv (the real-time filter) and live-summary.txt.
    #[arg(short, long)]
    pub output: PathBuf,
    /// After a restart mid-mission, the initial navigation sigmas are the configured ones
    /// times this factor.
    #[arg(long, default_value_t = 3.0)]
    pub restart_inflation: f64,
}

/// What the process did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Navigation states taken.
    pub epochs: u64,
    /// Navigation states refused (bad values, out of order).
    pub nav_refused: u64,
    /// Navigation states skipped as stale (integrated before the latest correction).
    pub nav_stale: u64,
    /// Degraded-state notices from the strapdown.
    pub degraded: u64,
    /// Measurements refused before the filter (bad values, wrong kind, unknown sensor,
    /// repeated or out-of-order sequence numbers or times).
    pub meas_refused: u64,
    /// Measurements used.
    pub used: u64,
    /// Measurements rejected by the gate.
    pub gated: u64,
    /// Corrections published.
    pub corrections: u64,
    /// Whether this process took over mid-mission.
    pub restarted: bool,
}

struct Live {
    est: Estimator,
    correction_pub: Pub<m::FilterCorrection>,
    status_pub: Pub<m::FilterStatus>,
    run_id: u64,
    next_id: u64,
    last_imu_seq: Option<u64>,
    nav_received_ns: u64,
    summary: Summary,
    flags: u64,
    ignored: Vec<bool>,
    /// Measurements older than this are refused: a restarted filter receives the streams'
    /// history, which it must not apply again [s].
    not_before: f64,
}

impl Live {
    fn correct(&mut self, kind: u64, epoch: u64) -> Result<()> {
        let f = self.est.filter();
        let c = m::FilterCorrection {
            header: m::Header {
                seq: 0,
                t_ns: m::t_ns(f.nav().t),
            },
            id: self.next_id,
            epoch_imu_seq: epoch,
            kind,
            run_id: self.run_id,
            nav: convert::nav_fields(f.nav()),
            compensation: convert::compensation_fields(&f.compensation()),
            nav_received_ns: self.nav_received_ns,
        };
        self.correction_pub.send(c)?;
        self.next_id += 1;
        self.summary.corrections += u64::from(kind == m::CORRECTION_UPDATE);
        Ok(())
    }

    fn last_id(&self) -> u64 {
        self.next_id - 1
    }

    fn status(&mut self, consumed: u64) -> Result<()> {
        let s = m::FilterStatus {
            header: m::Header {
                seq: 0,
                t_ns: m::t_ns(self.est.filter().nav().t),
            },
            last_imu_seq: self.last_imu_seq.unwrap_or(u64::MAX),
            measurements_consumed: consumed,
            used: self.summary.used,
            gated: self.summary.gated,
            refused: self.summary.meas_refused,
            nav_refused: self.summary.nav_refused,
            last_correction_id: self.last_id(),
            run_id: self.run_id,
            flags: self.flags,
            sigmas: self.est.filter().nav_sigmas(),
        };
        self.status_pub.send(s)?;
        Ok(())
    }

    /// Count what happened; `true` when the state was corrected.
    fn events(&mut self, events: &[Event]) -> bool {
        let mut corrected = false;
        for e in events {
            match e {
                Event::Update { outcome, .. } if outcome.rejected => self.summary.gated += 1,
                Event::Update { .. } => {
                    self.summary.used += 1;
                    corrected = true;
                }
                Event::Refused { .. } => self.summary.meas_refused += 1,
                Event::Replayed { .. } => corrected = true,
                Event::Row(_) => {}
            }
        }
        corrected
    }

    fn measurement(&mut self, m: Result<Measurement, Bad>) -> Result<()> {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                self.summary.meas_refused += 1;
                eprintln!("aidnav aiding: measurement refused: {e}");
                return Ok(());
            }
        };
        let sensors = &self.est.filter().config().sensors;
        let Some(s) = sensors.get(m.sensor as usize) else {
            self.summary.meas_refused += 1;
            eprintln!(
                "aidnav aiding: measurement of unknown sensor {} refused",
                m.sensor
            );
            return Ok(());
        };
        if s.info.kind != m.value.kind() {
            self.summary.meas_refused += 1;
            eprintln!(
                "aidnav aiding: a {} measurement for sensor {} ({}) refused",
                m.value.kind().name(),
                s.info.name,
                s.info.kind.name()
            );
            return Ok(());
        }
        if m.t < self.not_before {
            self.summary.meas_refused += 1;
            return Ok(());
        }
        if self
            .ignored
            .get(m.sensor as usize)
            .copied()
            .unwrap_or(false)
        {
            return Ok(());
        }
        let events = self.est.feed(&Record::Measurement(m))?;
        if self.events(&events) {
            let epoch = self.last_imu_seq.unwrap_or(m::EPOCH_INITIAL);
            self.correct(m::CORRECTION_UPDATE, epoch)?;
        }
        Ok(())
    }
}

/// The raw increment behind one compensated with `c` (the inverse of
/// [`aidnav_core::filter::Compensation::apply`]).
fn uncompensate(
    inc: &aidnav_core::strapdown::ImuIncrement,
    c: &aidnav_core::filter::Compensation,
) -> aidnav_core::strapdown::ImuIncrement {
    use nalgebra::Vector3;
    let one = Vector3::repeat(1.0);
    let dth =
        (inc.dtheta_ib_b.into_vector() + c.gyro_bias * inc.dt).component_div(&(one - c.gyro_scale));
    let dv =
        (inc.dv_ib_b.into_vector() + c.accel_bias * inc.dt).component_div(&(one - c.accel_scale));
    aidnav_core::strapdown::ImuIncrement {
        dtheta_ib_b: aidnav_core::frames::Vec3::from_vector(dth),
        dv_ib_b: aidnav_core::frames::Vec3::from_vector(dv),
        dt: inc.dt,
    }
}

fn drain_measurements<T: m::Stream>(
    sub: &mut Sub<T>,
    live: &mut Live,
    conv: impl Fn(&T) -> Result<Measurement, Bad>,
    consumed: &mut u64,
    mut after_each: impl FnMut(&mut Live, u64) -> Result<()>,
) -> Result<bool> {
    let mut any = false;
    loop {
        let before = sub.stats.out_of_order;
        let next = sub.receive()?;
        let refused_seq = sub.stats.out_of_order - before;
        if refused_seq > 0 {
            live.summary.meas_refused += refused_seq;
            *consumed += refused_seq;
        }
        let Some(r) = next else { break };
        live.measurement(conv(&r.msg))?;
        *consumed += 1;
        after_each(live, *consumed)?;
        any = true;
    }
    Ok(any)
}

/// Run the aiding process until the mission ends, SHUTDOWN, or SIGINT/SIGTERM.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let loaded = offline::load(&args.scenario)?;
    let setup = offline::setup(Some(&loaded.text), None)?;
    if !(args.restart_inflation.is_finite() && args.restart_inflation >= 1.0) {
        bail!(
            "--restart-inflation must be at least 1, got {}",
            args.restart_inflation
        );
    }
    let ctx = Ctx::new("aiding", &args.common, stop)?;
    let mut nav_sub = ctx.subscriber::<m::NavigationState>()?;
    let mut pos_sub = ctx.subscriber::<m::PositionFix>()?;
    let mut scalar_sub = ctx.subscriber::<m::ScalarMeasurement>()?;
    let mut dvl_sub = ctx.subscriber::<m::DvlVelocity>()?;
    let mut mission = ctx.subscriber::<m::MissionControl>()?;
    let wake_strapdown = ctx.waker(m::Wake::Strapdown)?;
    let wake_sim = ctx.waker(m::Wake::Simulator)?;
    let waiter = ctx.waiter(m::Wake::Aiding)?;
    let run_id = monotonic_ns() ^ (u64::from(std::process::id()) << 40);

    // A strapdown already running with a state means this is a restart mid-mission.
    // The stream's latest state reaches a new subscriber only when the strapdown's publisher
    // next updates its connections (at least every 20 ms while it runs): wait up to 0.5 s.
    let mut latest = None;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(500) {
        while let Some(r) = nav_sub.receive()? {
            latest = Some(r.msg);
        }
        if latest.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let cfg = setup.settings.filter.clone();
    let gate = cfg.gate_probability.is_some();
    let (filter, restart) = match latest.map(|n| (convert::nav_state(&n.nav), n)) {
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
            (f, Some(n))
        }
        _ => (
            Filter::new(offline::initial_state(&setup), cfg.clone()),
            None,
        ),
    };
    fs::create_dir_all(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let csv_tmp = args.output.join("live-filter.csv.partial");
    let mut csv = BufWriter::new(
        File::create(&csv_tmp).with_context(|| format!("creating {}", csv_tmp.display()))?,
    );
    let columns = state_columns(&filter);
    writeln!(csv, "{}", header(&columns))?;
    let mut live = Live {
        est: Estimator::new(filter, gate),
        correction_pub: ctx.publisher::<m::FilterCorrection>()?,
        status_pub: ctx.publisher::<m::FilterStatus>()?,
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
    };
    match restart {
        Some(n) => {
            eprintln!(
                "aidnav aiding: restarted at IMU epoch {} (t = {:.2} s) with {}x the initial sigmas",
                n.imu_seq, n.nav.t_s, args.restart_inflation
            );
            live.correct(m::CORRECTION_RESTART, n.imu_seq)?;
        }
        None => live.correct(m::CORRECTION_INITIAL, m::EPOCH_INITIAL)?,
    }
    wake_strapdown.wake();
    let mut rows = 0u64;
    let layout = live.est.filter().layout().clone();
    let mut write_rows = |events: &[Event], csv: &mut BufWriter<File>| -> Result<()> {
        for e in events {
            if let Event::Row(snap) = e {
                write_state_row(
                    csv, &layout, &snap.nav, &snap.est, &snap.p, snap.flags, &columns,
                )?;
                rows += 1;
            }
        }
        Ok(())
    };
    let mut consumed = 0u64;
    live.status(consumed)?;
    let mut end: Option<(u64, u64)> = None;
    let mut last_input = Instant::now();
    let ack = |live: &mut Live, consumed: u64| -> Result<()> {
        live.status(consumed)?;
        wake_sim.wake();
        Ok(())
    };
    let mut last_status = Instant::now();
    while !ctx.stopping() {
        waiter.wait(Duration::from_millis(20));
        live.correction_pub.update_connections();
        // A heartbeat: the status (READY) reaches a simulator that subscribed after it was
        // sent, and shows the filter is alive.
        if last_status.elapsed() > Duration::from_millis(200) {
            live.status(consumed)?;
            wake_sim.wake();
            last_status = Instant::now();
        }
        while let Some(r) = mission.receive()? {
            match r.msg.command {
                m::MISSION_END => {
                    end = Some((r.msg.imu_published, r.msg.measurements_published));
                }
                m::MISSION_SHUTDOWN => {
                    end = Some((0, 0));
                }
                _ => {}
            }
        }
        let mut any = false;
        any |= drain_measurements(
            &mut pos_sub,
            &mut live,
            convert::position,
            &mut consumed,
            ack,
        )?;
        any |= drain_measurements(
            &mut scalar_sub,
            &mut live,
            convert::scalar,
            &mut consumed,
            ack,
        )?;
        any |= drain_measurements(&mut dvl_sub, &mut live, convert::dvl, &mut consumed, ack)?;
        loop {
            let before = nav_sub.stats.out_of_order;
            let next = nav_sub.receive()?;
            live.summary.nav_refused += nav_sub.stats.out_of_order - before;
            let Some(r) = next else { break };
            any = true;
            let n = r.msg;
            if n.flags & m::NAV_DEGRADED != 0 {
                live.summary.degraded += 1;
                continue;
            }
            let checked = convert::nav_state(&n.nav)
                .and_then(|s| Ok((s, convert::increment(&n.dtheta_ib_b, &n.dv_ib_b, n.dt_s)?)));
            let (state, inc) = match checked {
                Ok(x) => x,
                Err(e) => {
                    live.summary.nav_refused += 1;
                    eprintln!("aidnav aiding: navigation state {} refused: {e}", n.imu_seq);
                    continue;
                }
            };
            if n.correction_id != live.last_id() {
                live.summary.nav_stale += 1;
                continue;
            }
            if live.last_imu_seq.is_some_and(|s| n.imu_seq <= s) {
                live.summary.nav_refused += 1;
                continue;
            }
            live.nav_received_ns = monotonic_ns();
            // Interim (until the aiding takes the raw IMU stream): the raw sample behind the
            // strapdown's compensated increment.
            let _ = state;
            let comp = live.est.filter().compensation();
            let raw = uncompensate(&inc, &comp);
            let events = live
                .est
                .feed(&Record::Imu(aidnav_core::dataset::records::ImuSample {
                    t: n.nav.t_s,
                    inc: raw,
                }))?;
            write_rows(&events, &mut csv)?;
            live.last_imu_seq = Some(n.imu_seq);
            live.summary.epochs += 1;
            if live.events(&events) {
                live.correct(m::CORRECTION_UPDATE, n.imu_seq)?;
                wake_strapdown.wake();
            }
            ack(&mut live, consumed)?;
            last_status = Instant::now();
        }
        if any {
            last_input = Instant::now();
            wake_strapdown.wake();
        }
        if let Some((imu, meas)) = end {
            let done = live
                .last_imu_seq
                .is_some_and(|s| s != u64::MAX && s + 1 >= imu)
                && consumed >= meas;
            if done || imu == 0 || last_input.elapsed() > Duration::from_secs(2) {
                break;
            }
        }
    }
    let events = live.est.finish()?;
    write_rows(&events, &mut csv)?;
    drop(write_rows);
    csv.flush()?;
    drop(csv);
    fs::rename(&csv_tmp, args.output.join("live-filter.csv"))?;
    let summary = offline::summary_text("live streams", &setup, &live.est, rows, None);
    fs::write(args.output.join("live-summary.txt"), &summary)?;
    live.flags |= m::STATUS_FINISHED;
    live.status(consumed)?;
    wake_sim.wake();
    let s = live.summary.clone();
    eprintln!(
        "aidnav aiding: {} epochs ({} refused, {} stale), {} measurements used, {} gated, {} refused; {} corrections",
        s.epochs, s.nav_refused, s.nav_stale, s.used, s.gated, s.meas_refused, s.corrections
    );
    Ok(s)
}
