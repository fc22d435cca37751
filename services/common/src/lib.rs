//! What the four real-time services share: the iceoryx2 set-up of a process (configuration
//! loaded explicitly, prefix, dead-node clean-up, signal handling), publishers and subscribers
//! that number and check their messages, wake-up events, and the conversions between
//! `aidnav-core` types and `aidnav-ipc` messages with the checks that keep bad values out.

pub mod convert;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use aidnav_ipc::{Header, Stream, Wake};
use anyhow::{Context, Result, anyhow};
use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{FileName, NodeName, SemanticString, SignalHandlingMode};
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::waitset::{WaitSet, WaitSetBuilder};

/// The iceoryx2 configuration built into the binaries (`config/iceoryx2.toml`).
pub const BUILTIN_ICEORYX2_CONFIG: &str = include_str!("../../../config/iceoryx2.toml");

/// Options every service takes.
#[derive(Clone, Debug, Default, clap::Args)]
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
}

/// Monotonic clock [ns] (CLOCK_MONOTONIC: the same clock in every process of the machine).
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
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
    /// Set by SIGINT/SIGTERM.
    pub stop: Arc<AtomicBool>,
    /// Busy polling instead of waiting on events.
    pub busy_poll: bool,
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

impl Ctx {
    /// Connect process `name` to the run of `args`; the node removes the resources of dead
    /// nodes as it is created.
    pub fn new(name: &str, args: &CommonArgs, stop: Arc<AtomicBool>) -> Result<Self> {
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
        })
    }

    /// Whether SIGINT/SIGTERM arrived.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// A publisher of stream `T`.
    pub fn publisher<T: Stream>(&self) -> Result<Pub<T>> {
        let f = aidnav_ipc::open::<T>(&self.node, &self.run)?;
        let p = f
            .publisher_builder()
            .max_loaned_samples(4)
            .create()
            .map_err(|e| anyhow!("publisher of {}: {e:?}", T::SERVICE))?;
        Ok(Pub {
            port: p,
            seq: 0,
            _factory: f,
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
            _factory: f,
        })
    }
}

/// A publisher that numbers its messages.
pub struct Pub<T: Stream> {
    port: Publisher<ipc::Service, T, ()>,
    seq: u64,
    _factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
}

impl<T: Stream> std::fmt::Debug for Pub<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Pub({}, seq {})", T::SERVICE, self.seq)
    }
}

impl<T: Stream> Pub<T> {
    /// Send `msg` with the next sequence number (returned); the header's time is kept.
    pub fn send(&mut self, mut msg: T) -> Result<u64> {
        let seq = self.seq;
        msg.header_mut().seq = seq;
        self.send_raw(msg)?;
        self.seq += 1;
        Ok(seq)
    }

    /// Count a message without sending it: a simulator resuming a running mission numbers on
    /// from where its killed predecessor stopped, so the stream's numbers stay those of one run.
    pub fn skip(&mut self) {
        self.seq += 1;
    }

    /// Send `msg` exactly as it is (tests of bad input use this to send repeated or
    /// out-of-order sequence numbers).
    pub fn send_raw(&mut self, msg: T) -> Result<()> {
        let sample = self
            .port
            .loan_uninit()
            .map_err(|e| anyhow!("loan on {}: {e:?}", T::SERVICE))?;
        sample
            .write_payload(msg)
            .send()
            .map_err(|e| anyhow!("send on {}: {e:?}", T::SERVICE))?;
        Ok(())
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
    /// Publishers seen (a restarted producer is a new publisher; its numbering starts anew).
    pub publishers: u64,
}

/// One received message with what its sequence number says.
#[derive(Clone, Copy, Debug)]
pub struct Received<T> {
    /// The message.
    pub msg: T,
    /// Messages lost just before it (from the same publisher).
    pub lost_before: u64,
    /// The first message of a publisher this subscriber had not seen.
    pub new_publisher: bool,
}

/// A subscriber that checks sequence numbers per publisher.
pub struct Sub<T: Stream> {
    port: Subscriber<ipc::Service, T, ()>,
    last: HashMap<u128, Header>,
    /// Statistics.
    pub stats: SubStats,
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
            let msg = *sample.payload();
            let origin = sample.header().publisher_id().value();
            drop(sample);
            let h = *msg.header();
            let (lost_before, new_publisher) = match self.last.get(&origin) {
                None => {
                    self.stats.publishers += 1;
                    (0, true)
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
            self.stats.delivered += 1;
            return Ok(Some(Received {
                msg,
                lost_before,
                new_publisher,
            }));
        }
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

/// This process's wait: on its wake-up event (WaitSet) or busy polling.
pub struct Waiter {
    listener: Listener<ipc::Service>,
    waitset: WaitSet<ipc::Service>,
    busy: bool,
    _factory: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

impl std::fmt::Debug for Waiter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Waiter(busy: {})", self.busy)
    }
}

impl Waiter {
    /// Wait until woken or `timeout` passed (busy polling: return at once). Pending
    /// notifications are drained, so that the next wait sleeps again.
    pub fn wait(&self, timeout: Duration) {
        if self.busy {
            std::hint::spin_loop();
            let _ = self.listener.try_wait(|_| {});
            return;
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
