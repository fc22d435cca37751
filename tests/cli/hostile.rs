//! Issue 14 as a user sees it: crafted files, stale outputs, script in a sensor name,
//! position refusals, a closed pipe.
use super::{aidnav, aidnav_ok};
use std::path::Path;

const CRAFTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/crafted");
const ROVER_GNSS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/navego-canada/gnss_planetary_r.mat"
);

fn fails_with(out: &std::process::Output, want: &[&str]) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(2),
        "exit code (101 = panic, 134 = abort): {err}"
    );
    for w in want {
        assert!(err.contains(w), "`{w}` not in: {err}");
    }
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    err
}

#[test]
fn crafted_files_that_failed_before_give_one_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().to_str().unwrap();
    for (file, want) in [
        (
            "chunk-data-flip.mcap",
            ["byte 79 (chunk 1)", "CRC mismatch"],
        ),
        (
            "record-length-70tb.mcap",
            ["chunk record", "70002704996218 bytes"],
        ),
        ("chunk-size-flip.mcap", ["(chunk 1)", "compressed_size"]),
    ] {
        let out = aidnav(&["estimate", &format!("{CRAFTED}/{file}"), "-o", o]);
        fails_with(&out, &want);
        assert!(
            !dir.path().join("filter.csv").exists(),
            "{file}: nothing written"
        );
    }
    for (file, want) in [
        (
            "imu-dims-disagree.mat",
            "field `fb`: dimensions [5, 3] (15 values) but 6 values of data",
        ),
        ("imu-empty-t.mat", "field `t` is empty"),
        ("imu-rates-in-degrees.mat", "deg/s where NaveGo has rad/s"),
    ] {
        let out = aidnav(&[
            "import",
            "navego",
            "--imu",
            &format!("{CRAFTED}/{file}"),
            "--gnss",
            ROVER_GNSS,
            "-o",
            o,
        ]);
        fails_with(&out, &[file, want]);
    }
    let out = aidnav(&[
        "import",
        "navego",
        "--imu",
        &format!(
            "{}/tests/data/navego-canada/imu_planetary.mat",
            env!("CARGO_MANIFEST_DIR")
        ),
        "--gnss",
        &format!("{CRAFTED}/gnss-lat-in-degrees.mat"),
        "-o",
        o,
    ]);
    fails_with(
        &out,
        &["field `lat` sample 0", "degrees where NaveGo has radians"],
    );
    assert!(!dir.path().join("dataset.mcap").exists());
    // The clean file of the corpus reads.
    aidnav_ok(&["estimate", &format!("{CRAFTED}/clean.mcap"), "-o", o]);
}

#[test]
fn a_rerun_without_the_smoother_leaves_only_its_own_files_to_export_and_report() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    aidnav_ok(&["simulate", "auv-survey", "-o", d, "--duration-s", "120"]);
    let ds = format!("{d}/dataset.mcap");
    aidnav_ok(&["estimate", &ds, "-o", d]);
    assert!(dir.path().join("smoothed.csv").exists());
    let out = aidnav(&["estimate", &ds, "-o", d, "--no-smooth"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("moved aside (from an earlier run)"), "{text}");
    // The first run's smoothed.csv is kept, moved aside.
    assert!(!dir.path().join("smoothed.csv").exists());
    let stale: Vec<_> = walk(&dir.path().join("stale"));
    assert!(
        stale.iter().any(|p| p.ends_with("smoothed.csv")),
        "{stale:?}"
    );
    // export takes the filter (the smoother's file is not this run's).
    let out = aidnav(&["export", d]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success() && text.contains("filter.kml") && !text.contains("smoothed"),
        "{text}"
    );
    // report: no smoother series.
    aidnav_ok(&["report", d]);
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    assert!(
        html.contains("filter error")
            && !html.contains("smoother error")
            && !html.contains("smoother north sigma"),
        "a smoother series"
    );
    // A file changed by hand is refused by name.
    std::fs::write(dir.path().join("filter.csv"), "t\n").unwrap();
    fails_with(
        &aidnav(&["report", d]),
        &["filter.csv", "changed since estimate run"],
    );
    // A new simulation into the directory moves the estimate aside: report refuses.
    aidnav_ok(&[
        "simulate",
        "auv-survey",
        "-o",
        d,
        "--duration-s",
        "60",
        "--seed",
        "9",
    ]);
    assert!(!dir.path().join("filter.csv").exists());
    fails_with(&aidnav(&["report", d]), &["has no manifest-estimate.toml"]);
    fails_with(
        &aidnav(&["report", &ds]),
        &["is a file: report takes an estimate directory"],
    );
}

#[test]
fn truth_from_another_run_is_not_used_against_an_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let (sa, sb) = (a.to_str().unwrap(), b.to_str().unwrap());
    aidnav_ok(&["simulate", "auv-survey", "-o", sa, "--duration-s", "60"]);
    aidnav_ok(&["simulate", "north-pole", "-o", sb, "--duration-s", "60"]);
    let est = dir.path().join("est");
    let se = est.to_str().unwrap();
    aidnav_ok(&["estimate", &format!("{sa}/dataset.mcap"), "-o", se]);
    // The truth of a's run, found beside its dataset, is used.
    let out = aidnav(&["report", se]);
    assert!(out.status.success());
    let html = std::fs::read_to_string(est.join("report.html")).unwrap();
    assert!(html.contains("north position error"));
    // A truth.csv of another run put beside the estimate: not used, and said so.
    std::fs::copy(b.join("truth.csv"), est.join("truth.csv")).unwrap();
    let out = aidnav(&["report", se]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && err.contains("is not from the run that wrote the dataset"),
        "{err}"
    );
    let html = std::fs::read_to_string(est.join("report.html")).unwrap();
    assert!(html.contains("is not from the run that wrote the dataset"));
    // ... and a's truth replaced by b's (by hand) is refused.
    std::fs::copy(b.join("truth.csv"), a.join("truth.csv")).unwrap();
    fails_with(
        &aidnav(&["report", se]),
        &["truth.csv", "changed since simulate run"],
    );
}

fn walk(p: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(p) {
        for e in rd.flatten() {
            if e.path().is_dir() {
                out.extend(walk(&e.path()));
            } else {
                out.push(e.path());
            }
        }
    }
    out
}

#[test]
fn a_sensor_named_script_shows_as_text_and_runs_nothing_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let text = aidnav_core::sim::builtin::scenario("auv-survey").unwrap().1;
    let script = "<script>alert(1)</script>";
    let img = "<img src=x onerror=document.title=666>";
    let hostile = text
        .replace("name = \"usbl\"", &format!("name = \"{script}\""))
        .replace("name = \"depth\"", &format!("name = \"{img}\""));
    let scenario = dir.path().join("hostile.toml");
    std::fs::write(&scenario, hostile).unwrap();
    // The directory name is hostile too.
    let out_dir = dir.path().join("<b>dir</b>");
    let d = out_dir.to_str().unwrap();
    let run = |args: &[&str]| {
        let o = aidnav(args);
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    run(&[
        "simulate",
        scenario.to_str().unwrap(),
        "-o",
        d,
        "--duration-s",
        "120",
    ]);
    run(&["estimate", &format!("{d}/dataset.mcap"), "-o", d]);
    run(&["report", d]);
    let html = std::fs::read_to_string(out_dir.join("report.html")).unwrap();
    assert!(
        !html.contains("<script") && !html.contains("<img") && !html.contains("<b>"),
        "unescaped"
    );
    assert!(
        html.contains("&lt;script&gt;alert(1)&lt;/script&gt;"),
        "the name as text"
    );
    let Some(chromium) = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| Path::new(p).exists())
    else {
        assert!(
            std::env::var("CI").is_err(),
            "chromium is not installed in CI"
        );
        eprintln!("chromium not installed: browser check skipped");
        return;
    };
    let dom = std::process::Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
        ])
        .arg(format!(
            "--user-data-dir={}",
            dir.path().join("profile").display()
        ))
        .arg("--dump-dom")
        .arg(url(&out_dir.join("report.html")))
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&dom.stdout);
    assert!(
        dom.contains("<figure"),
        "the page rendered: {}",
        &dom[..dom.len().min(300)]
    );
    // Nothing ran: no script or img element, the title untouched, the names shown as text.
    assert!(
        !dom.contains("<script") && !dom.contains("<img"),
        "an element from data"
    );
    assert!(
        dom.contains("<title>aidnav report</title>"),
        "the title was changed"
    );
    assert!(dom.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
    assert!(dom.contains("&lt;img src=x onerror=document.title=666&gt;"));
}

/// A file URL with the path percent-encoded.
fn url(p: &Path) -> String {
    let mut s = String::from("file://");
    for b in p.to_str().unwrap().bytes() {
        if b.is_ascii_alphanumeric() || b"/-_.".contains(&b) {
            s.push(b as char);
        } else {
            s.push_str(&format!("%{b:02X}"));
        }
    }
    s
}

#[test]
fn position_refuses_latitudes_beyond_90_and_normalises_longitude_and_huge_n_vectors() {
    let out = aidnav(&[
        "position",
        "--lat-deg",
        "91",
        "--lon-deg",
        "0",
        "--h-m",
        "0",
    ]);
    fails_with(&out, &["--lat-deg 91 is beyond +-90 deg"]);
    let out = aidnav(&[
        "position",
        "--lat-deg",
        "10",
        "--lon-deg",
        "190",
        "--h-m",
        "0",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("taken as -170"), "{text}");
    assert!(
        text.contains("lon_deg            -170.000000000000"),
        "{text}"
    );
    let out = aidnav(&[
        "position",
        "--n-vector",
        "1e200",
        "1e200",
        "0",
        "--h-m",
        "0",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success() && text.contains("lon_deg            45.000000000000"),
        "{text}"
    );
    assert!(!text.contains("NaN"), "{text}");
    // Gravity at 1e8 m over the equator points away from the Earth.
    let out = aidnav(&[
        "position",
        "--lat-deg",
        "0",
        "--lon-deg",
        "0",
        "--h-m",
        "1e8",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with("gravity_ned_mps2"))
        .unwrap();
    assert!(line.contains("-0.53"), "{line}");
}

#[test]
fn a_closed_pipe_ends_quietly() {
    use std::process::{Command, Stdio};
    // `aidnav simulate --list | head -0`: stdout closed before anything is written. The
    // pipe's read end is closed before the child starts (closing it after the spawn raced
    // with the child's first write, which won once on a loaded machine and exited 0).
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_aidnav"))
        .args(["simulate", "--list"])
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(141), "{err}");
}

#[test]
fn scenario_errors_name_the_right_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let base = aidnav_core::sim::builtin::scenario("usbl-wild-points")
        .unwrap()
        .1;
    // (text, expected message, the line the error must name: the one holding this text)
    let cases = [
        // A missing seed is named as such, not as the first line's key.
        (
            base.replace("seed = 3\n", ""),
            "`seed`: missing field `seed`",
            None,
        ),
        (
            base.replace("duration_s = 30.0", "duration_s = -3.0"),
            "`segment[1].duration_s`: must be > 0",
            Some("duration_s = -3.0"),
        ),
        (
            base.replace("sigma_m = 2.0", "sigma_m = 0.0"),
            "`sensor[0].sigma_m`: must be > 0",
            Some("sigma_m = 0.0"),
        ),
        (
            base.replace("h_m = -30.0", "h_m = 1e8"),
            "`initial.h_m`: must be within",
            Some("h_m = 1e8"),
        ),
        (
            base.replace(
                "spec = \"tactical-mems-imu\"",
                "spec = \"tactical-mems-imu\"\nrate_hz = 0.001",
            ),
            "`imu.rate_hz`: must be within [1, 10000] Hz",
            Some("rate_hz = 0.001"),
        ),
        (
            base.replace(
                "timing = { rate_hz = 1.0 }\nwild",
                "lever_arm_b_m = [1e9, 0, 0]\ntiming = { rate_hz = 1.0 }\nwild",
            ),
            "`sensor[0].lever_arm_b_m`: is 1.000e9 m long",
            Some("lever_arm_b_m = [1e9, 0, 0]"),
        ),
        (
            base.replace(
                "name = \"usbl\"",
                &format!("name = \"{}\"", "x".repeat(100_000)),
            ),
            "`sensor[0].name`: a sensor name has 1 to 64 characters",
            None,
        ),
        (
            base.replace("seed = 3", &format!("seed = \"{}\"", "y".repeat(100_000))),
            "`seed`",
            Some("seed = "),
        ),
    ];
    for (k, (text, want, marker)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("s{k}.toml"));
        std::fs::write(&p, text).unwrap();
        let out = aidnav(&[
            "simulate",
            p.to_str().unwrap(),
            "-o",
            dir.path().join("o").to_str().unwrap(),
        ]);
        let err = fails_with(&out, &[want]);
        assert!(err.len() < 600, "a long field echoed: {} bytes", err.len());
        if let Some(m) = marker {
            let l = text.lines().position(|l| l.contains(m)).unwrap() + 1;
            assert!(err.contains(&format!("s{k}.toml:{l}:")), "line {l}: {err}");
        }
    }
}
