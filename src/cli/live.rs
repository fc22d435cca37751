//! `aidnav live`: the four real-time processes (and the optional Foxglove bridge) as children
//! of this one, a one-line live status, and at the end the smoothed result and the report.
//!
//! Every argument of every child is built and checked here before the first child starts
//! (one clean line for a bad value), and handed over as `--name=value`, intact. The children
//! end with this process, whatever ends it (a parent-death signal, and a check that their
//! parent is still this one). Their log lines are passed on whole; their closing summaries are
//! printed together at the end, in start order. Any message lost on any stream, any record
//! refused as malformed or out of order, makes the report RED with the counts named, and the
//! exit code 3.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use aidnav_ipc as m;
use aidnav_service_common::{CommonArgs, Ctx, seconds};
use aidnav_service_simulator::Mode;
use anyhow::{Context, Result, bail};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file or ready-made name.
    #[arg(default_value = "auv-survey")]
    scenario: String,
    /// Output directory: live-filter.csv (the real-time filter), filter.csv and smoothed.csv
    /// (after the mission, over the archive), archive/, summary.txt, report.html.
    #[arg(short, long, default_value = "out-live")]
    output: PathBuf,
    /// Pacing of the simulator. Fast and lock-step are lossless (the simulator waits for the
    /// slowest consumer); real time counts every loss.
    #[arg(long, value_enum, default_value_t = Mode::RealTime)]
    mode: Mode,
    /// Speed-up of `--mode fast` (at most 1000; beyond what the machine carries the run slows
    /// down, it loses nothing).
    #[arg(long, default_value_t = 10.0)]
    speed: f64,
    /// Override the scenario's mission length [s].
    #[arg(long)]
    duration_s: Option<f64>,
    /// Busy-poll in the strapdown and aiding processes instead of sleeping on events.
    #[arg(long)]
    busy_poll: bool,
    /// Event-driven waits spin this long before the next expected IMU sample [us].
    #[arg(long, default_value_t = 1500.0)]
    spin_window_us: f64,
    /// SCHED_FIFO priority (1-99) and memory locking for the strapdown and aiding processes;
    /// what the system refuses is reported.
    #[arg(long)]
    rt_priority: Option<i32>,
    /// Lossless modes: a consumer that takes nothing for this long is given up on (its
    /// samples are lost, loudly) [s].
    #[arg(long, default_value_t = 10.0)]
    stall_timeout_s: f64,
    /// Name of the run (default `live-PID`): other tools attach to `aidnav/RUN/...`
    #[arg(long)]
    run: Option<String>,
    /// iceoryx2 file prefix (default: the configuration's).
    #[arg(long)]
    ipc_prefix: Option<String>,
    /// iceoryx2 configuration file (default: config/iceoryx2.toml as built in).
    #[arg(long)]
    iceoryx2_config: Option<PathBuf>,
    /// Do not print the live status line.
    #[arg(long)]
    quiet: bool,
    /// Serve the live view to Foxglove over its WebSocket protocol on HOST:PORT (a fifth
    /// process; default address 127.0.0.1:8765, port 0 for any free port, printed).
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8765", value_name = "ADDR")]
    foxglove: Option<String>,
    /// With --foxglove: start the mission only once a Foxglove client has subscribed to the
    /// navigation state, waiting at most this long [s] (default 0: start at once).
    #[arg(long, allow_negative_numbers = true)]
    foxglove_wait_client_s: Option<f64>,
    /// With --foxglove: messages queued per Foxglove client before its oldest are dropped
    /// (default 100 000).
    #[arg(long)]
    foxglove_backlog: Option<usize>,
}

/// A child process with its output readers.
struct Child_ {
    name: &'static str,
    child: Child,
    /// Its stdout (the JSON summary line), read to the end.
    summary: Option<std::thread::JoinHandle<Vec<String>>>,
}

struct Children(Vec<Child_>);

impl Drop for Children {
    fn drop(&mut self) {
        // Stop and reap whatever still runs (a supervisor must reap: an unreaped child keeps
        // its iceoryx2 resources counted).
        for c in &mut self.0 {
            if matches!(c.child.try_wait(), Ok(None)) {
                let _ = Command::new("kill")
                    .arg("-TERM")
                    .arg(c.child.id().to_string())
                    .status();
            }
        }
        // A child that does not end within 5 s of its SIGTERM is killed.
        let until = Instant::now() + Duration::from_secs(5);
        for c in &mut self.0 {
            while matches!(c.child.try_wait(), Ok(None)) && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(10));
            }
            if matches!(c.child.try_wait(), Ok(None)) {
                let _ = c.child.kill();
            }
            let _ = c.child.wait();
        }
    }
}

/// A line from a child's stderr.
struct Line {
    name: &'static str,
    text: String,
}

/// The children's arguments, built and checked.
struct Plan {
    smoother: aidnav_service_smoother::Args,
    aiding: aidnav_service_aiding::Args,
    strapdown: aidnav_service_strapdown::Args,
    simulator: aidnav_service_simulator::Args,
    foxglove: Option<aidnav_service_foxglove::Args>,
}

fn plan(args: &Args, run: &str) -> Result<Plan> {
    seconds("--stall-timeout-s", args.stall_timeout_s)?;
    let common = CommonArgs {
        run: run.to_owned(),
        ipc_prefix: args.ipc_prefix.clone(),
        iceoryx2_config: args.iceoryx2_config.clone(),
        busy_poll: false,
        spin_window_us: args.spin_window_us,
        back_pressure: args.mode != Mode::RealTime,
        stall_timeout_s: args.stall_timeout_s,
        rt_priority: None,
        parent_pid: Some(std::process::id()),
    };
    let fast = CommonArgs {
        busy_poll: args.busy_poll,
        rt_priority: args.rt_priority,
        ..common.clone()
    };
    if args.foxglove.is_none()
        && (args.foxglove_wait_client_s.is_some() || args.foxglove_backlog.is_some())
    {
        bail!("--foxglove-wait-client-s and --foxglove-backlog need --foxglove");
    }
    let backlog = args
        .foxglove_backlog
        .unwrap_or(aidnav_service_foxglove::DEFAULT_BACKLOG);
    let wait_client_s = args.foxglove_wait_client_s.unwrap_or(0.0);
    // Checked under this command's names (the bridge checks them again under its own).
    aidnav_service_foxglove::check_backlog("--foxglove-backlog", backlog)?;
    aidnav_service_foxglove::check_wait_client("--foxglove-wait-client-s", wait_client_s)?;
    let foxglove = args
        .foxglove
        .as_ref()
        .map(|addr| aidnav_service_foxglove::Args {
            common: common.clone(),
            addr: addr.clone(),
            backlog,
            wait_client_s,
        });
    let mission = |common: &CommonArgs| aidnav_service_common::MissionArgs {
        common: common.clone(),
        scenario: args.scenario.clone(),
        output: args.output.clone(),
    };
    let p = Plan {
        smoother: aidnav_service_smoother::Args {
            mission: mission(&common),
            no_post: false,
            post_only: false,
            startup_timeout_s: 60.0,
        },
        aiding: aidnav_service_aiding::Args {
            mission: mission(&fast),
            restart_inflation: 3.0,
            resync_after_epochs: 50,
            startup_timeout_s: 60.0,
        },
        strapdown: aidnav_service_strapdown::Args {
            common: fast,
            imu_deadline_ms: 50.0,
        },
        simulator: aidnav_service_simulator::Args {
            common,
            scenario: args.scenario.clone(),
            mode: args.mode,
            speed: args.speed,
            duration_s: args.duration_s,
            wait_subscribers: aidnav_service_simulator::PIPELINE_IMU_READERS,
            startup_timeout_s: 60.0,
            ack_timeout_s: 10.0,
        },
        foxglove,
    };
    p.smoother.check()?;
    p.aiding.check()?;
    p.strapdown.check()?;
    p.simulator.check()?;
    if let Some(f) = &p.foxglove {
        let (host, port) = f.check().map_err(|e| anyhow::anyhow!("--foxglove: {e}"))?;
        // An address already taken, or a host this machine cannot serve on, is said once
        // before any child starts (the process would find it too, but then the others run
        // their mission around it). Port 0 is checked too: it binds any free port.
        std::net::TcpListener::bind((host.as_str(), port))
            .with_context(|| format!("--foxglove {}: cannot serve there", f.addr))?;
    }
    Ok(p)
}

pub fn run(args: &Args, log: Option<&str>) -> Result<ExitCode> {
    let stop = aidnav_service_common::install_signal_flag()?;
    let _span = aidnav_service_common::process_span("live").entered();
    let exe = std::env::current_exe().context("finding the aidnav executable")?;
    let run = args
        .run
        .clone()
        .unwrap_or_else(|| format!("live-{}", std::process::id()));
    let plan = plan(args, &run)?;
    // The sensors' kinds for the run's manifest, from the scenario as the mission starts with
    // it (the file may change or go before the mission ends).
    let kinds = plan.smoother.check()?.1.sensor_kinds();
    // Created and locked for the whole run (its children write into it too).
    let lock = aidnav_core::manifest::lock_dir(&args.output)?;
    // A new run starts a new archive; an earlier one is kept beside it, renamed.
    let archive = args.output.join("archive");
    if archive.exists() {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let kept = args.output.join(format!("archive-{secs}"));
        std::fs::rename(&archive, &kept)
            .with_context(|| format!("moving the earlier {} aside", archive.display()))?;
        tracing::info!("the earlier archive is kept as {}", kept.display());
    }
    let failures_path = args.output.join("live-failures.txt");
    let _ = std::fs::remove_file(&failures_path);

    let (line_tx, line_rx) = mpsc::channel::<Line>();
    let spawn = |name: &'static str, argv: Vec<String>| -> Result<Child_> {
        let mut cmd = Command::new(&exe);
        cmd.arg("service").arg(name).args(argv);
        if let Some(l) = log {
            cmd.arg(format!("--log={l}"));
        }
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting the {name} process"))?;
        let err = child.stderr.take().unwrap();
        let tx = line_tx.clone();
        std::thread::spawn(move || {
            for text in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(Line { name, text }).is_err() {
                    break;
                }
            }
        });
        let out = child.stdout.take().unwrap();
        let srx = std::thread::spawn(move || {
            BufReader::new(out)
                .lines()
                .map_while(Result::ok)
                .collect::<Vec<_>>()
        });
        Ok(Child_ {
            name,
            child,
            summary: Some(srx),
        })
    };
    let mut children = Children(Vec::new());
    children.0.push(spawn("smoother", plan.smoother.to_argv())?);
    children.0.push(spawn("aiding", plan.aiding.to_argv())?);
    children
        .0
        .push(spawn("strapdown", plan.strapdown.to_argv())?);
    if let Some(f) = &plan.foxglove {
        children.0.push(spawn("foxglove", f.to_argv())?);
        if f.wait_client_s > 0.0 {
            wait_for_foxglove_client(&mut children, &line_rx, f.wait_client_s, &stop)?;
        }
    }
    children
        .0
        .push(spawn("simulator", plan.simulator.to_argv())?);
    drop(line_tx);

    // Watch the run: status and navigation streams, one status line.
    let watch = Ctx::new(
        "live",
        &CommonArgs {
            parent_pid: None,
            rt_priority: None,
            ..plan.smoother.mission.common.clone()
        },
        stop.clone(),
    )?;
    let mut status = watch.subscriber::<m::FilterStatus>()?;
    let mut nav = watch.subscriber::<m::NavigationState>()?;
    let mut latest: Option<m::FilterStatus> = None;
    let mut last_nav: Option<m::NavigationState> = None;
    let mut window: Vec<u64> = Vec::new();
    let mut count_since = (Instant::now(), 0u64);
    let mut last_print = Instant::now();
    let mut status_shown = false;
    let mut failed: Option<String> = None;
    let mut viewer_failed = false;
    let mut summaries: Vec<(&'static str, String)> = Vec::new();
    let mut err = std::io::stderr();
    loop {
        std::thread::sleep(Duration::from_millis(1));
        while let Some(r) = status.receive()? {
            latest = Some(*r);
        }
        while let Some(r) = nav.receive()? {
            if r.flags & (m::NAV_REINTEGRATED | m::NAV_WAITING | m::NAV_DEGRADED) == 0 {
                // The pipeline's own stamps: the simulator's send, the strapdown's publish.
                window.push(r.published_ns.saturating_sub(r.imu_sent_ns));
                count_since.1 += 1;
            }
            last_nav = Some(*r);
        }
        for l in line_rx.try_iter() {
            if l.text.contains("summary: ") {
                summaries.push((l.name, l.text));
                continue;
            }
            if status_shown {
                let _ = write!(err, "\r\x1b[K");
                status_shown = false;
            }
            let _ = writeln!(err, "{}", l.text);
        }
        let mut all_done = true;
        for c in &mut children.0 {
            match c.child.try_wait()? {
                None => all_done = false,
                // The live view is optional: the navigation goes on without it (reported RED
                // at the end: its summary is missing).
                Some(s) if !s.success() && c.name == "foxglove" => {
                    if !viewer_failed {
                        tracing::error!("the Foxglove live view failed ({s}); the mission goes on");
                        viewer_failed = true;
                    }
                }
                Some(s) if !s.success() => {
                    failed.get_or_insert(format!("the {} process failed ({s})", c.name));
                }
                Some(_) => {}
            }
        }
        if failed.is_some() || all_done || stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        if last_print.elapsed() > Duration::from_millis(500) && !args.quiet {
            let dt = count_since.0.elapsed().as_secs_f64();
            let rate = count_since.1 as f64 / dt;
            count_since = (Instant::now(), 0);
            window.sort_unstable();
            let q = |p: f64| {
                window
                    .get(((window.len() as f64 * p) as usize).min(window.len().saturating_sub(1)))
                    .copied()
                    .unwrap_or(0) as f64
                    / 1e3
            };
            let (p50, p99) = (q(0.5), q(0.99));
            window.clear();
            if let (Some(s), Some(n)) = (&latest, &last_nav) {
                let sig = s.sigmas;
                let _ = write!(
                    err,
                    "\r\x1b[Kt {:8.1} s  IMU {:7.1} Hz  latency p50 {:6.1} us p99 {:7.1} us  sigma N/E/D {:.2}/{:.2}/{:.2} m  heading {:.3} deg  used {} gated {} refused {} lost {}{}",
                    n.nav.t_s,
                    rate,
                    p50,
                    p99,
                    sig[0],
                    sig[1],
                    sig[2],
                    sig[8].to_degrees(),
                    s.used,
                    s.gated,
                    s.refused + s.nav_refused + s.imu_refused,
                    s.lost,
                    if n.flags & m::NAV_DEGRADED != 0 {
                        "  DEGRADED"
                    } else {
                        ""
                    }
                );
                let _ = err.flush();
                status_shown = true;
            }
            last_print = Instant::now();
        }
    }
    if status_shown {
        let _ = writeln!(err);
    }
    let watcher_lost = status.stats.lost + nav.stats.lost;
    drop(status);
    drop(nav);
    drop(watch);
    // Let them end (a failure stops the others), then collect what they said.
    let mut children = children;
    if failed.is_some() || stop.load(std::sync::atomic::Ordering::Relaxed) {
        drop(std::mem::replace(&mut children, Children(Vec::new())));
    } else {
        for c in &mut children.0 {
            let _ = c.child.wait();
        }
    }
    for l in line_rx.iter() {
        if l.text.contains("summary: ") {
            summaries.push((l.name, l.text));
        } else {
            let _ = writeln!(err, "{}", l.text);
        }
    }
    let mut json = Vec::new();
    for c in &mut children.0 {
        // The child has ended: its stdout reaches its end (a reader joined, not polled).
        let lines = c.summary.take().map(|h| h.join().unwrap_or_default());
        for l in lines.unwrap_or_default() {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&l) {
                json.push(v);
            }
        }
    }
    drop(children);
    // The children's closing lines, whole and in start order.
    for name in ["smoother", "aiding", "strapdown", "foxglove", "simulator"] {
        for (n, text) in &summaries {
            if *n == name {
                let _ = writeln!(err, "{text}");
            }
        }
    }
    if let Some(f) = failed {
        bail!("{f}");
    }
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        bail!(
            "stopped by a signal; the archive in {} is kept",
            archive.display()
        );
    }
    let mut losses = losses(&json);
    if watcher_lost > 0 {
        losses.push(format!(
            "live watcher: {watcher_lost} status/navigation messages lost"
        ));
    }
    let fox = args.foxglove.is_some().then_some("foxglove");
    for want in ["smoother", "aiding", "strapdown", "simulator"]
        .into_iter()
        .chain(fox)
    {
        if !json.iter().any(|v| v["process"] == want) {
            losses.push(format!("{want}: no summary (its counts are unknown)"));
        }
    }
    std::fs::write(&failures_path, losses.join("\n"))
        .with_context(|| format!("writing {}", failures_path.display()))?;
    // The run's manifest (issue 14), so that report and export read only this run's files.
    let mut run = aidnav_core::manifest::Run::with_lock("live", &args.output, lock.clone());
    run.setting("scenario", &args.scenario);
    aidnav_core::offline::record_sensor_kinds(&mut run, &kinds);
    let written: Vec<&str> = [
        "live-filter.csv",
        "filter.csv",
        "smoothed.csv",
        "innovations.csv",
        "summary.txt",
        "truth.csv",
        "live-failures.txt",
    ]
    .into_iter()
    .filter(|n| args.output.join(n).is_file())
    .collect();
    run.finish(&written, &[])?;
    // The report under the same lock: no run gets in between the live run and its report.
    let v =
        crate::report::write_report(&args.output, &crate::report::Options::default(), Some(lock))?;
    println!(
        "wrote {}, {}, {} and {} ({} plots, verdict {})",
        args.output.join("live-filter.csv").display(),
        args.output.join("filter.csv").display(),
        args.output.join("smoothed.csv").display(),
        args.output.join("report.html").display(),
        v.plots,
        if v.ok { "GREEN" } else { "RED" }
    );
    if !losses.is_empty() {
        tracing::error!("RED: {}", losses.join("; "));
        return Ok(ExitCode::from(3));
    }
    Ok(ExitCode::SUCCESS)
}

/// Before the simulator starts: pass the children's lines on until the Foxglove process says
/// a client subscribed; fail if it ends first, or a signal or the wait's end comes first.
fn wait_for_foxglove_client(
    children: &mut Children,
    lines: &mpsc::Receiver<Line>,
    wait_s: f64,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<()> {
    // The process's own timeout ends the wait; a margin for its start.
    let until = Instant::now() + Duration::from_secs_f64(wait_s + 30.0);
    let mut err = std::io::stderr();
    loop {
        match lines.recv_timeout(Duration::from_millis(20)) {
            Ok(l) => {
                let _ = writeln!(err, "{}", l.text);
                if l.name == "foxglove"
                    && l.text.contains(aidnav_service_foxglove::CLIENT_SUBSCRIBED)
                {
                    return Ok(());
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("the children's output ended"),
        }
        for c in &mut children.0 {
            if let Some(s) = c.child.try_wait()? {
                // What it said last explains why.
                for l in lines.try_iter() {
                    let _ = writeln!(err, "{}", l.text);
                }
                bail!(
                    "the {} process ended ({s}) before a Foxglove client subscribed",
                    c.name
                );
            }
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            bail!("stopped by a signal while waiting for a Foxglove client");
        }
        if Instant::now() > until {
            bail!("no Foxglove client subscribed within {wait_s} s");
        }
    }
}

/// What the children's summaries say was lost or refused, one reason per process and kind.
fn losses(json: &[serde_json::Value]) -> Vec<String> {
    let fields: &[(&str, &[(&str, &str)])] = &[
        (
            "simulator",
            &[("dropped", "messages a subscriber could not take")],
        ),
        (
            "strapdown",
            &[
                ("imu_lost", "IMU samples lost"),
                ("imu_refused", "IMU samples refused"),
                ("imu_out_of_order", "IMU samples out of order"),
                (
                    "nav_dropped",
                    "navigation states a subscriber could not take",
                ),
                ("corrections_refused", "filter corrections refused"),
            ],
        ),
        (
            "aiding",
            &[
                ("imu_lost", "IMU samples lost"),
                ("imu_refused", "IMU samples refused"),
                ("imu_out_of_order", "IMU samples out of order"),
                ("meas_lost", "measurements lost"),
                ("meas_malformed", "measurements refused as malformed"),
                ("meas_out_of_order", "measurements out of order"),
                ("nav_refused", "navigation states refused"),
                (
                    "order_timeouts",
                    "IMU samples taken before their measurements",
                ),
                (
                    "dropped",
                    "corrections or status messages a subscriber could not take",
                ),
            ],
        ),
        (
            "smoother",
            &[
                ("live_lost", "messages lost while archiving"),
                ("refused", "messages refused"),
                ("out_of_order", "messages out of order"),
                ("archive_imu_lost", "IMU samples missing in the archive"),
            ],
        ),
        (
            "foxglove",
            &[
                ("lost", "messages lost"),
                ("out_of_order", "messages out of order"),
            ],
        ),
    ];
    let mut out = Vec::new();
    for v in json {
        let Some(name) = v["process"].as_str() else {
            continue;
        };
        let Some((_, keys)) = fields.iter().find(|(n, _)| *n == name) else {
            continue;
        };
        let parts: Vec<String> = keys
            .iter()
            .filter_map(|(k, what)| {
                let n = v["summary"][k].as_u64().unwrap_or(0);
                (n > 0).then(|| format!("{n} {what}"))
            })
            .collect();
        if !parts.is_empty() {
            out.push(format!("{name}: {}", parts.join(", ")));
        }
    }
    out
}
