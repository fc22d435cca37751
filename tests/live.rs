//! The real-time service end to end: the real processes (`aidnav live`, `aidnav service
//! <name>`) on shared memory. Every test has its own iceoryx2 prefix and run name, so tests run
//! in parallel and after a crashed test.

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use aidnav_ipc as m;
use aidnav_service_common::Ctx;

fn aidnav() -> Command {
    Command::new(env!("CARGO_BIN_EXE_aidnav"))
}

static N: AtomicUsize = AtomicUsize::new(0);

/// A prefix no other test (or earlier crashed run) uses.
fn prefix(tag: &str) -> String {
    format!(
        "aidnav_t{}_{}_{}_",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed),
        tag
    )
}

/// Files of iceoryx2 under `prefix` still on the machine, except the prefix's global
/// management segment (iceoryx2 keeps that one for the prefix, not for a process).
fn leftovers(prefix: &str) -> Vec<PathBuf> {
    fn walk(d: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(rd) = fs::read_dir(d) else { return };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, prefix, out);
            } else if p
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(prefix) && !n.ends_with(".global_mgmt"))
            {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut out);
    out
}

struct Table {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Table {
    fn read(p: &Path) -> Table {
        let text = fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let mut lines = text.lines();
        let header = lines
            .next()
            .unwrap()
            .split(',')
            .map(str::to_owned)
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap()).collect())
            .collect();
        Table { header, rows }
    }
    fn col(&self, name: &str) -> usize {
        self.header.iter().position(|h| h == name).unwrap()
    }
}

/// How `est` stays on `truth` at the rows of equal time.
#[derive(Debug)]
struct Score {
    /// Rows compared.
    rows: usize,
    /// Largest horizontal error [m].
    worst_m: f64,
    /// Share of rows whose north and east errors are both within 3 of the row's own sigmas.
    within_3_sigma: f64,
    /// Median horizontal sigma `sqrt(sigma_n^2 + sigma_e^2)` [m].
    median_sigma_m: f64,
}

fn score_against_truth(est: &Table, truth: &Table) -> Score {
    let (lat, lon) = (est.col("lat_deg"), est.col("lon_deg"));
    let (sn, se) = (est.col("sigma_n"), est.col("sigma_e"));
    let (mut worst_m, mut rows, mut inside) = (0.0f64, 0, 0);
    let mut sigmas = Vec::new();
    let mut j = 0;
    for x in &est.rows {
        while j < truth.rows.len() && truth.rows[j][0] < x[0] - 1e-6 {
            j += 1;
        }
        let Some(y) = truth.rows.get(j) else { break };
        if (y[0] - x[0]).abs() > 1e-6 {
            continue;
        }
        assert!(
            x.iter().all(|v| v.is_finite()),
            "non-finite row at t = {}",
            x[0]
        );
        let r = 6.4e6;
        let dn = (x[lat] - y[1]).to_radians() * r;
        let de = (x[lon] - y[2]).to_radians() * r * x[lat].to_radians().cos();
        worst_m = worst_m.max(dn.hypot(de));
        rows += 1;
        inside += usize::from(dn.abs() <= 3.0 * x[sn] && de.abs() <= 3.0 * x[se]);
        sigmas.push(x[sn].hypot(x[se]));
    }
    sigmas.sort_by(f64::total_cmp);
    Score {
        rows,
        worst_m,
        within_3_sigma: inside as f64 / rows.max(1) as f64,
        median_sigma_m: sigmas.get(sigmas.len() / 2).copied().unwrap_or(f64::NAN),
    }
}

/// `est` is on the truth as its own sigmas say: at least 95 % of its rows with the north and
/// the east error within 3 sigma (a consistent Gaussian estimate has 99.5 %; the margin is for
/// the rows' correlation over a short run). Unlike the equality of the live and the offline
/// result, this fails for a defect the two paths share. And the sigmas are those of a filter
/// that uses its fixes: the median horizontal sigma below 2 m, the sigma of one fix of the
/// scenarios run here (AUV USBL 2 m, car GNSS 1.5 m), so an honest but blown-up covariance
/// fails too.
fn assert_on_truth(what: &str, est: &Table, truth: &Table) -> Score {
    let s = score_against_truth(est, truth);
    println!("{what} against the truth: {s:?}");
    assert!(s.rows > 100, "{what}: {s:?}");
    assert!(s.within_3_sigma >= 0.95, "{what}: {s:?}");
    assert!(s.median_sigma_m < 2.0, "{what}: {s:?}");
    s
}

/// `aidnav simulate` + `aidnav estimate` of the AUV survey over `duration` s into `dir`.
fn offline(dir: &Path, duration: &str) {
    offline_scenario(dir, "auv-survey", duration);
}

fn offline_scenario(dir: &Path, scenario: &str, duration: &str) {
    let s = aidnav()
        .args(["simulate", scenario, "--duration-s", duration, "-o"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let e = aidnav()
        .arg("estimate")
        .arg(dir.join("dataset.mcap"))
        .arg("-o")
        .arg(dir)
        .output()
        .unwrap();
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
}

/// `aidnav live` on the AUV survey; returns the output and the stderr text.
fn live(dir: &Path, p: &str, extra: &[&str]) -> (std::process::Output, String) {
    live_scenario(dir, p, "auv-survey", extra)
}

fn live_scenario(
    dir: &Path,
    p: &str,
    scenario: &str,
    extra: &[&str],
) -> (std::process::Output, String) {
    let out = aidnav()
        .args(["live", scenario, "--quiet"])
        .args(extra)
        .arg("-o")
        .arg(dir)
        .args(["--ipc-prefix", p])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    (out, err)
}

/// Same bytes, or the first differing line.
fn assert_same_file(a: &Path, b: &Path) {
    let (x, y) = (
        fs::read_to_string(a).unwrap(),
        fs::read_to_string(b).unwrap(),
    );
    if x != y {
        let (lx, ly) = (x.lines().count(), y.lines().count());
        let first = x
            .lines()
            .zip(y.lines())
            .enumerate()
            .find(|(_, (p, q))| p != q);
        panic!(
            "{} and {} differ ({lx} and {ly} lines; first difference: {first:?})",
            a.display(),
            b.display()
        );
    }
}

/// A lock-step (or fast) run: every stream complete, `live-filter.csv` and the after-mission
/// `filter.csv`/`smoothed.csv` equal, byte for byte, to `aidnav estimate` on the same records.
fn check_lossless_run(live_dir: &Path, off: &Path, err: &str, imu: u64) {
    assert_same_file(&live_dir.join("live-filter.csv"), &off.join("filter.csv"));
    assert_same_file(&live_dir.join("filter.csv"), &off.join("filter.csv"));
    assert_same_file(&live_dir.join("smoothed.csv"), &off.join("smoothed.csv"));
    // Every message archived: no gap in any stream, every IMU sample.
    let gaps = fs::read_to_string(live_dir.join("archive/gaps.csv")).unwrap();
    assert_eq!(gaps.lines().count(), 1, "{gaps}");
    let summary = fs::read_to_string(live_dir.join("summary.txt")).unwrap();
    assert!(
        summary.contains(&format!("{imu} IMU samples, 0 IMU gaps (0 samples lost)")),
        "{summary}"
    );
    assert!(
        err.contains("0 gaps (0 lost) while archiving, 0 refused, 0 out of order"),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "{imu} samples integrated, 0 refused, 0 out of order, 0 lost"
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "{imu} epochs (0 IMU refused, 0 out of order, 0 lost"
        )),
        "{err}"
    );
    assert!(err.contains("; 0 navigation states dropped; "), "{err}");
    assert!(err.contains(" (0 refused), "), "corrections refused: {err}");
    assert!(err.contains(" 0 order timeouts, 0 dropped"), "{err}");
    assert!(err.contains(" (0 dropped; "), "simulator drops: {err}");
    let failures = fs::read_to_string(live_dir.join("live-failures.txt")).unwrap();
    assert!(failures.is_empty(), "{failures}");
    assert!(live_dir.join("report.html").exists());
    // Equal to the offline estimator, and both right: on the truth as their sigmas say.
    let truth = Table::read(&live_dir.join("truth.csv"));
    assert_on_truth(
        "live filter",
        &Table::read(&live_dir.join("live-filter.csv")),
        &truth,
    );
    assert_on_truth(
        "smoothed",
        &Table::read(&live_dir.join("smoothed.csv")),
        &truth,
    );
}

#[test]
fn lock_step_live_run_equals_the_offline_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("lock");
    let live_dir = dir.path().join("live");
    let (out, err) = live(
        &live_dir,
        &p,
        &["--mode", "lock-step", "--duration-s", "60"],
    );
    assert!(out.status.success(), "{err}");
    let off = dir.path().join("off");
    offline(&off, "60");
    check_lossless_run(&live_dir, &off, &err, 6000);
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

/// A live run into a directory an estimate wrote before: its report reads the live run's
/// manifest, the later one. It had read the estimate's first and failed (exit 2, "filter.csv:
/// changed since the estimate run wrote it"), and so did `aidnav report` after it.
#[test]
fn a_live_run_over_an_earlier_estimate_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("over");
    let d = dir.path().join("d");
    offline(&d, "20");
    let (out, err) = live(&d, &p, &["--mode", "lock-step", "--duration-s", "20"]);
    assert!(out.status.success(), "{err}");
    let report = aidnav().arg("report").arg(&d).output().unwrap();
    let text = String::from_utf8_lossy(&report.stdout);
    assert!(
        report.status.success() && text.contains("verdict: GREEN"),
        "{text}{}",
        String::from_utf8_lossy(&report.stderr)
    );
    // It read the live run's filter.csv.
    let m = aidnav_core::manifest::read(&d, "report").unwrap().unwrap();
    let live = aidnav_core::manifest::read(&d, "live").unwrap().unwrap();
    let read = m.input.iter().find(|f| f.role == "filter.csv").unwrap();
    assert_eq!(read.sha256, live.output("filter.csv").unwrap().sha256);
}

/// The land vehicle's aids (GNSS position and velocity, the constraint, the odometer, ZARU)
/// through the service: the simulator streams them as `VectorMeasurement` and
/// `ScalarMeasurement` messages, the aiding process and the after-mission smoother use them,
/// and the lock-step result equals the offline estimator's byte for byte.
#[test]
fn the_car_aids_run_live_in_lock_step() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("car");
    let live_dir = dir.path().join("live");
    let (out, err) = live_scenario(
        &live_dir,
        &p,
        "car-gnss",
        &["--mode", "lock-step", "--duration-s", "60"],
    );
    assert!(out.status.success(), "{err}");
    let off = dir.path().join("off");
    offline_scenario(&off, "car-gnss", "60");
    check_lossless_run(&live_dir, &off, &err, 6000);
    let summary = fs::read_to_string(live_dir.join("live-summary.txt")).unwrap();
    for (name, kind) in [
        ("gnss-velocity", "velocity"),
        ("nhc", "nhc"),
        ("odometer", "odometer"),
        ("zaru", "zaru"),
    ] {
        let line = summary
            .lines()
            .find(|l| l.starts_with(&format!("{name} ")))
            .unwrap_or_else(|| panic!("no {name} in {summary}"));
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(f[1], kind, "{line}");
        assert!(f[2].parse::<u64>().unwrap() > 50, "{line}");
    }
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

/// The USBL delivered 2 s late (records in arrival order, the simulator's
/// `delivery_delay_s`) through the service in lock-step: the aiding process replays each late
/// fix, so `live-filter.csv` equals the offline estimator on the same late records (which
/// `core/tests/it/timing.rs` checks against the on-time dataset) in every value; only the last
/// row's flags differ: offline, the fix delivered after the last IMU sample marks that row
/// LATE_MEASUREMENT, live the row was already written. The after-mission `filter.csv` and
/// `smoothed.csv` (the archive merged in time order) equal the on-time dataset's byte for byte.
#[test]
fn a_late_usbl_in_lock_step_equals_the_offline_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let text = aidnav_core::sim::builtin::scenario("auv-survey").unwrap().1;
    let late = text.replacen(
        "name = \"usbl\"\nspec = \"usbl\"\n",
        "name = \"usbl\"\nspec = \"usbl\"\ndelivery_delay_s = 2.0\n",
        1,
    );
    assert_ne!(late, text);
    let scenario = dir.path().join("late.toml");
    fs::write(&scenario, late).unwrap();
    let p = prefix("late");
    let live_dir = dir.path().join("live");
    let (out, err) = live_scenario(
        &live_dir,
        &p,
        scenario.to_str().unwrap(),
        &["--mode", "lock-step", "--duration-s", "60"],
    );
    assert!(out.status.success(), "{err}");
    let off = dir.path().join("off");
    offline_scenario(&off, scenario.to_str().unwrap(), "60");
    let on_time = dir.path().join("on-time");
    offline_scenario(&on_time, "auv-survey", "60");
    assert_same_file(&live_dir.join("filter.csv"), &on_time.join("filter.csv"));
    assert_same_file(
        &live_dir.join("smoothed.csv"),
        &on_time.join("smoothed.csv"),
    );
    let (a, b) = (
        fs::read_to_string(live_dir.join("live-filter.csv")).unwrap(),
        fs::read_to_string(off.join("filter.csv")).unwrap(),
    );
    let (a, b): (Vec<&str>, Vec<&str>) = (a.lines().collect(), b.lines().collect());
    assert_eq!(a.len(), b.len());
    let flags = a[0].split(',').position(|c| c == "flags").unwrap();
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        let (x, y): (Vec<&str>, Vec<&str>) = (x.split(',').collect(), y.split(',').collect());
        for (i, (p, q)) in x.iter().zip(&y).enumerate() {
            if !(k == a.len() - 1 && i == flags) {
                assert_eq!(p, q, "live-filter.csv line {}, column {i}", k + 1);
            }
        }
    }
    let summary = fs::read_to_string(live_dir.join("live-summary.txt")).unwrap();
    let usbl = summary.lines().find(|l| l.starts_with("usbl ")).unwrap();
    let used: u64 = usbl.split_whitespace().nth(2).unwrap().parse().unwrap();
    assert!(used >= 5 && usbl.contains("late, replayed: "), "{usbl}");
    // The live filter's innovations (archived): the measurements applied again in the
    // replays are marked, and the first-time ones are exactly the after-mission pass's rows.
    let innov = archived_innovations(&live_dir);
    let replayed = innov.iter().filter(|i| i.replayed == 1).count();
    let first = innov.len() - replayed;
    println!(
        "late USBL: {} innovations, {replayed} of them replays",
        innov.len()
    );
    assert!(replayed > 0, "no replayed update marked");
    assert_eq!(first, rows_of(&live_dir.join("innovations.csv")));
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

/// The data rows of a CSV file (without `#` comments and the header).
fn rows_of(path: &Path) -> usize {
    fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .count()
        - 1
}

/// The innovations the live filter published, as archived on `/live/innovation` (CDR).
fn archived_innovations(dir: &Path) -> Vec<m::FilterInnovation> {
    let seg = fs::read(dir.join("archive/segment-000.mcap")).unwrap();
    mcap::MessageStream::new(&seg)
        .unwrap()
        .map(|msg| msg.unwrap())
        .filter(|msg| msg.channel.topic == "/live/innovation")
        .map(|msg| aidnav_service_common::live_cdr::decode_innovation(&msg.data).unwrap())
        .collect()
}

/// 20 lock-step runs of 60 s beside a CPU hog on each core: every one complete and equal to
/// the offline estimator. `cargo test --release --test live -- --ignored twenty`.
#[test]
#[ignore]
fn lock_step_twenty_runs_on_a_loaded_machine() {
    let dir = tempfile::tempdir().unwrap();
    let off = dir.path().join("off");
    offline(&off, "60");
    let hogs: Vec<Child> = (0..2)
        .map(|_| Command::new("yes").stdout(Stdio::null()).spawn().unwrap())
        .collect();
    struct Hogs(Vec<Child>);
    impl Drop for Hogs {
        fn drop(&mut self) {
            for h in &mut self.0 {
                let _ = h.kill();
                let _ = h.wait();
            }
        }
    }
    let _hogs = Hogs(hogs);
    for run in 0..20 {
        let p = prefix("lock20");
        let live_dir = dir.path().join(format!("live{run}"));
        let t0 = Instant::now();
        let (out, err) = live(
            &live_dir,
            &p,
            &["--mode", "lock-step", "--duration-s", "60"],
        );
        assert!(out.status.success(), "run {run}: {err}");
        check_lossless_run(&live_dir, &off, &err, 6000);
        println!(
            "run {run}: complete and equal in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        let _ = fs::remove_dir_all(&live_dir);
    }
}

#[test]
fn fast_mode_at_the_highest_speed_loses_nothing_and_equals_the_offline_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("fast");
    let live_dir = dir.path().join("live");
    let t0 = Instant::now();
    let (out, err) = live(
        &live_dir,
        &p,
        &["--mode", "fast", "--speed", "1000", "--duration-s", "60"],
    );
    println!(
        "fast mode, speed 1000, 60 s: {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    assert!(out.status.success(), "{err}");
    let off = dir.path().join("off");
    offline(&off, "60");
    check_lossless_run(&live_dir, &off, &err, 6000);
}

#[test]
fn a_stalled_subscriber_makes_the_run_red_and_the_exit_code_non_zero() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("stall");
    let run = format!("stall{}", std::process::id());
    let mut child = aidnav()
        .args([
            "live",
            "auv-survey",
            "--quiet",
            "--mode",
            "fast",
            "--speed",
            "20",
            "--duration-s",
            "60",
            "--stall-timeout-s",
            "1",
            "--run",
            &run,
            "--ipc-prefix",
            &p,
        ])
        .arg("-o")
        .arg(dir.path())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // A subscriber of the IMU stream that never takes anything.
    let ctx = Ctx::join("stalled", &run, &p).unwrap();
    let mut stalled = ctx.subscriber::<m::ImuSample>().unwrap();
    // It takes the first sample (a connected, working reader), then stalls. (A reader that
    // never takes anything is never connected as a receiver: iceoryx2 drops what does not
    // fit its buffer without telling the publisher; see services/README.md.)
    let t0 = Instant::now();
    while stalled.receive().unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(60), "no IMU sample");
        std::thread::sleep(Duration::from_millis(1));
    }
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    drop(stalled);
    assert_eq!(status.code(), Some(3), "{err}");
    // The RED line names the simulator's loss; on a loaded machine other failures may come
    // with it (the strapdown, delayed by the stalled reader's pressure, has refused
    // corrections for epochs it no longer kept), in any order.
    let red = err
        .lines()
        .find(|l| l.contains("RED: "))
        .unwrap_or_else(|| panic!("no RED line: {err}"));
    let sim = red
        .split("RED: ")
        .nth(1)
        .unwrap()
        .split("; ")
        .find(|f| f.starts_with("simulator: "))
        .unwrap_or_else(|| panic!("no simulator failure in {red}"));
    assert!(
        sim.contains("messages a subscriber could not take"),
        "{red}"
    );
    let failures = fs::read_to_string(dir.path().join("live-failures.txt")).unwrap();
    assert!(
        failures.lines().any(|l| l.starts_with("simulator: ")),
        "{failures}"
    );
    let report = fs::read_to_string(dir.path().join("report.html")).unwrap();
    assert!(report.contains("class=\"verdict red\""), "report not red");
    assert!(
        report.contains("could not take"),
        "report does not name the loss"
    );
    // The pipeline's own consumers lost nothing: only the stalled reader did.
    assert!(
        err.contains("6000 samples integrated, 0 refused, 0 out of order, 0 lost"),
        "{err}"
    );
}

/// Process ids of the children of `pid`.
fn children_of(pid: u32) -> Vec<u32> {
    fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect()
}

fn alive(pid: u32) -> bool {
    fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            // A zombie (state Z) has ended.
            let state = s.rsplit(')').next().unwrap_or("").split_whitespace().next();
            state != Some("Z")
        })
        .unwrap_or(false)
}

#[test]
fn killing_the_parent_ends_every_child_and_the_next_start_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("orphan");
    let mut parent = aidnav()
        .args([
            "live",
            "auv-survey",
            "--quiet",
            "--mode",
            "real-time",
            "--duration-s",
            "600",
        ])
        .arg("-o")
        .arg(dir.path().join("a"))
        .args(["--ipc-prefix", &p])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let kids = loop {
        let k = children_of(parent.id());
        if k.len() >= 4 {
            break k;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "children: {k:?}");
        std::thread::sleep(Duration::from_millis(50));
    };
    // Mid-mission.
    std::thread::sleep(Duration::from_secs(4));
    assert!(kids.iter().all(|&k| alive(k)), "a child ended early");
    let killed = Instant::now();
    parent.kill().unwrap();
    parent.wait().unwrap();
    while kids.iter().any(|&k| alive(k)) {
        assert!(
            killed.elapsed() < Duration::from_secs(20),
            "children still running 20 s after the parent died: {:?}",
            kids.iter().filter(|&&k| alive(k)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    println!(
        "all {} children gone {:.0} ms after kill -9 of the parent",
        kids.len(),
        killed.elapsed().as_secs_f64() * 1e3
    );
    // The next start on the same prefix cleans what the killed parent left.
    let (out, err) = live(
        &dir.path().join("b"),
        &p,
        &["--mode", "lock-step", "--duration-s", "5"],
    );
    assert!(out.status.success(), "{err}");
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

#[test]
fn bad_arguments_are_refused_before_any_child_starts_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["live", "auv-survey", "--mode", "fast", "--speed=-1"],
            "--speed",
        ),
        (
            &["live", "auv-survey", "--mode", "fast", "--speed", "1e9"],
            "--speed",
        ),
        (
            &["live", "auv-survey", "--duration-s", "1e12"],
            "--duration-s",
        ),
        (
            &["live", "auv-survey", "--duration-s", "nan"],
            "--duration-s",
        ),
        (
            &["live", "auv-survey", "--stall-timeout-s", "inf"],
            "--stall-timeout-s",
        ),
        (&["live", "no-such-scenario"], "no-such-scenario"),
        (
            &["live", "auv-survey", "--foxglove", "localhost"],
            "--foxglove: the address must be HOST:PORT",
        ),
        (
            &["live", "auv-survey", "--foxglove", "127.0.0.1:99999"],
            "not a port number",
        ),
        (
            &["live", "auv-survey", "--foxglove", "1.2.3.4:0"],
            "--foxglove 1.2.3.4:0: cannot serve there",
        ),
        (
            &[
                "live",
                "auv-survey",
                "--foxglove",
                "--foxglove-wait-client-s",
                "-1",
            ],
            "--foxglove-wait-client-s must be 0",
        ),
        (
            &["live", "auv-survey", "--foxglove-wait-client-s", "5"],
            "need --foxglove",
        ),
        (
            &[
                "live",
                "auv-survey",
                "--foxglove",
                "--foxglove-wait-client-s",
                "nan",
            ],
            "--foxglove-wait-client-s",
        ),
        (
            &[
                "live",
                "auv-survey",
                "--foxglove",
                "--foxglove-backlog",
                "0",
            ],
            "--foxglove-backlog",
        ),
        (
            &["live", "auv-survey", "--ipc-prefix", "a/b"],
            "--ipc-prefix",
        ),
        (
            &[
                "service",
                "simulator",
                "--scenario",
                "auv-survey",
                "--startup-timeout-s",
                "nan",
            ],
            "--startup-timeout-s",
        ),
        (
            &[
                "service",
                "simulator",
                "--scenario",
                "auv-survey",
                "--ack-timeout-s",
                "inf",
            ],
            "--ack-timeout-s",
        ),
        (
            &["service", "strapdown", "--imu-deadline-ms=-5"],
            "--imu-deadline-ms",
        ),
        (
            &[
                "service",
                "aiding",
                "--scenario",
                "auv-survey",
                "-o",
                "x",
                "--restart-inflation",
                "nan",
            ],
            "--restart-inflation",
        ),
    ];
    for (args, what) in cases {
        let t0 = Instant::now();
        let out = aidnav()
            .args(*args)
            .current_dir(dir.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: not one line:\n{err}");
        assert!(err.contains(what), "{args:?}: {err}");
        assert!(!err.contains("Interrupt"), "{args:?}: {err}");
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "{args:?} took {:?}",
            t0.elapsed()
        );
    }
    // Nothing was started: no output directory, no archive.
    assert!(!dir.path().join("out-live").exists());
}

#[test]
fn real_time_run_of_two_minutes_loses_no_imu_sample() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("rt");
    let (out, err) = live(
        dir.path(),
        &p,
        &["--mode", "real-time", "--duration-s", "120"],
    );
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("12000 samples integrated, 0 refused, 0 out of order, 0 lost"),
        "{err}"
    );
    assert!(
        err.contains("12000 epochs (0 IMU refused, 0 out of order, 0 lost"),
        "{err}"
    );
    let summary = fs::read_to_string(dir.path().join("summary.txt")).unwrap();
    assert!(
        summary.contains("12000 IMU samples, 0 IMU gaps (0 samples lost)"),
        "{summary}"
    );
    let gaps = fs::read_to_string(dir.path().join("archive/gaps.csv")).unwrap();
    assert_eq!(gaps.lines().count(), 1, "{gaps}");
}

#[test]
fn a_one_hour_archive_smoothed_after_the_mission_equals_aidnav_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let off = dir.path().join("off");
    offline(&off, "3600");
    let post = dir.path().join("post");
    // Three segments, each later one starting with 300 records of every stream again, written
    // in batches stream by stream as the archiver drains them.
    let (written, unique) = aidnav_service_smoother::synthesize_archive(
        &off.join("dataset.mcap"),
        &post.join("archive"),
        3,
        300,
        64,
    )
    .unwrap();
    let post_only = || {
        aidnav()
            .args([
                "service",
                "smoother",
                "--scenario",
                "auv-survey",
                "--post-only",
                "-o",
            ])
            .arg(&post)
            .output()
            .unwrap()
    };
    // Alone it takes the directory's lock: into a directory another run holds, refused, and
    // nothing written (it had written its files under the other run's).
    let held = aidnav_core::manifest::lock_dir(&post).unwrap();
    let refused = post_only();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && err.contains("another aidnav run is writing"),
        "{err}"
    );
    assert!(!post.join("filter.csv").exists() && !post.join("truth.csv").exists());
    drop(held);
    let t0 = Instant::now();
    let out = post_only();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    println!(
        "1 h archive ({written} records in 3 segments): smoothed in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let json = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    // Every record repeated across segments was dropped once, nothing else.
    assert!(written > unique + 1000, "{written} {unique}");
    assert_eq!(v["summary"]["duplicates"], written - unique, "{json}");
    assert_eq!(v["summary"]["merged"], unique, "{json}");
    assert_eq!(v["summary"]["archive_imu"], 360_000, "{json}");
    assert_eq!(v["summary"]["archive_imu_gaps"], 0, "{json}");
    assert_same_file(&post.join("filter.csv"), &off.join("filter.csv"));
    assert_same_file(&post.join("smoothed.csv"), &off.join("smoothed.csv"));
    assert_same_file(&post.join("innovations.csv"), &off.join("innovations.csv"));
}

/// One service process with its stderr in a file.
struct Proc {
    name: &'static str,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn log(&self) -> String {
        fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(
    name: &'static str,
    run: &str,
    p: &str,
    dir: &Path,
    extra: &[&str],
    instance: usize,
) -> Proc {
    let log = dir.join(format!("{name}-{instance}.log"));
    let child = aidnav()
        .args(["service", name, "--run", run, "--ipc-prefix", p])
        .args(extra)
        .stderr(Stdio::from(File::create(&log).unwrap()))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    Proc { name, child, log }
}

fn pipeline(run: &str, p: &str, dir: &Path, duration: &str) -> Vec<Proc> {
    let out = dir.to_str().unwrap();
    vec![
        start(
            "smoother",
            run,
            p,
            dir,
            &["--scenario", "auv-survey", "-o", out],
            0,
        ),
        start(
            "aiding",
            run,
            p,
            dir,
            &["--scenario", "auv-survey", "-o", out],
            0,
        ),
        start("strapdown", run, p, dir, &[], 0),
        start("simulator", run, p, dir, &simulator_args(duration), 0),
    ]
}

// The manual pipelines wait for the same readers as `aidnav live`.
const _: () = assert!(aidnav_service_simulator::PIPELINE_IMU_READERS == 3);

fn simulator_args(duration: &str) -> [&str; 8] {
    [
        "--scenario",
        "auv-survey",
        "--mode",
        "real-time",
        "--duration-s",
        duration,
        "--wait-subscribers",
        "3",
    ]
}

fn wait_exit(p: &mut Proc, limit: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if let Some(s) = p.child.try_wait().unwrap() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

/// Wait for every process to end successfully, each given up to `limit`
/// (else the test fails with its log).
fn wait_all_ok(procs: &mut [Proc], limit: Duration) {
    for pr in procs {
        let s = wait_exit(pr, limit);
        assert!(
            s.is_some_and(|s| s.success()),
            "{}: {:?}\n{}",
            pr.name,
            s,
            pr.log()
        );
    }
}

fn signal(p: &Proc, sig: &str) {
    let ok = Command::new("kill")
        .arg(sig)
        .arg(p.child.id().to_string())
        .status()
        .unwrap();
    assert!(ok.success());
}

/// The archive is a reader of the pipeline like the filter: a simulator at the highest speed
/// does not start before the smoother has come, however late, though the filter and the
/// strapdown are ready (with a count of two readers it ran the whole mission before the
/// smoother started).
#[test]
fn a_smoother_that_starts_last_still_archives_the_whole_mission() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("late");
    let run = format!("late{}", std::process::id());
    let out = dir.path().to_str().unwrap().to_owned();
    // Lossless, as `aidnav live` runs every process in fast mode.
    let mission = ["--scenario", "auv-survey", "-o", &out, "--back-pressure"];
    let mut procs = vec![
        start("aiding", &run, &p, dir.path(), &mission, 0),
        start("strapdown", &run, &p, dir.path(), &["--back-pressure"], 0),
    ];
    let mut sim = simulator_args("60").to_vec();
    sim[3] = "fast";
    sim.extend(["--speed", "1000", "--back-pressure"]);
    procs.push(start("simulator", &run, &p, dir.path(), &sim, 0));
    // The filter is READY and the strapdown waits for its initial state: all a simulator
    // counting two readers waited for. The test's readers go before the archive comes (a
    // lossless publisher would wait for them).
    {
        let ctx = Ctx::join("test", &run, &p).unwrap();
        let mut status = ctx.subscriber::<m::FilterStatus>().unwrap();
        let mut nav = ctx.subscriber::<m::NavigationState>().unwrap();
        let (mut ready, mut waiting) = (false, false);
        let t0 = Instant::now();
        while !(ready && waiting) && t0.elapsed() < Duration::from_secs(30) {
            while let Some(r) = status.receive().unwrap() {
                ready |= r.flags & m::STATUS_READY != 0;
            }
            while let Some(r) = nav.receive().unwrap() {
                waiting |= r.flags & m::NAV_WAITING != 0;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(
            ready && waiting,
            "filter ready {ready}, strapdown waiting {waiting}"
        );
    }
    std::thread::sleep(Duration::from_secs(1));
    assert!(
        procs[2].child.try_wait().unwrap().is_none(),
        "the simulator did not wait for the archive: {}",
        procs[2].log()
    );
    procs.push(start("smoother", &run, &p, dir.path(), &mission, 0));
    wait_all_ok(&mut procs, Duration::from_secs(60));
    let gaps = fs::read_to_string(dir.path().join("archive/gaps.csv")).unwrap();
    assert_eq!(gaps.lines().count(), 1, "{gaps}");
    let smoother = procs[3].log();
    assert!(
        smoother.contains(" 0 gaps (0 lost) while archiving")
            && smoother.contains("6000 IMU samples, 0 gaps"),
        "{smoother}"
    );
}

#[test]
fn sigterm_stops_every_process_within_a_second_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("term");
    let run = format!("term{}", std::process::id());
    let mut procs = pipeline(&run, &p, dir.path(), "600");
    std::thread::sleep(Duration::from_secs(4));
    // Mid-mission: the simulator first (else the others would see the mission end), then the
    // consumers.
    for i in [3, 2, 1, 0] {
        let pr = &mut procs[i];
        assert!(
            pr.child.try_wait().unwrap().is_none(),
            "{} ended early: {}",
            pr.name,
            pr.log()
        );
        let t0 = Instant::now();
        signal(pr, "-TERM");
        let status = wait_exit(pr, Duration::from_secs(5));
        let took = t0.elapsed();
        assert!(status.is_some(), "{} did not stop", pr.name);
        assert!(took < Duration::from_secs(1), "{} took {took:?}", pr.name);
    }
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

#[test]
fn killed_processes_restart_and_the_mission_still_ends_smoothed() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("kill");
    let run = format!("kill{}", std::process::id());
    let out = dir.path().to_str().unwrap().to_owned();
    let mut procs = pipeline(&run, &p, dir.path(), "45");
    let kill_restart = |procs: &mut Vec<Proc>, i: usize, down: Duration, extra: &[&str]| {
        let name = procs[i].name;
        signal(&procs[i], "-KILL");
        procs[i].child.wait().unwrap();
        std::thread::sleep(down);
        procs[i] = start(name, &run, &p, dir.path(), extra, 1);
    };
    std::thread::sleep(Duration::from_secs(6));
    kill_restart(&mut procs, 2, Duration::from_millis(500), &[]);
    std::thread::sleep(Duration::from_secs(6));
    kill_restart(
        &mut procs,
        1,
        Duration::from_millis(500),
        &["--scenario", "auv-survey", "-o", &out],
    );
    std::thread::sleep(Duration::from_secs(6));
    // Down for longer than the IMU stream's history: a real gap in the archive.
    kill_restart(
        &mut procs,
        0,
        Duration::from_secs(7),
        &["--scenario", "auv-survey", "-o", &out],
    );
    std::thread::sleep(Duration::from_secs(3));
    // The data source: the restarted simulator resumes the running mission where the
    // strapdown stopped integrating, numbering every stream on as one run.
    kill_restart(&mut procs, 3, Duration::from_secs(1), &simulator_args("45"));
    wait_all_ok(&mut procs, Duration::from_secs(90));
    let strapdown = procs[2].log();
    assert!(
        strapdown.contains("starting from the filter's correction"),
        "{strapdown}"
    );
    let aiding = procs[1].log();
    assert!(aiding.contains("restarted at IMU epoch"), "{aiding}");
    let sim = procs[3].log();
    for l in sim
        .lines()
        .chain(strapdown.lines())
        .filter(|l| l.contains("resum") || l.contains("integrated"))
    {
        println!("{l}");
    }
    assert!(
        sim.contains("resuming the running mission after it") && sim.contains("resumed at t = "),
        "{sim}"
    );
    // The strapdown integrated every sample the resumed simulator sent: nothing refused (a
    // sample sent twice would be, being no later than the state), out of order or lost. The
    // stream history older than its own restart state is counted apart, as skipped.
    assert!(
        strapdown.contains(" 0 refused, 0 out of order, 0 lost"),
        "{strapdown}"
    );
    // The archiver continued in a second segment and the gap is recorded.
    let segs: Vec<_> = fs::read_dir(dir.path().join("archive"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("segment-"))
        .collect();
    assert_eq!(segs.len(), 2);
    let summary = fs::read_to_string(dir.path().join("summary.txt")).unwrap();
    let line = summary.lines().find(|l| l.starts_with("archive")).unwrap();
    assert!(!line.contains(" 0 IMU gaps"), "{line}");
    let gaps = fs::read_to_string(dir.path().join("archive/gaps.csv")).unwrap();
    assert!(gaps.lines().count() >= 2, "{gaps}");
    // The smoothed result exists and stays on the truth (the filter and smoother bridged the
    // restarts and the archive gap).
    let smoothed = Table::read(&dir.path().join("smoothed.csv"));
    let truth = Table::read(&dir.path().join("truth.csv"));
    assert!(smoothed.rows.len() > 300);
    assert_on_truth("smoothed", &smoothed, &truth);
    let live = Table::read(&dir.path().join("live-filter.csv"));
    assert_on_truth("live filter", &live, &truth);
}

#[test]
fn bad_messages_are_refused_and_counted_and_never_reach_the_state() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("bad");
    let run = format!("bad{}", std::process::id());
    let mut procs = pipeline(&run, &p, dir.path(), "20");
    std::thread::sleep(Duration::from_secs(5));
    let ctx = Ctx::join("test", &run, &p).unwrap();
    let mut imu = ctx.publisher::<m::ImuSample>().unwrap();
    let mut scalar = ctx.publisher::<m::ScalarMeasurement>().unwrap();
    let mut pos = ctx.publisher::<m::PositionFix>().unwrap();
    let mut nav = ctx.publisher::<m::NavigationState>().unwrap();
    let good_imu = m::ImuSample {
        t_s: 1e6,
        dtheta_ib_b: [0.0; 3],
        dv_ib_b: [0.0, 0.0, -0.098],
        dt_s: 0.01,
        ..Default::default()
    };
    let mut bad = good_imu;
    bad.dv_ib_b[0] = f64::NAN;
    imu.send(bad).unwrap();
    let mut bad = good_imu;
    bad.dv_ib_b[0] = 1e9; // 10^8 g
    imu.send(bad).unwrap();
    let mut bad = good_imu;
    bad.dtheta_ib_b[2] = f64::INFINITY;
    let seq = imu.send(bad).unwrap();
    // The same sequence number again: refused by the sequence check.
    bad.header.seq = seq;
    imu.send_raw(bad).unwrap();
    let depth = m::ScalarMeasurement {
        t_s: 8.0,
        sensor: 2,
        kind: m::SCALAR_DEPTH,
        value: f64::NAN,
        sigma: 0.1,
        ..Default::default()
    };
    scalar.send(depth).unwrap();
    scalar
        .send(m::ScalarMeasurement {
            value: 1e9,
            ..depth
        })
        .unwrap();
    let seq = scalar
        .send(m::ScalarMeasurement {
            sigma: f64::NAN,
            ..depth
        })
        .unwrap();
    scalar
        .send_raw(m::ScalarMeasurement {
            header: m::Header { seq, t_ns: 0 },
            ..depth
        })
        .unwrap();
    pos.send(m::PositionFix {
        t_s: 8.0,
        n_e: [3.0, 0.0, 0.0],
        h_m: 0.0,
        sigma_horizontal_m: 1.0,
        sigma_height_m: f64::NAN,
        ..Default::default()
    })
    .unwrap();
    // Valid values with timestamps out of order: an IMU sample from 4 s in the past (the
    // mission is at about 5 s), refused as not later than the state, and a depth stamped
    // before the mission start, refused as out of order (a depth a few seconds late is no
    // longer refused: the estimator replays it within its 5 s window, and the gate takes a
    // wrong one).
    imu.send(m::ImuSample {
        t_s: 1.0,
        ..good_imu
    })
    .unwrap();
    scalar
        .send(m::ScalarMeasurement {
            t_s: -10.0,
            value: 30.0,
            ..depth
        })
        .unwrap();
    let mut n = m::NavigationState::default();
    // A valid position, so that the NaN attitude is what is refused.
    n.nav.c_el = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    n.nav.c_lb = [f64::NAN; 9];
    n.imu_seq = u64::MAX - 1;
    nav.send(n).unwrap();
    for w in [m::Wake::Strapdown, m::Wake::Aiding] {
        ctx.waker(w).unwrap().wake();
    }
    wait_all_ok(&mut procs, Duration::from_secs(60));
    let sd = procs[2].log();
    let count = |log: &str, what: &str| -> u64 {
        let i = log.find(what).unwrap_or_else(|| panic!("{what} in {log}"));
        let head = &log[..i];
        head.rsplit([' ', '(', ','])
            .find(|w| !w.is_empty())
            .unwrap()
            .parse()
            .unwrap()
    };
    // Three bad values and the sample from the past.
    assert!(count(&sd, " refused, ") >= 4, "{sd}");
    assert!(count(&sd, " out of order") >= 1, "{sd}");
    assert!(sd.contains("dv_ib_b is not finite"), "{sd}");
    let ad = procs[1].log();
    assert!(ad.contains("depth_m is not finite"), "{ad}");
    assert!(ad.contains("|n_e|"), "{ad}");
    assert!(ad.contains("c_lb is not finite"), "{ad}");
    assert!(count(&ad, " navigation states refused") >= 1, "{ad}");
    // Malformed: the NaN sigma, the NaN and the absurd depth, the fix with |n| = 3; out of
    // order: the repeated sequence number and the depth out of time order.
    assert!(count(&ad, " malformed") >= 4, "{ad}");
    assert!(count(&ad, " out of order, ") >= 1, "{ad}");
    let i = ad.find(" malformed").unwrap();
    assert!(count(&ad[i..], " out of order, ") >= 2, "{ad}");
    // The filter, fed the raw IMU too, refused the bad samples and the one from the past.
    assert!(count(&ad, " IMU refused") >= 4, "{ad}");
    // Nothing reached the state: the filter stays on the truth with finite numbers.
    let live = Table::read(&dir.path().join("live-filter.csv"));
    let truth = Table::read(&dir.path().join("truth.csv"));
    assert_on_truth("live filter", &live, &truth);
}

#[test]
fn a_strapdown_that_keeps_an_old_correction_id_is_resynchronised() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("resync");
    let run = format!("resync{}", std::process::id());
    let mut procs = pipeline(&run, &p, dir.path(), "20");
    let ctx = Ctx::join("test", &run, &p).unwrap();
    let mut status = ctx.subscriber::<m::FilterStatus>().unwrap();
    let mut nav = ctx.subscriber::<m::NavigationState>().unwrap();
    let mut corr = ctx.publisher::<m::FilterCorrection>().unwrap();
    // Mid-mission: the filter's run id and latest id, the strapdown's latest state.
    let t0 = Instant::now();
    let (mut st, mut n) = (None, None);
    while t0.elapsed() < Duration::from_secs(30) {
        while let Some(r) = status.receive().unwrap() {
            st = Some(*r);
        }
        while let Some(r) = nav.receive().unwrap() {
            if r.flags == 0 {
                n = Some(*r);
            }
        }
        if let (Some(s), Some(v)) = (&st, &n)
            && v.nav.t_s > 5.0
            && s.last_correction_id > 3
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let (st, n) = (st.unwrap(), n.unwrap());
    // A correction the strapdown takes (valid, of the filter's run, its own latest state) but
    // with an id far ahead: from then on it refuses the filter's corrections as stale, and its
    // states keep that id: the filter must notice and resynchronise.
    let ahead = st.last_correction_id + 1000;
    corr.update_connections();
    std::thread::sleep(Duration::from_millis(100));
    corr.send(m::FilterCorrection {
        id: ahead,
        epoch_imu_seq: n.imu_seq,
        kind: m::CORRECTION_UPDATE,
        run_id: st.run_id,
        nav: n.nav,
        compensation: n.compensation,
        ..Default::default()
    })
    .unwrap();
    ctx.waker(m::Wake::Strapdown).unwrap().wake();
    drop(status);
    drop(nav);
    wait_all_ok(&mut procs, Duration::from_secs(60));
    let sd = procs[2].log();
    assert!(sd.contains("refused: correction id (stale)"), "{sd}");
    let ad = procs[1].log();
    assert!(ad.contains("sending the current state again"), "{ad}");
    let resyncs: u64 = ad
        .split(" corrections, ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("{ad}"));
    assert!(resyncs >= 1, "{ad}");
    // After the resynchronisation the filter (and so the strapdown it corrects) stays on the
    // truth.
    let live = Table::read(&dir.path().join("live-filter.csv"));
    let truth = Table::read(&dir.path().join("truth.csv"));
    let score = assert_on_truth("live filter", &live, &truth);
    println!(
        "{resyncs} resynchronisations; live filter within {:.2} m of the truth",
        score.worst_m
    );
}

/// The Foxglove live view through `aidnav live --foxglove`: a WebSocket client of the
/// Foxglove protocol (the `foxglove.sdk.v1` subprotocol, its JSON advertisements and binary
/// message frames) subscribes before the mission starts (`--foxglove-wait-client-s`), and
/// receives every navigation state the strapdown published from then on, with contiguous
/// sequence numbers, every IMU epoch of the mission once, every innovation the filter made,
/// and decodes them with the archive's schemas.
#[test]
fn the_foxglove_live_view_serves_every_navigation_state() {
    foxglove_view(std::time::Duration::ZERO);
}

/// The same with a client that connects 3 s after the view started: by then the strapdown has
/// its initial state from the filter and publishes nothing until the first IMU sample, which
/// waits for the client. The view serves the client the newest state from before the mission
/// (a waiting one), and the run goes on (before, it waited for a state that could not come
/// and ended after `--foxglove-wait-client-s`; seen under a CPU hog in 2 of 26 runs).
#[test]
fn a_foxglove_client_that_comes_late_still_gets_the_whole_mission() {
    foxglove_view(std::time::Duration::from_secs(3));
}

/// Run the live view, connect a client after `delay`, and check what it was served.
fn foxglove_view(delay: std::time::Duration) {
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;

    let dir = tempfile::tempdir().unwrap();
    let p = prefix("fox");
    let out = dir.path().join("live");
    let FoxRun {
        mut child,
        reader,
        port,
    } = live_with_foxglove(
        &p,
        &out,
        &["--speed", "20", "--foxglove-wait-client-s", "60"],
    );
    std::thread::sleep(delay);
    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, resp) = tungstenite::connect(req).unwrap();
    assert_eq!(
        resp.headers()["Sec-WebSocket-Protocol"].to_str().unwrap(),
        "foxglove.sdk.v1"
    );
    // Advertisements: every channel with its schema.
    let mut channels: Vec<serde_json::Value> = Vec::new();
    while channels.len() < 4 {
        if let Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                channels.extend(v["channels"].as_array().unwrap().iter().cloned());
            }
        }
    }
    let find = |topic: &str| {
        channels
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {channels:?}"))
            .clone()
    };
    let nav_ch = find("/live/nav");
    assert_eq!(nav_ch["encoding"], "cdr");
    assert_eq!(nav_ch["schemaEncoding"], "ros2msg");
    assert_eq!(
        nav_ch["schema"].as_str().unwrap(),
        aidnav_service_common::live_cdr::schema::NAV_STATE.1
    );
    let topics = [
        "/live/nav",
        "/live/status",
        "/live/innovation",
        "/live/location",
    ];
    let subs: Vec<serde_json::Value> = topics
        .iter()
        .enumerate()
        .map(|(k, t)| serde_json::json!({ "id": k, "channelId": find(t)["id"] }))
        .collect();
    ws.send(Message::text(
        serde_json::json!({ "op": "subscribe", "subscriptions": subs }).to_string(),
    ))
    .unwrap();
    // Every message until the server closes at the mission's end.
    let mut navs = Vec::new();
    let mut nav_bytes = Vec::new();
    let mut statuses = 0usize;
    let mut innovations = Vec::new();
    let mut locations = 0usize;
    loop {
        let msg = match ws.read() {
            Ok(m) => m,
            Err(_) => break,
        };
        let Message::Binary(b) = msg else {
            if matches!(msg, Message::Close(_)) {
                break;
            }
            continue;
        };
        assert_eq!(b[0], 1, "not a message-data frame");
        let sub = u32::from_le_bytes(b[1..5].try_into().unwrap()) as usize;
        let payload = &b[13..];
        match topics[sub] {
            "/live/nav" => {
                navs.push(aidnav_service_common::live_cdr::decode_nav(payload).unwrap());
                nav_bytes.push(payload.to_vec());
            }
            "/live/status" => {
                aidnav_service_common::live_cdr::decode_status(payload).unwrap();
                statuses += 1;
            }
            "/live/innovation" => innovations
                .push(aidnav_service_common::live_cdr::decode_innovation(payload).unwrap()),
            _ => locations += 1,
        }
    }
    let status = child.wait().unwrap();
    let err = reader.join().unwrap();
    assert!(status.success(), "{err}");
    println!(
        "foxglove: {} navigation states, {statuses} status, {} innovations, {locations} locations",
        navs.len(),
        innovations.len()
    );
    // Contiguous stream numbers, and the mission whole: the first state the client got was
    // still a waiting one, and every IMU epoch 0..1999 came once as a first integration.
    assert!(!navs.is_empty());
    for w in navs.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1, "a navigation state was missed");
    }
    assert!(
        navs[0].flags & m::NAV_WAITING != 0,
        "the client missed the start"
    );
    let mut first: Vec<u64> = navs
        .iter()
        .filter(|v| v.flags & (m::NAV_WAITING | m::NAV_REINTEGRATED | m::NAV_DEGRADED) == 0)
        .map(|v| v.imu_seq)
        .collect();
    first.sort_unstable();
    assert_eq!(first, (0..2000).collect::<Vec<u64>>());
    // Decoded with the archive's schema: the survey's area and the filter's corrections.
    let last = navs.last().unwrap();
    assert!(
        (last.readable[0] - 63.4).abs() < 0.1 && (last.readable[1] - 10.4).abs() < 0.1,
        "{:?}",
        last.readable
    );
    assert!(last.correction_id > 0);
    assert!(statuses > 0 && locations > 0);
    // Every innovation of the live filter, numbered from its first, the same as archived,
    // and the first-time ones as many as the after-mission pass has rows in innovations.csv.
    for (k, i) in innovations.iter().enumerate() {
        assert_eq!(i.header.seq, k as u64);
        assert!(i.outcome <= m::INNOVATION_REFUSED);
    }
    // The archive holds the same messages in the same schema: from the client's first state
    // on, the archive's /live/nav payloads are the client's, byte for byte, to the last.
    let seg = fs::read(out.join("archive/segment-000.mcap")).unwrap();
    let mut archived: Vec<(u32, Vec<u8>)> = Vec::new();
    let mut schema_ok = false;
    for msg in mcap::MessageStream::new(&seg).unwrap() {
        let msg = msg.unwrap();
        if msg.channel.topic == "/live/nav" {
            let sch = msg.channel.schema.as_ref().unwrap();
            schema_ok = sch.encoding == "ros2msg"
                && msg.channel.message_encoding == "cdr"
                && *sch.data
                    == *aidnav_service_common::live_cdr::schema::NAV_STATE
                        .1
                        .as_bytes();
            archived.push((msg.sequence, msg.data.into_owned()));
        }
    }
    assert!(schema_ok, "the archive's /live/nav schema differs");
    let from = archived
        .iter()
        .position(|(seq, _)| u64::from(*seq) == navs[0].seq)
        .expect("the client's first state is not in the archive");
    let tail: Vec<&Vec<u8>> = archived[from..].iter().map(|(_, b)| b).collect();
    assert_eq!(
        tail.len(),
        nav_bytes.len(),
        "archive and client differ in count"
    );
    assert!(tail.iter().zip(&nav_bytes).all(|(a, b)| *a == b));
    // (compared as bytes: a refused measurement's NIS is NaN)
    let bytes = |v: &[m::FilterInnovation]| -> Vec<Vec<u8>> {
        v.iter().map(|i| m::as_bytes(i).to_vec()).collect()
    };
    assert_eq!(bytes(&innovations), bytes(&archived_innovations(&out)));
    let rows = rows_of(&out.join("innovations.csv"));
    let first_time = innovations.iter().filter(|i| i.replayed == 0).count();
    assert_eq!(first_time, rows);
    assert!(
        innovations
            .iter()
            .any(|i| i.outcome == m::INNOVATION_USED && i.nis.is_finite()),
        "no used measurement"
    );
}

/// A live view that stalls past `--stall-timeout-s` in a lossless mode: the publishers give it
/// up (their FINISHED status may be among what it loses), and the run still ends, RED, with
/// the losses named and exit code 3 (it used to wait for a FINISHED that never came, forever).
#[test]
fn a_stalled_live_view_is_given_up_and_the_run_still_ends_red() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("foxstall");
    let FoxRun {
        mut child, reader, ..
    } = live_with_foxglove(
        &p,
        &dir.path().join("live"),
        &["--speed", "10", "--stall-timeout-s", "2"],
    );
    let parent = child.id();
    let bridge = children_of(parent)
        .into_iter()
        .find(|c| {
            fs::read_to_string(format!("/proc/{c}/cmdline"))
                .is_ok_and(|s| s.contains("foxglove\0--run"))
        })
        .expect("the foxglove child");
    std::thread::sleep(Duration::from_millis(500));
    signal_pid(bridge, "STOP");
    std::thread::sleep(Duration::from_secs(4));
    signal_pid(bridge, "CONT");
    // The run ends by itself (the test's own deadline is generous).
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("the run did not end within 120 s of the stall");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let err = reader.join().unwrap();
    println!("ended {:.1} s after the stall", t0.elapsed().as_secs_f64());
    assert_eq!(status.code(), Some(3), "{err}");
    assert!(
        err.contains("RED") && err.contains("could not take"),
        "{err}"
    );
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

/// A running `aidnav live --mode fast --duration-s 20 --foxglove 127.0.0.1:0` of the AUV
/// survey, once its bridge has said where it serves.
struct FoxRun {
    child: Child,
    /// The whole stderr, when the run has ended.
    reader: std::thread::JoinHandle<String>,
    /// The bridge's port.
    port: u16,
}

fn live_with_foxglove(p: &str, out: &Path, extra: &[&str]) -> FoxRun {
    use std::io::{BufRead, BufReader};
    let mut child = aidnav()
        .args(["live", "auv-survey", "--quiet", "--mode", "fast"])
        .args(["--duration-s", "20", "--foxglove", "127.0.0.1:0"])
        .args(extra)
        .args(["--ipc-prefix", p, "-o"])
        .arg(out)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for l in BufReader::new(err).lines().map_while(Result::ok) {
            let _ = tx.send(l.clone());
            all.push_str(&l);
            all.push('\n');
        }
        all
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    let port = loop {
        let l = rx
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .expect("no `serving on` line from the Foxglove process");
        if let Some(rest) = l.split("serving on ws://127.0.0.1:").nth(1) {
            break rest.trim().parse().unwrap();
        }
    };
    FoxRun {
        child,
        reader,
        port,
    }
}

fn signal_pid(pid: u32, sig: &str) {
    let s = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .status()
        .unwrap();
    assert!(s.success());
}

/// Loss across a restarted source is counted: a second publisher that numbers on from the
/// first (as a resuming simulator does) loses nothing; one that skips a number loses one. This
/// is what makes the kill test's "0 lost" across the simulator's restart a check that can fail.
#[test]
fn a_restarted_source_that_skips_a_number_is_counted_as_lost() {
    let p = prefix("restart-seq");
    let run = format!("restartseq{}", std::process::id());
    let ctx = Ctx::join("test", &run, &p).unwrap();
    let mut sub = ctx.subscriber::<m::ScalarMeasurement>().unwrap();
    let receive_all = |sub: &mut aidnav_service_common::Sub<m::ScalarMeasurement>| {
        let mut lost = Vec::new();
        while let Some(r) = sub.receive().unwrap() {
            lost.push(r.lost_before);
        }
        lost
    };
    // The first source sends three messages and stops.
    let mut first = ctx.publisher::<m::ScalarMeasurement>().unwrap();
    for _ in 0..3 {
        first.send(m::ScalarMeasurement::default()).unwrap();
    }
    let next = first.next_seq();
    assert_eq!(receive_all(&mut sub), vec![0, 0, 0]);
    drop(first);
    // Its successor numbers on exactly: nothing lost.
    let mut second = ctx.publisher::<m::ScalarMeasurement>().unwrap();
    while second.next_seq() < next {
        second.skip();
    }
    second.send(m::ScalarMeasurement::default()).unwrap();
    assert_eq!(receive_all(&mut sub), vec![0]);
    assert_eq!(sub.stats.lost, 0);
    let next = second.next_seq();
    drop(second);
    // A successor that resumes one message late: one lost, counted.
    let mut third = ctx.publisher::<m::ScalarMeasurement>().unwrap();
    while third.next_seq() < next + 1 {
        third.skip();
    }
    third.send(m::ScalarMeasurement::default()).unwrap();
    assert_eq!(receive_all(&mut sub), vec![1]);
    assert_eq!(
        (sub.stats.lost, sub.stats.gaps, sub.stats.publishers),
        (1, 1, 3)
    );
    // A producer with its own numbering from the start (a test rig beside a running source)
    // is not loss.
    let mut rig = ctx.publisher::<m::ScalarMeasurement>().unwrap();
    rig.send(m::ScalarMeasurement::default()).unwrap();
    assert_eq!(receive_all(&mut sub), vec![0]);
    assert_eq!(sub.stats.lost, 1);
}

/// The iceoryx2 limit the start of every pipeline process is built around
/// (services/README.md): a subscriber created before its publisher is not yet a connected
/// receiver, and what the publisher sends before the subscriber next reads fills its buffer
/// and is then dropped without the publisher knowing (no back-pressure, no count: the loss
/// shows only as a gap). Once the subscriber has connected (`Sub::connect`, which a `StartGate` does), the
/// publisher sees the full buffer: here, without back-pressure, it counts what it drops.
#[test]
fn a_publisher_sees_a_full_subscriber_only_once_the_subscriber_has_connected() {
    let p = prefix("connect");
    let run = format!("connect{}", std::process::id());
    let ctx = Ctx::join("test", &run, &p).unwrap();
    let buffer = <m::Truth as m::Stream>::QOS.buffer as u64;
    let over = |connect: bool| {
        let mut sub = ctx.subscriber::<m::Truth>().unwrap();
        let mut publisher = ctx.publisher::<m::Truth>().unwrap();
        if connect {
            sub.connect().unwrap();
        }
        for _ in 0..buffer + 100 {
            publisher.send(m::Truth::default()).unwrap();
        }
        (publisher.dropped(), sub.drain().unwrap())
    };
    // Not connected: the buffer's worth arrives, the rest is gone and nobody counted it.
    let before = over(false);
    // Connected: the same buffer's worth, and the publisher counted the 100 it dropped.
    let after = over(true);
    println!(
        "{} messages to a subscriber of buffer {buffer}: not connected, {} arrive and the publisher counts {} dropped; connected, {} arrive and it counts {} dropped",
        buffer + 100,
        before.1,
        before.0,
        after.1,
        after.0
    );
    assert_eq!(before, (0, buffer));
    assert_eq!(after, (100, buffer));
    // What the processes' loops take of one stream in one pass: at most PER_PASS, so that a
    // stream that always has something waiting does not keep them from the others.
    let per = aidnav_service_common::PER_PASS as u64;
    assert!(buffer > per);
    let mut sub = ctx.subscriber::<m::Truth>().unwrap();
    let mut publisher = ctx.publisher::<m::Truth>().unwrap();
    sub.connect().unwrap();
    for _ in 0..buffer {
        publisher.send(m::Truth::default()).unwrap();
    }
    let mut passes = Vec::new();
    loop {
        let (n, full) = sub.take_pass(|_| Ok(())).unwrap();
        passes.push(n);
        if !full {
            break;
        }
    }
    assert_eq!(passes.iter().sum::<u64>(), buffer);
    assert!(passes.iter().all(|&n| n <= per), "{passes:?}");
    assert_eq!(passes.len() as u64, buffer / per + 1, "{passes:?}");
}

/// The filter and the archive count as IMU readers (which starts the simulator) only once
/// every stream they take has a publisher and they are connected to it: not while the
/// strapdown's navigation stream has none. Meanwhile the archive keeps reading what comes (a
/// long wait before the mission, e.g. for a live-view client, must not fill a buffer): 2000
/// truth records sent without loss (back-pressure) while it waits are all archived.
#[test]
fn the_filter_and_the_archive_become_imu_readers_only_once_every_stream_has_a_publisher() {
    use aidnav_core::frames::Vec3;
    use aidnav_core::nvector::Position;
    use aidnav_core::rotation::Euler;
    use aidnav_core::strapdown::NavState;
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("await");
    let run = format!("await{}", std::process::id());
    // Every stream of the simulator, none of the strapdown, before the processes start (so
    // that the smoother's first word on what it waits for names the navigation stream alone);
    // lossless, a reader given up after 10 s.
    let ctx = Ctx::new(
        "test",
        &aidnav_service_common::CommonArgs {
            run: run.clone(),
            ipc_prefix: Some(p.clone()),
            back_pressure: true,
            stall_timeout_s: 10.0,
            ..Default::default()
        },
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    let imu = ctx.publisher::<m::ImuSample>().unwrap();
    let mut truth = ctx.publisher::<m::Truth>().unwrap();
    let _sim = (
        ctx.publisher::<m::PositionFix>().unwrap(),
        ctx.publisher::<m::ScalarMeasurement>().unwrap(),
        ctx.publisher::<m::VectorMeasurement>().unwrap(),
        ctx.publisher::<m::MissionControl>().unwrap(),
    );
    let out = dir.path().to_str().unwrap();
    let mission = ["--scenario", "auv-survey", "-o", out];
    let mut procs = [
        start("smoother", &run, &p, dir.path(), &mission, 0),
        start("aiding", &run, &p, dir.path(), &mission, 0),
    ];
    // The smoother in its loop, waiting (it says so after 1 s of it); the filter waits for a
    // strapdown's state: no IMU reader.
    let logs = |procs: &[Proc]| format!("{}\n{}", procs[0].log(), procs[1].log());
    let t0 = Instant::now();
    while !procs[0]
        .log()
        .contains("waiting for publishers of nav/state\n")
    {
        assert!(t0.elapsed() < Duration::from_secs(30), "{}", logs(&procs));
        std::thread::sleep(Duration::from_millis(10));
    }
    // Valid truth records, so that each is archived (not refused as a value).
    let state = NavState::new(
        0.0,
        Position::from_lat_lon(63.4f64.to_radians(), 10.4f64.to_radians(), 0.0).unwrap(),
        Vec3::new(0.0, 0.0, 0.0),
        Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw: 0.0,
        },
        0.0,
    );
    let mut record = m::Truth {
        nav: aidnav_service_common::convert::nav_fields(&state),
        ..Default::default()
    };
    for k in 0..2000 {
        record.header.t_ns = k * 10_000_000;
        truth.send(record).unwrap();
    }
    assert_eq!(truth.dropped(), 0, "{}", logs(&procs));
    assert_eq!(imu.subscribers(), 0, "{}", logs(&procs));
    // The strapdown's stream appears, with a strapdown's waiting state: both become IMU
    // readers.
    let mut nav = ctx.publisher::<m::NavigationState>().unwrap();
    nav.send(m::NavigationState {
        flags: m::NAV_WAITING,
        ..Default::default()
    })
    .unwrap();
    let t0 = Instant::now();
    while imu.subscribers() < 2 {
        assert!(t0.elapsed() < Duration::from_secs(30), "{}", logs(&procs));
        std::thread::sleep(Duration::from_millis(10));
    }
    // The archive, stopped: every truth record archived, no gap.
    signal_pid(procs[0].child.id(), "TERM");
    assert!(procs[0].child.wait().unwrap().success(), "{}", logs(&procs));
    let log = procs[0].log();
    assert!(log.contains(" 0 gaps (0 lost) while archiving"), "{log}");
    let segment = fs::read(dir.path().join("archive/segment-000.mcap")).unwrap();
    let archived = mcap::MessageStream::new(&segment)
        .unwrap()
        .map(|msg| msg.unwrap())
        .filter(|msg| msg.channel.topic == aidnav_core::dataset::TRUTH_TOPIC)
        .count();
    assert_eq!(archived, 2000, "{log}");
}

/// The car without its rest stream, as a vehicle computer without a standstill signal runs
/// it: `[estimator.rest]` makes the aiding process detect the stands from the IMU and the
/// odometer (`aidnav_core::filter::estimator::RestStream`), the after-mission smoother does the
/// same on the archive, and the lock-step result equals the offline estimator's byte for byte;
/// the detector's ZARU are applied in the stand at the start.
#[test]
fn a_car_without_a_rest_stream_detects_its_stands_live() {
    let dir = tempfile::tempdir().unwrap();
    let text = aidnav_core::sim::builtin::scenario("car-gnss").unwrap().1;
    let zaru = "\n[[sensor]]\nname = \"zaru\"\nkind = \"zaru\"\nsigma_deg_per_s = 0.01\ntiming = { rate_hz = 10.0 }\n";
    assert!(text.contains(zaru));
    let first_sensor = text.find("[[sensor]]").unwrap();
    let mut detecting = text.replacen(zaru, "\n", 1);
    detecting.insert_str(
        first_sensor,
        "[estimator.rest]\nodometer = \"odometer\"\n\n",
    );
    let scenario = dir.path().join("car-detecting.toml");
    fs::write(&scenario, &detecting).unwrap();
    let scenario = scenario.to_str().unwrap();
    let p = prefix("rest");
    let live_dir = dir.path().join("live");
    let (out, err) = live_scenario(
        &live_dir,
        &p,
        scenario,
        &["--mode", "lock-step", "--duration-s", "60"],
    );
    assert!(out.status.success(), "{err}");
    let off = dir.path().join("off");
    offline_scenario(&off, scenario, "60");
    check_lossless_run(&live_dir, &off, &err, 6000);
    let summary = fs::read_to_string(live_dir.join("live-summary.txt")).unwrap();
    println!("{summary}");
    let line = summary
        .lines()
        .find(|l| l.starts_with("rest "))
        .unwrap_or_else(|| panic!("no rest sensor in {summary}"));
    let f: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(f[1], "zaru", "{line}");
    // The stand is 30 s; the first second fills the window.
    let used: u64 = f[2].parse().unwrap();
    assert!((280..=291).contains(&used), "{line}");
    assert!(summary.contains("rest detection"), "{summary}");
    assert!(
        !summary.lines().any(|l| l.starts_with("zaru ")),
        "the scenario's own ZARU: {summary}"
    );
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
    // The odometer 1.5 s late: the detector's ZARU come late and are replayed, each replay's
    // events followed in the same feed by the record's own; only the measurements applied
    // again are marked replayed (the first-time ones are the after-mission pass's rows), and
    // the aiding process counts each used measurement once (the after-mission pass's count).
    let late = detecting.replace(
        "scale_factor_ppm = 3000.0\n",
        "scale_factor_ppm = 3000.0\ndelivery_delay_s = 1.5\n",
    );
    assert_ne!(late, detecting);
    let scenario = dir.path().join("car-detecting-late.toml");
    fs::write(&scenario, &late).unwrap();
    let p = prefix("restlate");
    let late_dir = dir.path().join("late");
    let (out, err) = live_scenario(
        &late_dir,
        &p,
        scenario.to_str().unwrap(),
        &["--mode", "lock-step", "--duration-s", "60"],
    );
    assert!(out.status.success(), "{err}");
    let innov = archived_innovations(&late_dir);
    let replayed = innov.iter().filter(|i| i.replayed == 1).count();
    let rows = rows_of(&late_dir.join("innovations.csv"));
    println!(
        "late odometer: {} innovations, {replayed} of them replays, {rows} rows after the mission",
        innov.len()
    );
    assert!(replayed > 0, "no replayed update marked");
    assert_eq!(innov.len() - replayed, rows);
    // The aiding process's count of used measurements (its log's summary line) against the
    // after-mission pass's, sensor by sensor summed.
    let after = fs::read_to_string(late_dir.join("summary.txt")).unwrap();
    let mut in_table = false;
    let mut used_after = 0;
    for l in after.lines() {
        if l.starts_with("sensor ") {
            in_table = true;
        } else if in_table {
            // name, kind, used, refused, ...: the table ends where the columns do
            let f: Vec<&str> = l.split_whitespace().collect();
            match (
                f.get(2).map(|x| x.parse::<u64>()),
                f.get(3).map(|x| x.parse::<u64>()),
            ) {
                (Some(Ok(n)), Some(Ok(_))) => used_after += n,
                _ => break,
            }
        }
    }
    let live_used: u64 = err
        .split(" measurements used")
        .next()
        .and_then(|a| a.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no used count in {err}"));
    assert_eq!(live_used, used_after, "{after}");
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}
