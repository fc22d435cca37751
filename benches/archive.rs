//! After-mission smoothing of a long live archive in bounded memory: the ready-made 24 h AUV
//! survey (`config/scenarios/auv-24h.toml`: 100 Hz IMU, 27 states) simulated into a dataset,
//! written as an archive of three segments the way restarted archivers leave them (every later
//! segment starting with the last 300 records of each stream again, records written in
//! batches stream by stream), then `aidnav service smoother --post-only` over it: its wall
//! time and peak resident memory (getrusage of the waited-for child; bar: below 256 MB).
//!
//! `cargo bench --bench archive` (about 20 min and 4 GB of disk in a temporary directory);
//! `AIDNAV_ARCHIVE_HOURS=1` for a shorter mission.

use std::process::Command;
use std::time::Instant;

fn exe() -> std::path::PathBuf {
    let me = std::env::current_exe().unwrap();
    me.parent().unwrap().parent().unwrap().join("aidnav")
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // Second stage: a fresh process whose only child is the smoother, so that the children's
    // peak RSS is the smoother's alone.
    if args.len() == 3 && args[1] == "post" {
        let t0 = Instant::now();
        let out = Command::new(exe())
            .args([
                "service",
                "smoother",
                "--scenario",
                "auv-24h",
                "--post-only",
                "-o",
            ])
            .arg(&args[2])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let (_, rss) = aidnav_ipc::os::cpu_and_peak_rss(aidnav_ipc::os::Usage::Children).unwrap();
        println!(
            "after-mission pass: {:.1} s wall, peak resident memory {:.1} MB (bar: < 256 MB)",
            t0.elapsed().as_secs_f64(),
            rss as f64 / 1e6
        );
        println!("{}", String::from_utf8_lossy(&out.stdout).trim());
        // The bar fails the benchmark loudly, not only in its printout.
        if rss as f64 > 256e6 {
            eprintln!("peak resident memory above the 256 MB bar");
            std::process::exit(1);
        }
        return;
    }
    let hours: f64 = std::env::var("AIDNAV_ARCHIVE_HOURS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(24.0);
    let dir = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    let s = Command::new(exe())
        .args(["simulate", "auv-24h", "--duration-s"])
        .arg((hours * 3600.0).to_string())
        .arg("-o")
        .arg(dir.path().join("sim"))
        .output()
        .unwrap();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    println!("{hours} h simulated in {:.1} s", t0.elapsed().as_secs_f64());
    let t0 = Instant::now();
    let post = dir.path().join("post");
    let (written, unique) = aidnav_service_smoother::synthesize_archive(
        &dir.path().join("sim/dataset.mcap"),
        &post.join("archive"),
        3,
        300,
        64,
    )
    .unwrap();
    // The dataset is not needed any more: only the archive is read.
    std::fs::remove_dir_all(dir.path().join("sim")).unwrap();
    println!(
        "archive: {written} records ({unique} unique) in 3 segments, written in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let me = std::env::current_exe().unwrap();
    let st = Command::new(me).arg("post").arg(&post).status().unwrap();
    assert!(st.success());
}
