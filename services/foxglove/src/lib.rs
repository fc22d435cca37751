//! The Foxglove live view: a fifth, optional process of the real-time service that serves the
//! navigation state, the filter's sigmas and status, and every measurement's innovation over
//! the Foxglove WebSocket protocol (the Foxglove SDK's server), so that a user watches the
//! vehicle in Foxglove while it runs.
//!
//! Channels (schemas `ros2msg`, messages CDR, the same as the archive's `/live/...` topics, so
//! that one Foxglove layout opens both; see [`aidnav_service_common::live_cdr`]):
//! - `/live/nav`: every navigation state of the strapdown process (100 Hz);
//! - `/live/status`: the filter's status and 1-sigma;
//! - `/live/innovation`: every measurement's outcome (NIS, used, gated or refused);
//! - `/live/location`: `foxglove.LocationFix` of each navigation state, with the filter's
//!   latest horizontal and vertical sigma as covariance, for Foxglove's Map panel.
//!
//! The process only reads the shared-memory streams, a lossless consumer like the archiver:
//! it drains them every millisecond into the server's per-client queues (`--backlog`
//! messages each; a client that falls further behind loses its oldest, which the SDK decides
//! and this process cannot count), so it keeps up at any speed the pipeline runs. A bridge
//! that stops taking (stopped by SIGSTOP, say) holds the lossless modes back like any stalled
//! consumer until `--stall-timeout-s` gives it up, and what it then misses is counted by the
//! publishers and makes the run RED; in real time its losses are counted the same way.
//! Messages lost on its own subscriptions are counted (`lost`). A bridge that fails during the
//! mission does not stop the navigation: `aidnav live` goes on without it and reports the
//! failure (RED). With `--wait-client-s`, it waits for a client to subscribe to `/live/nav`
//! before the mission starts (`aidnav live` starts the simulator only then), so that the
//! client sees the whole mission; without it, a client sees the mission from when it
//! subscribes. Log times are the wall clock (Foxglove's timeline shows when it happened); the
//! archive's are the mission clock; the mission time is in every message.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use aidnav_ipc as m;
use aidnav_service_common::live_cdr::{self, schema};
use aidnav_service_common::mission::MissionEnd;
use aidnav_service_common::{CommonArgs, Ctx, seconds};
use anyhow::{Context, Result, anyhow, bail};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};

/// Arguments of the Foxglove process.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Address to serve on, HOST:PORT (port 0: any free port, printed at the start).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub addr: String,
    /// Messages queued per client before the oldest are dropped (the SDK's backlog).
    #[arg(long, default_value_t = DEFAULT_BACKLOG)]
    pub backlog: usize,
    /// Before the mission: wait this long for a client to subscribe to /live/nav (0: do not
    /// wait) [s]. No client by then is an error.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub wait_client_s: f64,
}

impl Args {
    /// The address split and every value checked.
    pub fn check(&self) -> Result<(String, u16)> {
        let (host, port) = self
            .addr
            .rsplit_once(':')
            .ok_or_else(|| anyhow!("the address must be HOST:PORT, got `{}`", self.addr))?;
        let port: u16 = port.parse().map_err(|_| {
            anyhow!(
                "the address `{}`: `{port}` is not a port number (0-65535)",
                self.addr
            )
        })?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() || host.contains(char::is_whitespace) {
            bail!("the address must be HOST:PORT, got `{}`", self.addr);
        }
        check_backlog("--backlog", self.backlog)?;
        check_wait_client("--wait-client-s", self.wait_client_s)?;
        Ok((host.to_owned(), port))
    }

    /// The arguments as `--name=value` (how `aidnav live` hands them over intact).
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = self.common.to_argv();
        v.push(format!("--addr={}", self.addr));
        v.push(format!("--backlog={}", self.backlog));
        v.push(format!("--wait-client-s={}", self.wait_client_s));
        v
    }
}

/// Default of `--backlog`: messages queued per client.
pub const DEFAULT_BACKLOG: usize = 100_000;

/// The per-client backlog `n` given as `option`: 1 to 10 million messages.
pub fn check_backlog(option: &str, n: usize) -> Result<()> {
    if !(1..=10_000_000).contains(&n) {
        bail!("{option} must be between 1 and 10 000 000 messages, got {n}");
    }
    Ok(())
}

/// The wait for a client `s` given as `option`: 0 (do not wait) or a positive duration.
pub fn check_wait_client(option: &str, s: f64) -> Result<()> {
    if s != 0.0 && seconds(option, s).is_err() {
        bail!(
            "{option} must be 0 (do not wait) or a positive finite number of seconds up to 1e9, got {s}"
        );
    }
    Ok(())
}

/// What the process served.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Summary {
    /// Navigation states served.
    pub nav: u64,
    /// Status messages served.
    pub status: u64,
    /// Innovations served.
    pub innovations: u64,
    /// Messages lost on this process's subscriptions (sequence gaps).
    pub lost: u64,
    /// Messages refused by their sequence number (repeated, out of order).
    pub out_of_order: u64,
    /// Subscriptions by clients over the run.
    pub subscriptions: u64,
}

/// The line `aidnav live` waits for before it starts the simulator.
pub const CLIENT_SUBSCRIBED: &str = "a Foxglove client subscribed to /live/nav";

/// Counts the clients' subscriptions: over the run, and to the navigation channel now.
#[derive(Default)]
struct Listener {
    nav_subscribed: AtomicU64,
    subscriptions: AtomicU64,
}

impl ServerListener for Listener {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        self.subscriptions.fetch_add(1, Ordering::Relaxed);
        if channel.topic() == "/live/nav" {
            self.nav_subscribed.fetch_add(1, Ordering::Relaxed);
        }
        tracing::info!("client {:?} subscribed to {}", client.id(), channel.topic());
    }

    fn on_unsubscribe(&self, client: Client, channel: ChannelView) {
        if channel.topic() == "/live/nav" {
            let _ = self
                .nav_subscribed
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
        }
        tracing::info!(
            "client {:?} unsubscribed from {}",
            client.id(),
            channel.topic()
        );
    }
}

/// A line of this process's interface on stderr, whatever the log filter: the address it
/// serves on and the client's subscription are what `aidnav live` and scripts wait for.
fn interface_line(text: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr(), "aidnav foxglove: {text}");
}

fn channel(
    ctx: &Arc<foxglove::Context>,
    topic: &str,
    (name, text): (&str, &str),
) -> Result<Arc<RawChannel>> {
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("cdr")
        .schema(Schema::new(name, "ros2msg", text.as_bytes().to_vec()))
        .build_raw()
        .map_err(|e| anyhow!("creating the Foxglove channel {topic}: {e}"))
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Run the Foxglove process until the mission ends (every publisher of the served streams gone
/// and their last messages served; or the filter's FINISHED status or the source's END, then
/// [`aidnav_service_common::mission::END_SILENCE`] without any message; or
/// MISSION_SHUTDOWN), or a signal.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let (host, port) = args.check()?;
    let ctx = Ctx::new("foxglove", &args.common, stop)?;
    let mut nav = ctx.subscriber::<m::NavigationState>()?;
    let mut status = ctx.subscriber::<m::FilterStatus>()?;
    let mut innovation = ctx.subscriber::<m::FilterInnovation>()?;
    let mut mission_sub = ctx.subscriber::<m::MissionControl>()?;

    let fctx = foxglove::Context::new();
    let nav_ch = channel(&fctx, "/live/nav", schema::NAV_STATE)?;
    let status_ch = channel(&fctx, "/live/status", schema::FILTER_STATUS)?;
    let innov_ch = channel(&fctx, "/live/innovation", schema::INNOVATION)?;
    let location_ch = ChannelBuilder::new("/live/location")
        .context(&fctx)
        .build::<foxglove::messages::LocationFix>();
    let listener = Arc::new(Listener::default());
    let server = foxglove::WebSocketServer::new()
        .name(format!("aidnav {}", args.common.run))
        .bind(host.clone(), port)
        .context(&fctx)
        .message_backlog_size(args.backlog)
        .listener(listener.clone())
        .start_blocking()
        .with_context(|| format!("starting the Foxglove server on {}", args.addr))?;
    let shown = if host.contains(':') {
        format!("[{host}]")
    } else {
        host.clone()
    };
    interface_line(&format!("serving on ws://{shown}:{}", server.port()));

    // One navigation state to the clients: /live/nav, and /live/location once it is a fix.
    let serve_nav = |r: &m::NavigationState, sigma: (f64, f64)| {
        let readable = live_cdr::readable(&r.nav);
        let now = now_ns();
        let meta = PartialMetadata {
            log_time: Some(now),
        };
        nav_ch.log_with_meta(&live_cdr::encode_nav_with(r, &readable), meta);
        if location_ch.has_sinks() && readable[0].is_finite() {
            location_ch.log_with_meta(&location(&readable, sigma, now), meta);
        }
    };
    let mut s = Summary::default();
    if args.wait_client_s > 0.0 {
        // Announce the client only once it has been served a state from before the mission
        // (the strapdown's waiting state): the mission starts on that line, and a client
        // subscribed but not yet served could otherwise miss its first states.
        let until = Instant::now() + Duration::from_secs_f64(args.wait_client_s);
        let mut served = false;
        // The newest state before a client came: a strapdown that has its initial state
        // publishes nothing more until the first IMU sample, which comes only after the client
        // is announced, so a client slower than the filter's initial state is served this one.
        let mut newest: Option<m::NavigationState> = None;
        while !served {
            if ctx.stopping() {
                bail!("stopped by a signal while waiting for a Foxglove client");
            }
            if Instant::now() > until {
                if listener.nav_subscribed.load(Ordering::Relaxed) > 0 {
                    bail!(
                        "a Foxglove client subscribed to /live/nav, but no navigation state came to serve it within {} s (is the strapdown running?)",
                        args.wait_client_s
                    );
                }
                bail!(
                    "no Foxglove client subscribed to /live/nav within {} s",
                    args.wait_client_s
                );
            }
            // Keep the streams drained meanwhile (nothing flows before the mission).
            if listener.nav_subscribed.load(Ordering::Relaxed) == 0 {
                while let Some(r) = nav.receive()? {
                    newest = Some(*r);
                }
            } else {
                if let Some(r) = newest.take() {
                    serve_nav(&r, (f64::NAN, f64::NAN));
                    s.nav += 1;
                    served = true;
                }
                while let Some(r) = nav.receive()? {
                    serve_nav(&r, (f64::NAN, f64::NAN));
                    s.nav += 1;
                    served = true;
                }
            }
            status.drain()?;
            innovation.drain()?;
            mission_sub.drain()?;
            std::thread::sleep(Duration::from_millis(5));
        }
        interface_line(CLIENT_SUBSCRIBED);
    }

    let mut sigma = (f64::NAN, f64::NAN);
    let mut finished = false;
    let mut seen_publishers = false;
    let mut end = MissionEnd::new();
    while !ctx.stopping() {
        std::thread::sleep(Duration::from_millis(1));
        while let Some(r) = mission_sub.receive()? {
            end.take(&r);
        }
        let mut n = 0;
        while let Some(r) = status.receive()? {
            finished |= r.flags & m::STATUS_FINISHED != 0;
            let sg = r.sigmas;
            sigma = (sg[0].hypot(sg[1]) / std::f64::consts::SQRT_2, sg[2]);
            status_ch.log_with_meta(&live_cdr::encode_status(&r), meta());
            s.status += 1;
            n += 1;
        }
        while let Some(r) = innovation.receive()? {
            innov_ch.log_with_meta(&live_cdr::encode_innovation(&r), meta());
            s.innovations += 1;
            n += 1;
        }
        while let Some(r) = nav.receive()? {
            serve_nav(&r, sigma);
            s.nav += 1;
            n += 1;
        }
        let publishers = nav.publishers() + status.publishers() + innovation.publishers();
        seen_publishers |= publishers > 0;
        if n > 0 {
            end.input();
        } else if end.shutdown()
            || (seen_publishers && publishers == 0)
            || ((finished || end.announced().is_some()) && end.silent())
        {
            // MISSION_SHUTDOWN; or the strapdown and the aiding process are gone and
            // everything they sent is served (also when the filter's FINISHED never reached
            // this process, lost to a stall); or the mission ended (FINISHED or END seen) and
            // the streams stayed silent (a publisher that died without leaving).
            break;
        }
    }
    s.lost = nav.stats.lost + status.stats.lost + innovation.stats.lost;
    s.out_of_order =
        nav.stats.out_of_order + status.stats.out_of_order + innovation.stats.out_of_order;
    s.subscriptions = listener.subscriptions.load(Ordering::Relaxed);
    // Let the clients' queues empty before the server goes (a client that keeps up gets
    // every message).
    let until = Instant::now() + Duration::from_secs(2);
    while server.client_count() > 0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    server.stop().wait_blocking();
    tracing::info!(
        "summary: {} navigation states, {} status, {} innovations served to {} subscriptions; {} lost, {} out of order",
        s.nav,
        s.status,
        s.innovations,
        s.subscriptions,
        s.lost,
        s.out_of_order
    );
    Ok(s)
}

fn meta() -> PartialMetadata {
    PartialMetadata {
        log_time: Some(now_ns()),
    }
}

/// A `foxglove.LocationFix` of a navigation state's readable fields
/// ([`live_cdr::readable`]), with the filter's latest sigmas (horizontal
/// per axis, vertical) as a diagonal covariance, stamped `ns` (wall clock, as every message of
/// the live view: Foxglove's timeline shows when it happened; the mission time is in the
/// navigation state).
fn location(r: &[f64; 9], (sh, sv): (f64, f64), ns: u64) -> foxglove::messages::LocationFix {
    let (cov, kind) = if sh.is_finite() && sv.is_finite() {
        (
            vec![sh * sh, 0.0, 0.0, 0.0, sh * sh, 0.0, 0.0, 0.0, sv * sv],
            2, // diagonal known
        )
    } else {
        (vec![0.0; 9], 0)
    };
    foxglove::messages::LocationFix {
        timestamp: Some(foxglove::messages::Timestamp::new(
            (ns / 1_000_000_000) as u32,
            (ns % 1_000_000_000) as u32,
        )),
        frame_id: "vehicle".to_owned(),
        latitude: r[0],
        longitude: r[1],
        altitude: r[2],
        position_covariance: cov,
        position_covariance_type: kind,
        ..Default::default()
    }
}
