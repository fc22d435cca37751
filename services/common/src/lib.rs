//! What the four real-time services share: the iceoryx2 set-up of a process (configuration
//! loaded explicitly, prefix, dead-node clean-up, signal handling, the parent's death),
//! publishers and subscribers that number and check their messages and either wait for a full
//! subscriber (lossless) or count what they drop, wake-up events with an adaptive spin, the
//! end-of-mission rule with its named timeouts, logging, and the conversions between
//! `aidnav-core` types and `aidnav-ipc` messages with the checks that keep bad values out.

pub mod convert;
pub mod live_cdr;
pub mod mission;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use aidnav_ipc::{Header, Stream, Wake};
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::SignalHandlingMode;
use iceoryx2::prelude::{BackpressureStrategy, FileName, NodeName, SemanticString};
use iceoryx2::sample::Sample;
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::waitset::{WaitSet, WaitSetBuilder};

/// The iceoryx2 configuration built into the binaries (`config/iceoryx2.toml`).
pub const BUILTIN_ICEORYX2_CONFIG: &str = include_str!("../../../config/iceoryx2.toml");

/// Longest accepted duration or timeout of any option [s] (about 31.7 years; `simulate`
/// bounds a mission by its number of epochs instead, see the simulator).
pub const MAX_SECONDS: f64 = 1.0e9;

/// A duration option checked: finite, positive, at most [`MAX_SECONDS`]. The error names
/// the option.
pub fn seconds(option: &str, value: f64) -> Result<Duration> {
    if !(value.is_finite() && value > 0.0 && value <= MAX_SECONDS) {
        bail!("{option} must be a positive number of seconds up to {MAX_SECONDS:e}, got {value}");
    }
    Ok(Duration::from_secs_f64(value))
}

/// Options every service takes.
#[derive(Clone, Debug, clap::Args)]
pub struct CommonArgs {
    /// Name of the run: the services of one run talk on `aidnav/<RUN>/...`.
    #[arg(long, default_value = "default")]
    pub run: String,
    /// iceoryx2 file prefix (default: the configuration's, `aidnav_`). Tests give each run
    /// its own, so that runs never share or inherit resources.
    #[arg(long)]
    pub ipc_prefix: Option<String>,
    /// iceoryx2 configuration file (default: config/iceoryx2.toml as built in).
    #[arg(long)]
    pub iceoryx2_config: Option<PathBuf>,
    /// Poll the inputs in a busy loop instead of sleeping on a wake-up event (lowest latency,
    /// one core fully used).
    #[arg(long)]
    pub busy_poll: bool,
    /// Event-driven waits poll during this window before the next expected input [us] (an
    /// adaptive spin: sleep until shortly before the next IMU sample, spin only then); 0 turns
    /// it off (pure event wake-ups).
    #[arg(long, default_value_t = 1500.0)]
    pub spin_window_us: f64,
    /// Lossless streams: a publisher whose subscriber has a full buffer waits until it has room
    /// (up to --stall-timeout-s) instead of dropping the sample for it. For sources that can
    /// wait (the simulator in fast and lock-step modes); real sensors cannot, and then every
    /// dropped sample is counted.
    #[arg(long)]
    pub back_pressure: bool,
    /// With --back-pressure: a subscriber that takes nothing for this long is given up (the
    /// sample is lost for it, loudly) [s].
    #[arg(long, default_value_t = 10.0)]
    pub stall_timeout_s: f64,
    /// Run the processing thread under SCHED_FIFO at this priority (1-99) and lock the
    /// process's memory; where the system refuses, the process says so and runs on.
    #[arg(long)]
    pub rt_priority: Option<i32>,
    /// Process id of the supervisor that started this process (`aidnav live` sets it): when it
    /// is gone, this process stops (besides the parent-death signal, which covers a parent
    /// that dies later than this process's start).
    #[arg(long, hide = true)]
    pub parent_pid: Option<u32>,
}

impl Default for CommonArgs {
    fn default() -> Self {
        Self {
            run: "default".into(),
            ipc_prefix: None,
            iceoryx2_config: None,
            busy_poll: false,
            spin_window_us: 1500.0,
            back_pressure: false,
            stall_timeout_s: 10.0,
            rt_priority: None,
            parent_pid: None,
        }
    }
}

impl CommonArgs {
    /// Check every value (run name, prefix, configuration file, timeouts) without starting
    /// anything.
    pub fn check(&self) -> Result<()> {
        service_name_ok(&self.run)?;
        load_config(self.iceoryx2_config.as_deref(), self.ipc_prefix.as_deref())?;
        seconds("--stall-timeout-s", self.stall_timeout_s)?;
        if !(self.spin_window_us.is_finite() && (0.0..=1.0e6).contains(&self.spin_window_us)) {
            bail!(
                "--spin-window-us must be between 0 and 1e6 microseconds, got {}",
                self.spin_window_us
            );
        }
        if let Some(p) = self.rt_priority
            && !(1..=99).contains(&p)
        {
            bail!("--rt-priority must be between 1 and 99, got {p}");
        }
        Ok(())
    }

    /// The options as command-line arguments (each value attached with `=`, so that values
    /// that start with `-` reach the child intact).
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = vec![format!("--run={}", self.run)];
        if let Some(p) = &self.ipc_prefix {
            v.push(format!("--ipc-prefix={p}"));
        }
        if let Some(c) = &self.iceoryx2_config {
            v.push(format!("--iceoryx2-config={}", c.display()));
        }
        if self.busy_poll {
            v.push("--busy-poll".into());
        }
        v.push(format!("--spin-window-us={}", self.spin_window_us));
        if self.back_pressure {
            v.push("--back-pressure".into());
        }
        v.push(format!("--stall-timeout-s={}", self.stall_timeout_s));
        if let Some(p) = self.rt_priority {
            v.push(format!("--rt-priority={p}"));
        }
        if let Some(p) = self.parent_pid {
            v.push(format!("--parent-pid={p}"));
        }
        v
    }
}

fn service_name_ok(run: &str) -> Result<()> {
    if run.is_empty() || run.contains('/') || run.len() > 64 {
        bail!("--run must be a non-empty name of at most 64 characters without '/', got {run:?}");
    }
    aidnav_ipc::service_name(run, "imu").map_err(|e| anyhow!("--run {run:?}: {e}"))?;
    Ok(())
}

/// Monotonic clock [ns] (CLOCK_MONOTONIC: the same clock in every process of the machine).
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// The log filter without `--log` or `RUST_LOG`: our lines from `info` on; iceoryx2's own
/// (target `iceoryx2_bb_loggers`) off, since every failure it reports reaches the user once,
/// as our error (`--log info,iceoryx2_bb_loggers=warn` shows them).
pub const DEFAULT_LOG: &str = "info,iceoryx2_bb_loggers=off";

/// Set up logging: the filter from `level` (a `tracing` filter such as `info` or
/// `aidnav_service_aiding=debug`), else `RUST_LOG`, else [`DEFAULT_LOG`]. Every line goes to
/// stderr whole, under the process's span (see [`process_span`]).
pub fn init_logging(level: Option<&str>) -> Result<()> {
    let (filter, _) = log_filter(level)?;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(false)
        .try_init();
    Ok(())
}

/// How a process starting beside a mission learns the strapdown's state: the newest
/// navigation state it has published, polled every 2 ms, until `decide` gives an answer for
/// it. An error when a signal stops the process first, or when no strapdown answered within
/// `timeout` (`--startup-timeout-s`).
pub fn strapdown_answer<T>(
    ctx: &Ctx,
    nav: &mut Sub<aidnav_ipc::NavigationState>,
    timeout: Duration,
    mut decide: impl FnMut(&aidnav_ipc::NavigationState) -> Option<T>,
) -> Result<T> {
    let t0 = Instant::now();
    loop {
        let mut latest = None;
        while let Some(r) = nav.receive()? {
            latest = Some(*r);
        }
        if let Some(answer) = latest.as_ref().and_then(&mut decide) {
            return Ok(answer);
        }
        if ctx.stopping() {
            bail!("stopped by a signal before the start");
        }
        if t0.elapsed() > timeout {
            bail!(
                "no strapdown process answered within {} s (--startup-timeout-s)",
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The options of a process that reads a mission's scenario and writes into a directory (the
/// aiding and the smoother process): its connection to the run, the scenario, the directory.
#[derive(Clone, Debug, clap::Args)]
pub struct MissionArgs {
    /// Connection to the run.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Scenario (file or ready-made name): the sensor and error models and the [estimator]
    /// settings, as `aidnav estimate` takes them from a dataset (the smoother also writes the
    /// archive's dataset header from it).
    #[arg(long)]
    pub scenario: String,
    /// Output directory: live-filter.csv and live-summary.txt (aiding); archive/ and the
    /// after-mission results (smoother).
    #[arg(short, long)]
    pub output: PathBuf,
}

impl MissionArgs {
    /// Check the connection options and load the scenario and its estimator setup.
    pub fn check(&self) -> Result<(aidnav_core::offline::Loaded, aidnav_core::offline::Setup)> {
        self.common.check()?;
        let loaded = aidnav_core::offline::load(&self.scenario)?;
        let setup = aidnav_core::offline::setup_loaded(&loaded)?;
        Ok((loaded, setup))
    }

    /// The options as command-line arguments.
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = self.common.to_argv();
        v.extend([
            format!("--scenario={}", self.scenario),
            format!("--output={}", self.output.display()),
        ]);
        v
    }
}

/// The filter of `--log`, else `RUST_LOG`, else [`DEFAULT_LOG`], and the text it was made from;
/// a bad one is an error naming where it came from.
fn log_filter(level: Option<&str>) -> Result<(tracing_subscriber::EnvFilter, String)> {
    use tracing_subscriber::EnvFilter;
    Ok(match level {
        Some(l) => (
            EnvFilter::try_new(l).map_err(|e| anyhow!("--log {l:?}: {e}"))?,
            l.to_owned(),
        ),
        None => match std::env::var("RUST_LOG") {
            Ok(v) if !v.is_empty() => (
                EnvFilter::try_new(&v).map_err(|e| anyhow!("RUST_LOG={v:?}: {e}"))?,
                v,
            ),
            _ => (EnvFilter::new(DEFAULT_LOG), DEFAULT_LOG.to_owned()),
        },
    })
}

/// Logging for the one-shot commands (`aidnav estimate`, `import`, ...): each event one line
/// `aidnav: <level>: <message>` on stderr, without time stamps (a person reads these, and
/// tests compare them); the same filter rules as [`init_logging`].
///
/// A filter of target rules only (`RUST_LOG=aidnav_service_aiding=debug`) turns every other
/// target off; the command's own warnings (about the user's data) are then kept at `warn`
/// unless the filter names `aidnav` itself or is `off`.
pub fn init_cli_logging(level: Option<&str>) -> Result<()> {
    let (mut filter, text) = log_filter(level)?;
    let directives: Vec<&str> = text
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .collect();
    let targets_only = !directives.is_empty() && directives.iter().all(|d| d.contains('='));
    let names_us = directives
        .iter()
        .any(|d| d.starts_with("aidnav=") || d.starts_with("aidnav::"));
    if targets_only && !names_us {
        filter = filter.add_directive("aidnav=warn".parse().expect("a valid directive"));
    }
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .event_format(CliFormat)
        .try_init();
    Ok(())
}

/// The one-line format of [`init_cli_logging`].
struct CliFormat;

impl<S, N> tracing_subscriber::fmt::FormatEvent<S, N> for CliFormat
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    N: for<'a> tracing_subscriber::fmt::FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &tracing_subscriber::fmt::FmtContext<'_, S, N>,
        mut w: tracing_subscriber::fmt::format::Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> std::fmt::Result {
        let level = match *event.metadata().level() {
            tracing::Level::ERROR => "error",
            tracing::Level::WARN => "warning",
            tracing::Level::INFO => "info",
            tracing::Level::DEBUG => "debug",
            tracing::Level::TRACE => "trace",
        };
        write!(w, "aidnav: {level}: ")?;
        tracing_subscriber::fmt::FormatFields::format_fields(ctx, w.by_ref(), event)?;
        writeln!(w)
    }
}

/// The span every line of a service carries: `aidnav <name>`.
pub fn process_span(name: &'static str) -> tracing::Span {
    match name {
        "simulator" => tracing::info_span!("simulator"),
        "strapdown" => tracing::info_span!("strapdown"),
        "aiding" => tracing::info_span!("aiding"),
        "smoother" => tracing::info_span!("smoother"),
        "foxglove" => tracing::info_span!("foxglove"),
        "live" => tracing::info_span!("live"),
        _ => tracing::info_span!("service"),
    }
}

/// The `main` of an `aidnav-<name>` binary: the process's own arguments (`$krate::Args`, with
/// its connection options at `common`, or at the path given third), `--log`, then [`service_main`] around `$krate::run`. One definition,
/// so that the five binaries cannot drift apart.
#[macro_export]
macro_rules! service_binary {
    ($name:literal, $krate:ident) => {
        $crate::service_binary!($name, $krate, common);
    };
    ($name:literal, $krate:ident, $($common:ident).+) => {
        #[derive(Debug, clap::Parser)]
        #[command(about = concat!("aidnav ", $name, " process (see aidnav service ", $name, " --help)"))]
        struct Cli {
            #[command(flatten)]
            args: $krate::Args,
            /// Log filter (a tracing filter: info, debug, ...); default RUST_LOG, else info.
            #[arg(long)]
            log: Option<String>,
        }

        fn main() -> std::process::ExitCode {
            let cli = <Cli as clap::Parser>::parse();
            $crate::service_main($name, &cli.args.$($common).+, cli.log.as_deref(), |stop| {
                $krate::run(&cli.args, stop)
            })
        }
    };
}

/// The frame of every service process (`aidnav service <name>` and the `aidnav-<name>`
/// binaries): SIGINT/SIGTERM flag first, the parent-death signal, logging, the process's span;
/// then `run`. On success the summary is printed on stdout as one JSON line
/// (`{"process": NAME, "summary": {...}}`, what `aidnav live` reads); an error is one line on
/// stderr and exit code 2.
pub fn service_main<S: serde::Serialize>(
    name: &'static str,
    common: &CommonArgs,
    log: Option<&str>,
    run: impl FnOnce(Arc<AtomicBool>) -> Result<S>,
) -> std::process::ExitCode {
    let result = (|| -> Result<S> {
        let stop = install_signal_flag()?;
        init_logging(log)?;
        die_with_parent(common.parent_pid, &stop)?;
        let _span = process_span(name).entered();
        run(stop)
    })();
    match result {
        Ok(s) => {
            let line = serde_json::json!({ "process": name, "summary": s });
            // A supervisor that died has closed the pipe: nothing to tell then.
            use std::io::Write as _;
            let _ = writeln!(std::io::stdout(), "{line}");
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            let _span = process_span(name).entered();
            tracing::error!("{e:#}");
            if !tracing::dispatcher::has_been_set() {
                eprintln!("aidnav {name}: error: {e:#}");
            }
            std::process::ExitCode::from(2)
        }
    }
}

/// Load the iceoryx2 configuration: `path`, or the built-in one; then the prefix.
pub fn load_config(path: Option<&std::path::Path>, prefix: Option<&str>) -> Result<Config> {
    let (name, text) = match path {
        Some(p) => (
            p.display().to_string(),
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        ),
        None => (
            "built-in config/iceoryx2.toml".to_owned(),
            BUILTIN_ICEORYX2_CONFIG.to_owned(),
        ),
    };
    let mut config: Config =
        toml::from_str(&text).map_err(|e| anyhow!("{name}: {}", e.to_string().trim_end()))?;
    if let Some(p) = prefix {
        config.global.prefix = FileName::new(p.as_bytes())
            .map_err(|e| anyhow!("--ipc-prefix {p:?} is not a valid file-name prefix: {e:?}"))?;
    }
    Ok(config)
}

/// One process's connection to a run.
pub struct Ctx {
    /// The iceoryx2 node.
    pub node: Node<ipc::Service>,
    /// The run name.
    pub run: String,
    /// Set by SIGINT/SIGTERM (and so by the parent-death signal).
    pub stop: Arc<AtomicBool>,
    /// Busy polling instead of waiting on events.
    pub busy_poll: bool,
    config: Config,
    args: CommonArgs,
}

impl std::fmt::Debug for Ctx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ctx").field("run", &self.run).finish()
    }
}

/// Install the SIGINT/SIGTERM flag. Done first thing in every process: iceoryx2 would install
/// its own handler only at the first wait, and before that a SIGTERM would kill the process
/// and leave its resources behind.
pub fn install_signal_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }
    Ok(stop)
}

/// Ask the kernel to send this process SIGTERM when its parent ends (by any signal, kill -9
/// included), which the signal flag turns into a clean stop. Called after
/// [`install_signal_flag`]. When `parent` is given and is already gone (it died before this
/// call), the flag is set at once.
pub fn die_with_parent(parent: Option<u32>, stop: &AtomicBool) -> Result<()> {
    rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
        .context("setting the parent-death signal")?;
    if parent_gone(parent) {
        stop.store(true, Ordering::Relaxed);
    }
    Ok(())
}

fn parent_gone(parent: Option<u32>) -> bool {
    parent.is_some_and(|p| {
        rustix::process::getppid().map(|pid| pid.as_raw_nonzero().get() as u32) != Some(p)
    })
}

impl Ctx {
    /// Connect process `name` to the run of `args`; the node removes the resources of dead
    /// nodes as it is created.
    /// Join run `run` under the iceoryx2 prefix `prefix` as process `name`, with the default
    /// options and no stop flag: a test rig, a benchmark or a tool beside a running mission.
    pub fn join(name: &str, run: &str, prefix: &str) -> Result<Self> {
        let args = CommonArgs {
            run: run.to_owned(),
            ipc_prefix: Some(prefix.to_owned()),
            ..Default::default()
        };
        Self::new(name, &args, Arc::new(AtomicBool::new(false)))
    }

    pub fn new(name: &str, args: &CommonArgs, stop: Arc<AtomicBool>) -> Result<Self> {
        args.check()?;
        let config = load_config(args.iceoryx2_config.as_deref(), args.ipc_prefix.as_deref())?;
        let node_name = NodeName::new(&format!("aidnav-{name}"))
            .map_err(|e| anyhow!("node name {name}: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("creating the iceoryx2 node: {e:?}"))?;
        // Also explicitly (the configuration may have turned it off).
        node.try_cleanup_dead_nodes();
        Ok(Self {
            node,
            run: args.run.clone(),
            stop,
            busy_poll: args.busy_poll,
            config,
            args: args.clone(),
        })
    }

    /// Whether SIGINT/SIGTERM arrived or the supervisor is gone.
    pub fn stopping(&self) -> bool {
        if self.stop.load(Ordering::Relaxed) {
            return true;
        }
        if parent_gone(self.args.parent_pid) {
            self.stop.store(true, Ordering::Relaxed);
            return true;
        }
        false
    }

    /// Real-time scheduling as `--rt-priority` asks; what the system refuses is logged.
    pub fn realtime(&self) -> RealTime {
        let Some(p) = self.args.rt_priority else {
            return RealTime::default();
        };
        let fifo = aidnav_ipc::os::set_fifo(p);
        let lock = aidnav_ipc::os::lock_memory();
        match &fifo {
            Ok(()) => tracing::info!("SCHED_FIFO priority {p}"),
            Err(e) => tracing::warn!("SCHED_FIFO priority {p} refused by the system: {e}"),
        }
        match &lock {
            Ok(()) => tracing::info!("memory locked (mlockall)"),
            Err(e) => tracing::warn!("memory locking refused by the system: {e}"),
        }
        RealTime {
            fifo: fifo.is_ok(),
            locked: lock.is_ok(),
        }
    }

    /// A publisher of stream `T`: lossless (waits for a full subscriber, up to the stall
    /// timeout) with `--back-pressure`, else dropping and counting what a full subscriber
    /// cannot take.
    pub fn publisher<T: Stream>(&self) -> Result<Pub<T>> {
        let f = aidnav_ipc::open::<T>(&self.node, &self.run)?;
        let dropped = Arc::new(AtomicU64::new(0));
        let stalled = Arc::new(AtomicU64::new(0));
        let builder = f.publisher_builder().max_loaned_samples(4);
        let lossless = self.args.back_pressure && !T::QOS.safe_overflow;
        let p = if lossless {
            let stop = Arc::clone(&self.stop);
            let stall = Duration::from_secs_f64(self.args.stall_timeout_s);
            let config = self.config.clone();
            let (dropped, stalled) = (Arc::clone(&dropped), Arc::clone(&stalled));
            let last_cleanup = std::cell::Cell::new(Duration::ZERO);
            // Subscribers given up on, and when: their samples are dropped (and counted) at
            // once for one stall period, then waited for again.
            let given_up = std::cell::RefCell::new(HashMap::<u128, Instant>::new());
            builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &BackpressureInfo| {
                    if stop.load(Ordering::Relaxed) {
                        return BackpressureAction::DiscardDataAndFail;
                    }
                    let mut g = given_up.borrow_mut();
                    if let Some(t) = g.get(&info.receiver_port_id) {
                        if t.elapsed() < stall {
                            dropped.fetch_add(1, Ordering::Relaxed);
                            return BackpressureAction::DiscardData;
                        }
                        g.remove(&info.receiver_port_id);
                    }
                    if info.elapsed_time > stall {
                        g.insert(info.receiver_port_id, Instant::now());
                        stalled.fetch_add(1, Ordering::Relaxed);
                        dropped.fetch_add(1, Ordering::Relaxed);
                        tracing::error!(
                            "{}: a subscriber took nothing for {} s (--stall-timeout-s): its samples are lost until it takes again",
                            T::SERVICE,
                            stall.as_secs_f64()
                        );
                        return BackpressureAction::DiscardData;
                    }
                    // A subscriber killed with -9 keeps its full buffer until its node is
                    // cleaned up: do that now and then while waiting.
                    if info.elapsed_time > last_cleanup.get() + Duration::from_millis(500) {
                        last_cleanup.set(info.elapsed_time);
                        cleanup_dead_nodes(&config);
                    }
                    BackpressureAction::Retry
                })
                .create()
        } else {
            let dropped = Arc::clone(&dropped);
            builder
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .set_backpressure_handler(move |_: &BackpressureInfo| {
                    dropped.fetch_add(1, Ordering::Relaxed);
                    BackpressureAction::DiscardData
                })
                .create()
        }
        .map_err(|e| anyhow!("publisher of {}: {e:?}", T::SERVICE))?;
        Ok(Pub {
            port: p,
            seq: 0,
            dropped,
            stalled,
            lossless,
            _factory: f,
        })
    }

    /// Subscribers of the three aiding streams (what the filter and the archive both take).
    pub fn aiding_subscribers(&self) -> Result<AidingSubs> {
        Ok(AidingSubs {
            pos: self.subscriber()?,
            scalar: self.subscriber()?,
            dvl: self.subscriber()?,
        })
    }

    /// A subscriber of stream `T`, asking for the stream's whole history: samples sent before
    /// this subscriber's connection was set up (at the publisher's next send or connection
    /// update) still arrive.
    pub fn subscriber<T: Stream>(&self) -> Result<Sub<T>> {
        let f = aidnav_ipc::open::<T>(&self.node, &self.run)?;
        let q = T::QOS;
        let s = f
            .subscriber_builder()
            .buffer_size(q.buffer)
            .history_request(q.history)
            .create()
            .map_err(|e| anyhow!("subscriber of {}: {e:?}", T::SERVICE))?;
        Ok(Sub {
            port: s,
            last: HashMap::new(),
            stats: SubStats::default(),
            max_seq: None,
            _factory: f,
        })
    }

    /// A notifier of `who`'s wake-up event.
    pub fn waker(&self, who: Wake) -> Result<Waker> {
        let f = aidnav_ipc::open_wake(&self.node, &self.run, who)?;
        let n = f
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("notifier of {}: {e:?}", who.service()))?;
        Ok(Waker {
            port: n,
            _factory: f,
        })
    }

    /// This process's wake-up: a listener on its own event, in a WaitSet.
    pub fn waiter(&self, me: Wake) -> Result<Waiter> {
        let f = aidnav_ipc::open_wake(&self.node, &self.run, me)?;
        let listener = f
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("listener of {}: {e:?}", me.service()))?;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("waitset: {e:?}"))?;
        Ok(Waiter {
            listener,
            waitset,
            busy: self.busy_poll,
            window: Duration::from_secs_f64(self.args.spin_window_us * 1e-6),
            expect: None,
            _factory: f,
        })
    }
}

/// What `--rt-priority` obtained.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RealTime {
    /// SCHED_FIFO in force.
    pub fifo: bool,
    /// Memory locked.
    pub locked: bool,
}

fn cleanup_dead_nodes(config: &Config) {
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(dead) = state {
            let _ = dead.try_remove_stale_resources();
        }
        iceoryx2::prelude::CallbackProgression::Continue
    });
}

/// A publisher that numbers its messages and writes them in place.
pub struct Pub<T: Stream> {
    port: Publisher<ipc::Service, T, ()>,
    seq: u64,
    dropped: Arc<AtomicU64>,
    stalled: Arc<AtomicU64>,
    lossless: bool,
    _factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
}

impl<T: Stream> std::fmt::Debug for Pub<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Pub({}, seq {})", T::SERVICE, self.seq)
    }
}

impl<T: Stream> Pub<T> {
    /// Write the next message in place (`write` fills a zeroed message in the shared memory;
    /// the sequence number is set after it) and send it; returns its sequence number. With
    /// back-pressure a full subscriber is waited for; one that stays full past the stall
    /// timeout is an error (the message reached the others).
    pub fn send_with(&mut self, write: impl FnOnce(&mut T)) -> Result<u64> {
        let seq = self.seq;
        let sample = aidnav_ipc::loan_in_place(&self.port, |m| {
            write(m);
            m.header_mut().seq = seq;
        })
        .map_err(|e| anyhow!("loan on {}: {e:?}", T::SERVICE))?;
        self.seq += 1;
        match sample.send() {
            Ok(_) => Ok(seq),
            Err(SendError::UnableToDeliver) => Err(anyhow!(
                "{}: stopped by a signal while a subscriber was full (message {seq})",
                T::SERVICE
            )),
            Err(e) => Err(anyhow!("send on {}: {e:?}", T::SERVICE)),
        }
    }

    /// Send a copy of `msg` with the next sequence number (tests and tools; the services
    /// write in place with [`Pub::send_with`]).
    pub fn send(&mut self, msg: T) -> Result<u64> {
        self.send_with(|m| *m = msg)
    }

    /// Count a message without sending it: a simulator resuming a running mission numbers on
    /// from where its killed predecessor stopped, so the stream's numbers stay those of one run.
    pub fn skip(&mut self) {
        self.seq += 1;
    }

    /// The sequence number the next message will get.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Send `msg` exactly as it is (tests of bad input use this to send repeated or
    /// out-of-order sequence numbers).
    pub fn send_raw(&mut self, msg: T) -> Result<()> {
        self.port
            .send_copy(msg)
            .map_err(|e| anyhow!("send on {}: {e:?}", T::SERVICE))?;
        Ok(())
    }

    /// Messages not delivered to a full subscriber (without back-pressure, or with it to a
    /// subscriber given up after the stall timeout).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Times a subscriber was given up after the stall timeout.
    pub fn stalls(&self) -> u64 {
        self.stalled.load(Ordering::Relaxed)
    }

    /// Whether this publisher waits for full subscribers.
    pub fn lossless(&self) -> bool {
        self.lossless
    }

    /// Take note of new or gone subscribers now (a new subscriber gets the stream's history
    /// only when the publisher does this, which sending also does): processes call it in
    /// their idle loop so that a late or restarted subscriber gets the latest samples even when
    /// nothing new is sent.
    pub fn update_connections(&self) {
        let _ = self.port.update_connections();
    }

    /// Number of connected subscribers.
    pub fn subscribers(&self) -> usize {
        let _ = self.port.update_connections();
        self._factory.dynamic_config().number_of_subscribers()
    }
}

/// What a subscriber saw of its stream's sequence numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SubStats {
    /// Messages delivered.
    pub delivered: u64,
    /// Messages missing (sequence jumps).
    pub lost: u64,
    /// Jumps seen.
    pub gaps: u64,
    /// Messages refused: sequence number not after the previous one of the same publisher.
    pub out_of_order: u64,
    /// Publishers seen (a restarted producer is a new publisher; a resuming simulator numbers
    /// on from its predecessor, and a jump across the restart is counted in `lost`).
    pub publishers: u64,
}

/// One received message, read in place in the shared memory (dereferences to the message),
/// with what its sequence number says.
pub struct Received<T: Stream> {
    sample: Sample<ipc::Service, T, ()>,
    /// Messages lost just before it (from the same publisher, or across a restarted source's
    /// numbering).
    pub lost_before: u64,
    /// The first message of a publisher this subscriber had not seen.
    pub new_publisher: bool,
}

impl<T: Stream> std::ops::Deref for Received<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Stream> std::fmt::Debug for Received<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Received({:?})", self.header())
    }
}

/// The aiding streams: position fixes, scalar measurements (depth, height, heading, ZUPT, range,
/// NHC, odometer, ZARU) and vector measurements (DVL, GNSS velocity).
#[derive(Debug)]
pub struct AidingSubs {
    /// `aiding/position`.
    pub pos: Sub<aidnav_ipc::PositionFix>,
    /// `aiding/scalar`.
    pub scalar: Sub<aidnav_ipc::ScalarMeasurement>,
    /// `aiding/dvl`.
    pub dvl: Sub<aidnav_ipc::VectorMeasurement>,
}

impl AidingSubs {
    /// The three streams, for a [`StartGate`].
    pub fn all(&self) -> [&dyn Publishers; 3] {
        [&self.pos, &self.scalar, &self.dvl]
    }
    /// Messages lost on the three streams.
    pub fn lost(&self) -> u64 {
        self.pos.stats.lost + self.scalar.stats.lost + self.dvl.stats.lost
    }
    /// Messages refused as out of order on the three streams.
    pub fn out_of_order(&self) -> u64 {
        self.pos.stats.out_of_order + self.scalar.stats.out_of_order + self.dvl.stats.out_of_order
    }
}

/// A subscriber that checks sequence numbers per publisher.
pub struct Sub<T: Stream> {
    port: Subscriber<ipc::Service, T, ()>,
    last: HashMap<u128, Header>,
    /// Statistics.
    pub stats: SubStats,
    max_seq: Option<u64>,
    _factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
}

impl<T: Stream> std::fmt::Debug for Sub<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Sub({}, {:?})", T::SERVICE, self.stats)
    }
}

impl<T: Stream> Sub<T> {
    /// The next message in order; repeated or out-of-order sequence numbers are refused and
    /// counted, never returned.
    pub fn receive(&mut self) -> Result<Option<Received<T>>> {
        loop {
            let Some(sample) = self
                .port
                .receive()
                .map_err(|e| anyhow!("receive on {}: {e:?}", T::SERVICE))?
            else {
                return Ok(None);
            };
            let origin = sample.header().publisher_id().value();
            let h = *sample.payload().header();
            let (lost_before, new_publisher) = match self.last.get(&origin) {
                None => {
                    self.stats.publishers += 1;
                    // A source restarted mid-stream numbers on from where its predecessor
                    // stopped (`Pub::skip`): a first number beyond the next expected one is
                    // loss across the restart. One at or below the highest seen is a producer
                    // with its own numbering (a second source, a test rig): not loss.
                    let lost = match self.max_seq {
                        Some(m) if h.seq > m + 1 => h.seq - m - 1,
                        _ => 0,
                    };
                    (lost, true)
                }
                Some(prev) => match prev.gap_to(&h) {
                    None => {
                        self.stats.out_of_order += 1;
                        continue;
                    }
                    Some(g) => (g, false),
                },
            };
            if lost_before > 0 {
                self.stats.gaps += 1;
                self.stats.lost += lost_before;
            }
            self.last.insert(origin, h);
            self.max_seq = Some(self.max_seq.map_or(h.seq, |m| m.max(h.seq)));
            self.stats.delivered += 1;
            return Ok(Some(Received {
                sample,
                lost_before,
                new_publisher,
            }));
        }
    }

    /// Publishers connected to the stream now (any process, this one's own too).
    pub fn publishers(&self) -> usize {
        self._factory.dynamic_config().number_of_publishers()
    }

    /// Set up the connections to the stream's publishers now (a read does this too): a
    /// publisher that appeared since the last read or connect is connected, and from then on
    /// waits for this subscriber (lossless streams) instead of dropping what does not fit.
    pub fn connect(&self) -> Result<()> {
        self.port
            .update_connections()
            .map_err(|e| anyhow!("connecting to the publishers of {}: {e:?}", T::SERVICE))
    }

    /// Receive up to [`PER_PASS`] messages and give each to `f`; returns how many, and whether
    /// the limit stopped it (something may still wait: the caller's loop comes back without
    /// sleeping).
    pub fn take_pass(
        &mut self,
        mut f: impl FnMut(&Received<T>) -> Result<()>,
    ) -> Result<(u64, bool)> {
        let mut n = 0;
        while n < PER_PASS as u64 {
            match self.receive()? {
                Some(r) => {
                    f(&r)?;
                    n += 1;
                }
                None => return Ok((n, false)),
            }
        }
        Ok((n, true))
    }

    /// The highest sequence number received from any publisher (a stream's numbers go on
    /// across a restarted source, see [`Pub::skip`]).
    pub fn max_seq(&self) -> Option<u64> {
        self.max_seq
    }

    /// Receive and drop everything waiting (a subscriber must keep up even with what it does
    /// not need: a lossless publisher would wait for it).
    pub fn drain(&mut self) -> Result<u64> {
        let mut n = 0;
        while self.receive()?.is_some() {
            n += 1;
        }
        Ok(n)
    }
}

/// Messages a consumer takes from one stream in one pass of its loop before it turns to its
/// other streams. A stream that always has something waiting (the IMU at a high speed, when
/// this reader is the slowest) would otherwise keep the loop from ever reading the others,
/// and a subscriber that has not read since a publisher appeared is not yet a connected
/// receiver: iceoryx2 drops what does not fit its buffer without calling the publisher's
/// back-pressure handler (services/README.md), so the loss shows only as a gap.
pub const PER_PASS: usize = 256;

/// A stream a process takes, as far as its start needs: whether it has a publisher yet, and
/// setting up the connections to the publishers it has (see [`StartGate`]).
pub trait Publishers {
    /// The stream's service name.
    fn stream(&self) -> &'static str;
    /// Publishers of the stream now (dead ones count until cleaned up).
    fn publishers(&self) -> usize;
    /// Connect to every publisher the stream has now.
    fn connect(&self) -> Result<()>;
}

impl<T: Stream> Publishers for Sub<T> {
    fn stream(&self) -> &'static str {
        T::SERVICE
    }
    fn publishers(&self) -> usize {
        Sub::publishers(self)
    }
    fn connect(&self) -> Result<()> {
        Sub::connect(self)
    }
}

/// A stream watched without a subscriber: the IMU stream, whose subscribers the simulator
/// counts before it starts, gets its subscriber only once its publisher exists (a subscriber
/// created then is connected at once).
pub struct Probe<T: Stream> {
    factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
}

impl<T: Stream> std::fmt::Debug for Probe<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Probe({})", T::SERVICE)
    }
}

impl<T: Stream> Publishers for Probe<T> {
    fn stream(&self) -> &'static str {
        T::SERVICE
    }
    fn publishers(&self) -> usize {
        self.factory.dynamic_config().number_of_publishers()
    }
    fn connect(&self) -> Result<()> {
        Ok(())
    }
}

impl Ctx {
    /// A [`Probe`] of stream `T`.
    pub fn probe<T: Stream>(&self) -> Result<Probe<T>> {
        Ok(Probe {
            factory: aidnav_ipc::open::<T>(&self.node, &self.run)?,
        })
    }
}

/// The start of a pipeline process's IMU subscriber, asked at every pass of its loop (which
/// reads its other streams all along, so that a long wait before the mission fills no
/// buffer). The simulator starts when it counts the pipeline's IMU readers, and a subscriber
/// not yet connected to a publisher loses what does not fit its buffer without the publisher
/// waiting ([`PER_PASS`]): so a process creates its IMU subscriber only once the IMU stream
/// has its publisher (a subscriber created then is connected at once) and every other stream
/// it takes has one too, or `timeout` has passed since the process started (then it goes
/// on without the missing ones, with a warning).
#[derive(Debug)]
pub struct StartGate {
    t0: Instant,
    timeout: Option<Duration>,
    told: bool,
}

impl StartGate {
    /// A gate that waits `timeout` at the most for the streams a process wants (`None`: for
    /// ever), counted from now.
    pub fn new(timeout: Option<Duration>) -> Self {
        Self {
            t0: Instant::now(),
            timeout,
            told: false,
        }
    }

    /// Whether the IMU subscriber may be created now: every stream of `required` has a
    /// publisher, and every stream of `wanted` has one or the timeout has passed. When it
    /// says yes it has connected to the publishers of them all.
    pub fn open(
        &mut self,
        required: &[&dyn Publishers],
        wanted: &[&dyn Publishers],
    ) -> Result<bool> {
        let missing = |streams: &[&dyn Publishers]| -> Vec<&'static str> {
            streams
                .iter()
                .filter(|s| s.publishers() == 0)
                .map(|s| s.stream())
                .collect()
        };
        let (req, want) = (missing(required), missing(wanted));
        let late = self.timeout.is_some_and(|t| self.t0.elapsed() > t);
        if !req.is_empty() || (!want.is_empty() && !late) {
            if !self.told && self.t0.elapsed() > Duration::from_secs(1) {
                let mut all = req.clone();
                all.extend(&want);
                tracing::info!("waiting for publishers of {}", all.join(", "));
                self.told = true;
            }
            return Ok(false);
        }
        if !want.is_empty() {
            tracing::warn!(
                "no publisher of {} after {:.1} s (--startup-timeout-s): going on without; \
                 what such a publisher sends before this process next reads the stream is lost \
                 once the buffer is full, and counted as a gap",
                want.join(", "),
                self.t0.elapsed().as_secs_f64()
            );
        }
        for s in required.iter().chain(wanted) {
            s.connect()?;
        }
        Ok(true)
    }
}

/// A notifier of another process's wake-up event.
pub struct Waker {
    port: Notifier<ipc::Service>,
    _factory: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

impl std::fmt::Debug for Waker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Waker")
    }
}

impl Waker {
    /// Wake the process (a lost notification only delays it to its next timeout).
    pub fn wake(&self) {
        let _ = self.port.notify();
    }
}

/// This process's wait: on its wake-up event (WaitSet), with an adaptive spin before the next
/// expected input, or busy polling.
pub struct Waiter {
    listener: Listener<ipc::Service>,
    waitset: WaitSet<ipc::Service>,
    busy: bool,
    window: Duration,
    expect: Option<Instant>,
    _factory: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

impl std::fmt::Debug for Waiter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Waiter(busy: {})", self.busy)
    }
}

impl Waiter {
    /// The next input is expected at `at`: the waits from `at - window` on poll instead of
    /// sleeping (the sleeping thread is already awake when the input comes), until an input
    /// arrives and the next expectation is set (or `at + window` passed).
    pub fn expect(&mut self, at: Option<Instant>) {
        self.expect = at;
    }

    /// Wait until woken or `timeout` passed (busy polling or inside the spin window: return
    /// at once). Pending notifications are drained, so that the next wait sleeps again.
    pub fn wait(&self, timeout: Duration) {
        if self.busy {
            std::hint::spin_loop();
            let _ = self.listener.try_wait(|_| {});
            return;
        }
        let mut timeout = timeout;
        if let Some(at) = self.expect
            && !self.window.is_zero()
        {
            let now = Instant::now();
            let open = at.checked_sub(self.window).unwrap_or(at);
            if now >= open && now <= at + self.window {
                // Yield rather than spin: a spinning process that shares its CPU with the
                // one about to send (the scheduler may put both there) would hold the sender
                // off until the load balancer moves one of them, a millisecond or more.
                std::thread::yield_now();
                let _ = self.listener.try_wait(|_| {});
                return;
            }
            if now < open {
                timeout = timeout.min(open - now);
            }
        }
        let Ok(guard) = self.waitset.attach_notification(&self.listener) else {
            let _ = self.listener.timed_wait(|_| {}, timeout);
            return;
        };
        let _ = self.waitset.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&guard) {
                    let _ = self.listener.try_wait(|_| {});
                }
                iceoryx2::prelude::CallbackProgression::Continue
            },
            timeout,
        );
        drop(guard);
    }
}

/// When the next sample of a periodic input is due, from the arrival times of the last ones
/// (a running mean of the interval): what the adaptive spin of [`Waiter::expect`] needs.
#[derive(Clone, Copy, Debug, Default)]
pub struct Cadence {
    last: Option<Instant>,
    interval_s: Option<f64>,
}

impl Cadence {
    /// An input arrived now.
    pub fn arrived(&mut self, now: Instant) {
        if let Some(prev) = self.last {
            let dt = (now - prev).as_secs_f64();
            // Bursts (several samples in one wake-up) do not shorten the estimate below the
            // period; a long gap (a stall) is not taken as the period either.
            if dt > 1e-4 && dt < 1.0 {
                self.interval_s = Some(match self.interval_s {
                    None => dt,
                    Some(m) => 0.9 * m + 0.1 * dt,
                });
            }
        }
        self.last = Some(now);
    }

    /// The expected arrival of the next input.
    pub fn next(&self) -> Option<Instant> {
        Some(self.last? + Duration::from_secs_f64(self.interval_s?))
    }
}
