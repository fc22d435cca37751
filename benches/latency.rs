//! Latency of the real-time service, as distributions over many samples (p50, p99, p99.9,
//! max), all in one run so that the numbers compare on this noisy shared machine:
//!
//! - IMU sample published -> navigation state received from the strapdown process, with the
//!   strapdown waiting on its WaitSet (event) and busy-polling;
//! - the same hop through an echo process that does no navigation math (raw iceoryx2), and
//!   the difference (the strapdown's own share);
//! - filter correction published -> applied by the strapdown (its `correction_applied_ns`);
//! - baselines: a crossbeam channel between two threads and a Unix domain socket;
//! - at 100 Hz, paced with absolute deadlines: the jitter of the navigation-state output and
//!   the CPU use of the strapdown process.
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
    fn line(&mut self, what: &str) -> (f64, f64, f64, f64) {
        self.0.sort_unstable();
        let n = self.0.len();
        let q = |p: f64| self.0[((n as f64 * p) as usize).min(n - 1)] as f64 / 1e3;
        let r = (q(0.5), q(0.99), q(0.999), self.0[n - 1] as f64 / 1e3);
        println!(
            "{what:<48} n {n:>7}  p50 {:>8.2} us  p99 {:>8.2} us  p99.9 {:>9.2} us  max {:>9.1} us",
            r.0, r.1, r.2, r.3
        );
        r
    }
}

struct Peer(Child);
impl Drop for Peer {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.0.id().to_string())
            .status();
        let _ = self.0.wait();
    }
}

fn peer(kind: &str, run: &str, prefix: &str, busy: bool) -> Peer {
    let mut c = Command::new(exe());
    c.args(["service", kind, "--run", run, "--ipc-prefix", prefix]);
    if busy {
        c.arg("--busy-poll");
    }
    Peer(
        c.stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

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
/// latencies and, for the strapdown, the correction->applied ones.
fn hop(kind: &str, busy: bool, n: usize, pace: Option<Duration>) -> (Stats, Stats, Stats, f64) {
    let run = format!("bench-{kind}-{busy}-{}", std::process::id());
    let prefix = format!("aidnav_bench_{}_", std::process::id());
    let ctx = Ctx::new(
        "bench",
        &CommonArgs {
            run: run.clone(),
            ipc_prefix: Some(prefix.clone()),
            iceoryx2_config: None,
            busy_poll: true,
        },
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    let mut imu = ctx.publisher::<m::ImuSample>().unwrap();
    let mut corr = ctx.publisher::<m::FilterCorrection>().unwrap();
    let mut nav = ctx.subscriber::<m::NavigationState>().unwrap();
    let wake = ctx.waker(m::Wake::Strapdown).unwrap();
    let p = peer(kind, &run, &prefix, busy);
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
    let mut jitter = Stats(Vec::new());
    let mut pending_corr: Option<(u64, u64)> = None;
    let start = Instant::now();
    let mut last_rx: Option<u64> = None;
    let cpu0 = cpu_ticks(p.0.id());
    let warm = 1000.min(n / 10);
    for k in 0..(n + warm) as u64 {
        if let Some(dt) = pace {
            let deadline = start + dt * (k as u32 + 1);
            while Instant::now() < deadline {
                let left = deadline - Instant::now();
                if left > Duration::from_micros(300) {
                    std::thread::sleep(left - Duration::from_micros(300));
                }
            }
        }
        let t = (k + 1) as f64 * 0.01;
        let sample = m::ImuSample {
            header: m::Header {
                seq: 0,
                t_ns: m::t_ns(t),
            },
            t_s: t,
            dtheta_ib_b: [0.0, 0.0, 7.29e-7],
            dv_ib_b: [0.0, 0.0, -f * 0.01],
            dt_s: 0.01,
        };
        let t0 = monotonic_ns();
        let seq = imu.send(sample).unwrap();
        wake.wake();
        let got = loop {
            if let Some(r) = nav.receive().unwrap()
                && r.msg.imu_seq == seq
                && r.msg.flags & m::NAV_REINTEGRATED == 0
            {
                break r.msg;
            }
            std::hint::spin_loop();
        };
        let t1 = monotonic_ns();
        if k as usize >= warm {
            lat.0.push(t1 - t0);
            if let Some(prev) = last_rx
                && pace.is_some()
            {
                let dt = (t1 - prev) as i64 - 10_000_000;
                jitter.0.push(dt.unsigned_abs());
            }
        }
        last_rx = Some(t1);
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
    let secs = start.elapsed().as_secs_f64();
    let cpu = (cpu_ticks(p.0.id()) - cpu0) as f64 / ticks_per_s() / secs * 100.0;
    drop(p);
    (lat, applied, jitter, cpu)
}

fn cpu_ticks(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = s.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    f.get(11).and_then(|x| x.parse::<u64>().ok()).unwrap_or(0)
        + f.get(12).and_then(|x| x.parse::<u64>().ok()).unwrap_or(0)
}

/// Clock ticks per second of /proc's CPU times (`getconf CLK_TCK`).
fn ticks_per_s() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .expect("getconf CLK_TCK")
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
    for busy in [false, true] {
        let mode = if busy { "busy-poll" } else { "event (WaitSet)" };
        let (mut l, mut a, _, _) = hop("strapdown", busy, n, None);
        med.insert(
            format!("strapdown {mode}"),
            l.line(&format!("IMU -> nav state, strapdown, {mode}")).0,
        );
        if !a.0.is_empty() {
            a.line(&format!("correction -> applied, strapdown, {mode}"));
        }
        let (mut e, _, _, _) = hop("echo", busy, n, None);
        med.insert(
            format!("echo {mode}"),
            e.line(&format!("IMU -> nav state, raw echo, {mode}")).0,
        );
    }
    for mode in ["event (WaitSet)", "busy-poll"] {
        println!(
            "strapdown share beyond the raw hop, {mode}: median {:.2} us",
            med[&format!("strapdown {mode}")] - med[&format!("echo {mode}")]
        );
    }
    crossbeam(n).line("crossbeam channel, one way (half round trip)");
    uds(n).line("Unix domain socket, one way (half round trip)");
    let paced = (n / 20).clamp(1000, 6000);
    for busy in [false, true] {
        let mode = if busy { "busy-poll" } else { "event" };
        let (mut l, _, mut j, cpu) = hop("strapdown", busy, paced, Some(Duration::from_millis(10)));
        l.line(&format!("100 Hz paced: IMU -> nav state, {mode}"));
        j.line(&format!(
            "100 Hz paced: |nav output interval - 10 ms|, {mode}"
        ));
        println!("100 Hz paced: strapdown process CPU {cpu:.2} % of one core, {mode}");
    }
}
