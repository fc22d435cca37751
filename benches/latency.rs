//! Latency of the real-time service, as distributions over many samples (p50, p99, p99.9,
//! max), all in one run so that the numbers compare on this noisy shared machine:
//!
//! - IMU sample published -> navigation state received from the strapdown process, with the
//!   strapdown waiting on its WaitSet (event) and busy-polling;
//! - the same hop through an echo process that does no navigation math (raw iceoryx2), and
//!   the difference (the strapdown's own share);
//! - filter correction published -> applied by the strapdown (its `correction_applied_ns`);
//! - baselines: a crossbeam channel between two threads and a Unix domain socket;
//! - at 100 Hz, paced with absolute deadlines, for the strapdown waiting on pure events, with
//!   the adaptive spin (sleep until shortly before the next expected sample, poll only then),
//!   and busy-polling: IMU -> nav state latency from the moment the sample was actually sent
//!   (so the source's own sleep overshoot is not counted), the source's pacing lateness behind
//!   its deadlines reported apart, and the strapdown process's CPU time (getrusage of the
//!   waited-for child) as a share of one core;
//! - zero-copy: publishing a navigation state written in place into the loaned sample against
//!   one built on the stack and copied in.
//!
//! The benchmark process publishes and busy-polls for the answer, one sample in flight.
//! `AIDNAV_LATENCY_SAMPLES` sets the count (default 100 000); `cargo bench --bench latency`.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::frames::Vec3;
use aidnav_core::nvector::Position;
use aidnav_core::rotation::Euler;
use aidnav_core::strapdown::NavState;
use aidnav_ipc as m;
use aidnav_service_common::convert;
use aidnav_service_common::{CommonArgs, Ctx, monotonic_ns};

fn exe() -> std::path::PathBuf {
    let me = std::env::current_exe().unwrap();
    me.parent().unwrap().parent().unwrap().join("aidnav")
}

struct Stats(Vec<u64>);

impl Stats {
    /// p50, p99, p99.9 and max [us], without printing.
    fn line_quiet(&mut self) -> (f64, f64, f64, f64) {
        self.0.sort_unstable();
        let n = self.0.len();
        let q = |p: f64| self.0[((n as f64 * p) as usize).min(n - 1)] as f64 / 1e3;
        (q(0.5), q(0.99), q(0.999), self.0[n - 1] as f64 / 1e3)
    }

    fn line(&mut self, what: &str) -> (f64, f64, f64, f64) {
        let r = self.line_quiet();
        let n = self.0.len();
        println!(
            "{what:<48} n {n:>7}  p50 {:>8.2} us  p99 {:>8.2} us  p99.9 {:>9.2} us  max {:>9.1} us",
            r.0, r.1, r.2, r.3
        );
        r
    }
}

struct Peer(Child, Instant);
impl Drop for Peer {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.0.id().to_string())
            .status();
        let _ = self.0.wait();
    }
}

/// How the peer waits for its input.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Wait {
    /// Pure events (WaitSet), no spin.
    Event,
    /// Events with the adaptive spin before the next expected sample.
    Spin,
    /// Busy polling.
    Busy,
}

impl Wait {
    fn name(self) -> &'static str {
        match self {
            Wait::Event => "event (WaitSet)",
            Wait::Spin => "adaptive spin",
            Wait::Busy => "busy-poll",
        }
    }
}

fn peer(kind: &str, run: &str, prefix: &str, wait: Wait) -> Peer {
    let mut c = Command::new(exe());
    c.args(["service", kind, "--run", run, "--ipc-prefix", prefix]);
    match wait {
        Wait::Event => {
            c.arg("--spin-window-us=0");
        }
        Wait::Spin => {}
        Wait::Busy => {
            c.arg("--busy-poll");
        }
    }
    Peer(
        c.stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
        Instant::now(),
    )
}

/// How long before each deadline the paced source stops sleeping and spins.
const SOURCE_SPIN: Duration = Duration::from_millis(2);

fn initial() -> NavState {
    NavState::new(
        0.0,
        Position::from_lat_lon(63.4f64.to_radians(), 10.4f64.to_radians(), 0.0).unwrap(),
        Vec3::new(0.0, 0.0, 0.0),
        Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw: 0.0,
        },
        0.0,
    )
}

/// One hop measured `n` times against a peer (strapdown or echo); returns the IMU->nav
/// latencies, for the strapdown the correction->applied ones, the source's pacing lateness,
/// and the peer's CPU share of one core [%].
fn hop(kind: &str, wait: Wait, n: usize, pace: Option<Duration>) -> (Stats, Stats, Stats, f64) {
    let run = format!("bench-{kind}-{wait:?}-{}", std::process::id());
    let prefix = format!("aidnav_bench_{}_", std::process::id());
    let ctx = Ctx::new(
        "bench",
        &CommonArgs {
            run: run.clone(),
            ipc_prefix: Some(prefix.clone()),
            busy_poll: true,
            ..Default::default()
        },
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    let mut imu = ctx.publisher::<m::ImuSample>().unwrap();
    let mut corr = ctx.publisher::<m::FilterCorrection>().unwrap();
    let mut nav = ctx.subscriber::<m::NavigationState>().unwrap();
    let wake = ctx.waker(m::Wake::Strapdown).unwrap();
    let cpu_before = aidnav_ipc::os::cpu_and_peak_rss(aidnav_ipc::os::Usage::Children)
        .unwrap()
        .0;
    let p = peer(kind, &run, &prefix, wait);
    let s0 = initial();
    let mut c = m::FilterCorrection {
        id: 0,
        epoch_imu_seq: m::EPOCH_INITIAL,
        kind: m::CORRECTION_INITIAL,
        run_id: 1,
        nav: convert::nav_fields(&s0),
        ..Default::default()
    };
    // Wait until the peer listens, then start it.
    while imu.subscribers() < 1 {
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(200));
    corr.update_connections();
    corr.send(c).unwrap();
    wake.wake();
    std::thread::sleep(Duration::from_millis(100));
    let f = 9.80665;
    let mut lat = Stats(Vec::with_capacity(n));
    let mut applied = Stats(Vec::new());
    let mut lateness = Stats(Vec::new());
    let mut pending_corr: Option<(u64, u64)> = None;
    let start = Instant::now();
    let warm = 1000.min(n / 10);
    for k in 0..(n + warm) as u64 {
        if let Some(dt) = pace {
            let deadline = start + dt * (k as u32 + 1);
            while Instant::now() < deadline {
                let left = deadline - Instant::now();
                // Sleep until 2 ms before the deadline, then spin: the source's own
                // wake-up jitter (an idle virtual CPU wakes late) is not the pipeline's.
                if left > SOURCE_SPIN {
                    std::thread::sleep(left - SOURCE_SPIN);
                } else {
                    std::thread::yield_now();
                }
            }
            if k as usize >= warm {
                lateness
                    .0
                    .push(Instant::now().duration_since(deadline).as_nanos() as u64);
            }
        }
        let t = (k + 1) as f64 * 0.01;
        let mut t0 = 0;
        let seq = imu
            .send_with(|s| {
                s.header.t_ns = m::t_ns(t);
                s.t_s = t;
                s.dtheta_ib_b = [0.0, 0.0, 7.29e-7];
                s.dv_ib_b = [0.0, 0.0, -f * 0.01];
                s.dt_s = 0.01;
                s.meas_next_seq = [m::ORDER_UNKNOWN; 3];
                t0 = monotonic_ns();
                s.sent_ns = t0;
            })
            .unwrap();
        wake.wake();
        let got = loop {
            if let Some(r) = nav.receive().unwrap()
                && r.imu_seq == seq
                && r.flags & (m::NAV_REINTEGRATED | m::NAV_WAITING) == 0
            {
                break *r;
            }
            // Yield, not spin: on a CPU shared with the peer, a spinning benchmark would
            // hold the peer off (and measure itself).
            std::thread::yield_now();
        };
        let t1 = monotonic_ns();
        if k as usize >= warm {
            lat.0.push(t1 - t0);
        }
        if let Some((id, sent)) = pending_corr
            && got.correction_id == id
        {
            applied
                .0
                .push(got.correction_applied_ns.saturating_sub(sent));
            pending_corr = None;
        }
        // Every 10th epoch of the strapdown: a correction of the state just received.
        if kind == "strapdown" && k % 10 == 5 && pending_corr.is_none() {
            c.id += 1;
            c.kind = m::CORRECTION_UPDATE;
            c.epoch_imu_seq = got.imu_seq;
            c.nav = got.nav;
            let sent = monotonic_ns();
            corr.send(c).unwrap();
            wake.wake();
            pending_corr = Some((c.id, sent));
        }
    }
    // The peer's CPU time: getrusage of the children once it has ended and been waited for,
    // over the wall time from its start to its end.
    let started = p.1;
    drop(p);
    let secs = started.elapsed().as_secs_f64();
    let cpu_after = aidnav_ipc::os::cpu_and_peak_rss(aidnav_ipc::os::Usage::Children)
        .unwrap()
        .0;
    let cpu = (cpu_after - cpu_before) as f64 * 1e-9 / secs * 100.0;
    (lat, applied, lateness, cpu)
}

/// Publish + receive of a navigation state in one process: written in place into the loan
/// against built on the stack and copied in (median per message [ns]).
fn zero_copy(n: usize) -> (f64, f64) {
    let ctx = Ctx::join(
        "bench-zc",
        &format!("bench-zc-{}", std::process::id()),
        &format!("aidnav_bench_{}_", std::process::id()),
    )
    .unwrap();
    let mut p = ctx.publisher::<m::NavigationState>().unwrap();
    let mut s = ctx.subscriber::<m::NavigationState>().unwrap();
    let state = convert::nav_fields(&initial());
    let mut run = |in_place: bool| {
        let mut v = Vec::with_capacity(n);
        for k in 0..n {
            let t0 = monotonic_ns();
            if in_place {
                p.send_with(|msg| {
                    msg.imu_seq = k as u64;
                    msg.nav = state;
                    msg.published_ns = t0;
                })
                .unwrap();
            } else {
                let msg = m::NavigationState {
                    imu_seq: k as u64,
                    nav: state,
                    published_ns: t0,
                    ..Default::default()
                };
                p.send(msg).unwrap();
            }
            let r = s.receive().unwrap().unwrap();
            std::hint::black_box(r.nav.c_lb[0]);
            drop(r);
            v.push(monotonic_ns() - t0);
        }
        v.sort_unstable();
        v[n / 2] as f64
    };
    // Alternate to share the machine's noise.
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        a.push(run(true));
        b.push(run(false));
    }
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    (a[2], b[2])
}

fn crossbeam(n: usize) -> Stats {
    let (tx, rx) = crossbeam_channel::bounded::<[f64; 10]>(16);
    let (btx, brx) = crossbeam_channel::bounded::<[f64; 10]>(16);
    let h = std::thread::spawn(move || {
        while let Ok(v) = rx.recv() {
            if btx.send(v).is_err() {
                break;
            }
        }
    });
    let mut s = Stats(Vec::with_capacity(n));
    for _ in 0..n {
        let t0 = monotonic_ns();
        tx.send([1.0; 10]).unwrap();
        brx.recv().unwrap();
        s.0.push((monotonic_ns() - t0) / 2);
    }
    drop(tx);
    h.join().unwrap();
    s
}

fn uds(n: usize) -> Stats {
    let (mut a, mut b) = UnixStream::pair().unwrap();
    let h = std::thread::spawn(move || {
        let mut buf = [0u8; 80];
        while b.read_exact(&mut buf).is_ok() {
            if b.write_all(&buf).is_err() {
                break;
            }
        }
    });
    let mut s = Stats(Vec::with_capacity(n));
    let mut buf = [7u8; 80];
    for _ in 0..n {
        let t0 = monotonic_ns();
        a.write_all(&buf).unwrap();
        a.read_exact(&mut buf).unwrap();
        s.0.push((monotonic_ns() - t0) / 2);
    }
    drop(a);
    h.join().unwrap();
    s
}

fn main() {
    let n: usize = std::env::var("AIDNAV_LATENCY_SAMPLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    println!("aidnav latency benchmark, {n} samples per line, one sample in flight");
    let mut med = std::collections::BTreeMap::new();
    for wait in [Wait::Event, Wait::Busy] {
        let mode = wait.name();
        let (mut l, mut a, _, _) = hop("strapdown", wait, n, None);
        med.insert(
            format!("strapdown {mode}"),
            l.line(&format!("IMU -> nav state, strapdown, {mode}")).0,
        );
        if !a.0.is_empty() {
            a.line(&format!("correction -> applied, strapdown, {mode}"));
        }
        let (mut e, _, _, _) = hop("echo", wait, n, None);
        med.insert(
            format!("echo {mode}"),
            e.line(&format!("IMU -> nav state, raw echo, {mode}")).0,
        );
    }
    for wait in [Wait::Event, Wait::Busy] {
        let mode = wait.name();
        println!(
            "strapdown share beyond the raw hop, {mode}: median {:.2} us",
            med[&format!("strapdown {mode}")] - med[&format!("echo {mode}")]
        );
    }
    crossbeam(n).line("crossbeam channel, one way (half round trip)");
    uds(n).line("Unix domain socket, one way (half round trip)");
    let (in_place, copied) = zero_copy((n / 10).max(1000));
    println!(
        "navigation state publish + receive, one process: written in place {:.0} ns, built and copied {:.0} ns (medians)",
        in_place, copied
    );
    let paced = (n / 20).clamp(1000, 6000);
    let mut missed = Vec::new();
    for wait in [Wait::Event, Wait::Spin, Wait::Busy] {
        let mode = wait.name();
        let (mut l, _, mut late, cpu) =
            hop("strapdown", wait, paced, Some(Duration::from_millis(10)));
        l.line(&format!("100 Hz paced: IMU sent -> nav state, {mode}"));
        late.line(&format!(
            "100 Hz paced: source lateness behind its deadline, {mode}"
        ));
        println!("100 Hz paced: strapdown process CPU {cpu:.2} % of one core (getrusage), {mode}");
        if wait != Wait::Busy {
            let p99_us = l.line_quiet().1;
            let met = p99_us < 1000.0 && cpu <= 25.0;
            println!(
                "100 Hz paced, {mode}: issue 15 bar (p99 < 1 ms at <= 25 % of a core): {} (p99 {p99_us:.1} us, {cpu:.2} %)",
                if met { "MET" } else { "NOT MET" }
            );
            if !met {
                missed.push(mode);
            }
        }
    }
    // A missed bar fails the benchmark (exit 1), not only its printout.
    if !missed.is_empty() {
        eprintln!("issue 15's latency bar not met: {}", missed.join(", "));
        std::process::exit(1);
    }
}
