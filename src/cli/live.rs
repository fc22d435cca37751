//! `aidnav live`: the four real-time processes as children of this one, a one-line live
//! status, and at the end the smoothed result and the report.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode};
use std::time::{Duration, Instant};

use aidnav_ipc as m;
use aidnav_service_common::{CommonArgs, Ctx, monotonic_ns};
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
    /// Pacing of the simulator.
    #[arg(long, value_enum, default_value_t = Mode::RealTime)]
    mode: Mode,
    /// Speed-up of `--mode fast`.
    #[arg(long, default_value_t = 10.0)]
    speed: f64,
    /// Override the scenario's mission length [s].
    #[arg(long)]
    duration_s: Option<f64>,
    /// Busy-poll in the strapdown and aiding processes instead of sleeping on events.
    #[arg(long)]
    busy_poll: bool,
    /// iceoryx2 file prefix (default: the configuration's).
    #[arg(long)]
    ipc_prefix: Option<String>,
    /// iceoryx2 configuration file (default: config/iceoryx2.toml as built in).
    #[arg(long)]
    iceoryx2_config: Option<PathBuf>,
    /// Do not print the live status line.
    #[arg(long)]
    quiet: bool,
}

struct Children(Vec<(&'static str, Child)>);

impl Drop for Children {
    fn drop(&mut self) {
        // Stop and reap whatever still runs (a supervisor must reap: an unreaped child keeps
        // its iceoryx2 resources counted).
        for (_, c) in &mut self.0 {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = Command::new("kill")
                    .arg("-TERM")
                    .arg(c.id().to_string())
                    .status();
            }
        }
        for (_, c) in &mut self.0 {
            let _ = c.wait();
        }
    }
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let stop = aidnav_service_common::install_signal_flag()?;
    let exe = std::env::current_exe().context("finding the aidnav executable")?;
    let run = format!("live-{}", std::process::id());
    let mut common: Vec<String> = vec!["--run".into(), run.clone()];
    if let Some(p) = &args.ipc_prefix {
        common.extend(["--ipc-prefix".into(), p.clone()]);
    }
    if let Some(c) = &args.iceoryx2_config {
        common.extend(["--iceoryx2-config".into(), c.display().to_string()]);
    }
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    // A new run starts a new archive; an earlier one is kept beside it, renamed.
    let archive = args.output.join("archive");
    if archive.exists() {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let kept = args.output.join(format!("archive-{secs}"));
        std::fs::rename(&archive, &kept)
            .with_context(|| format!("moving the earlier {} aside", archive.display()))?;
        eprintln!(
            "aidnav live: the earlier archive is kept as {}",
            kept.display()
        );
    }
    let out = args.output.display().to_string();
    let busy: Vec<String> = if args.busy_poll {
        vec!["--busy-poll".into()]
    } else {
        Vec::new()
    };
    let spawn = |name: &'static str, extra: Vec<String>| -> Result<(&'static str, Child)> {
        let child = Command::new(&exe)
            .arg("service")
            .arg(name)
            .args(&common)
            .args(extra)
            .spawn()
            .with_context(|| format!("starting the {name} process"))?;
        Ok((name, child))
    };
    let scen = vec!["--scenario".to_owned(), args.scenario.clone()];
    let mut children = Children(Vec::new());
    children.0.push(spawn(
        "smoother",
        [scen.clone(), vec!["-o".into(), out.clone()]].concat(),
    )?);
    children.0.push(spawn(
        "aiding",
        [scen.clone(), vec!["-o".into(), out.clone()], busy.clone()].concat(),
    )?);
    children.0.push(spawn("strapdown", busy.clone())?);
    let mut sim = scen.clone();
    sim.extend([
        "--mode".into(),
        match args.mode {
            Mode::RealTime => "real-time",
            Mode::Fast => "fast",
            Mode::LockStep => "lock-step",
        }
        .into(),
        "--speed".into(),
        args.speed.to_string(),
        "--wait-subscribers".into(),
        "2".into(),
    ]);
    if let Some(d) = args.duration_s {
        sim.extend(["--duration-s".into(), d.to_string()]);
    }
    children.0.push(spawn("simulator", sim)?);

    // Watch the run: status and navigation streams, one status line.
    let watch = Ctx::new(
        "live",
        &CommonArgs {
            run: run.clone(),
            ipc_prefix: args.ipc_prefix.clone(),
            iceoryx2_config: args.iceoryx2_config.clone(),
            busy_poll: false,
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
    let mut failed: Option<String> = None;
    loop {
        std::thread::sleep(Duration::from_millis(5));
        while let Some(r) = status.receive()? {
            latest = Some(r.msg);
        }
        while let Some(r) = nav.receive()? {
            if r.msg.flags & m::NAV_REINTEGRATED == 0 {
                window.push(monotonic_ns().saturating_sub(r.msg.imu_received_ns));
                count_since.1 += 1;
            }
            last_nav = Some(r.msg);
        }
        let mut all_done = true;
        for (name, c) in &mut children.0 {
            match c.try_wait()? {
                None => all_done = false,
                Some(s) if !s.success() => {
                    failed.get_or_insert(format!("the {name} process failed ({s})"));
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
            let p50 = window.get(window.len() / 2).copied().unwrap_or(0);
            window.clear();
            if let (Some(s), Some(n)) = (&latest, &last_nav) {
                let sig = s.sigmas;
                eprint!(
                    "\rt {:8.1} s  IMU {:6.1} Hz  nav latency p50 {:6.1} us  sigma N/E/D {:.2}/{:.2}/{:.2} m  heading {:.3} deg  used {} gated {} refused {}{}   ",
                    n.nav.t_s,
                    rate,
                    p50 as f64 / 1e3,
                    sig[0],
                    sig[1],
                    sig[2],
                    sig[8].to_degrees(),
                    s.used,
                    s.gated,
                    s.refused + s.nav_refused,
                    if n.flags & m::NAV_DEGRADED != 0 {
                        "  DEGRADED"
                    } else {
                        ""
                    }
                );
                let _ = std::io::stderr().flush();
            }
            last_print = Instant::now();
        }
    }
    if !args.quiet {
        eprintln!();
    }
    drop(status);
    drop(nav);
    drop(watch);
    drop(children);
    if let Some(f) = failed {
        bail!("{f}");
    }
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        bail!(
            "stopped by a signal; the archive in {} is kept",
            archive.display()
        );
    }
    // The run's manifest (issue 14), so that report and export read only this run's files.
    let mut run = aidnav_core::manifest::Run::new("live", &args.output);
    run.setting("scenario", &args.scenario);
    let written: Vec<&str> = [
        "live-filter.csv",
        "filter.csv",
        "smoothed.csv",
        "innovations.csv",
        "summary.txt",
        "truth.csv",
    ]
    .into_iter()
    .filter(|n| args.output.join(n).is_file())
    .collect();
    run.finish(&written, &[])?;
    let v = crate::report::write_report(
        &args.output,
        &crate::report::Options {
            max_horizontal_sigma_m: None,
            max_rejection_rate: 0.05,
        },
    )?;
    println!(
        "wrote {}, {}, {} and {} ({} plots, verdict {})",
        args.output.join("live-filter.csv").display(),
        args.output.join("filter.csv").display(),
        args.output.join("smoothed.csv").display(),
        args.output.join("report.html").display(),
        v.plots,
        if v.ok { "GREEN" } else { "RED" }
    );
    Ok(ExitCode::SUCCESS)
}
