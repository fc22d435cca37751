//! `aidnav report`: the verdict and its reasons, the page in headless Chromium.

use super::{aidnav, aidnav_ok};

fn estimated(dir: &std::path::Path, scenario: &str, seconds: &str) {
    let d = dir.to_str().unwrap();
    aidnav_ok(&["simulate", scenario, "-o", d, "--duration-s", seconds]);
    aidnav_ok(&["estimate", &format!("{d}/dataset.mcap"), "-o", d]);
}

fn plots(html: &str) -> usize {
    let n = html.matches("<figure class=\"plot\">").count();
    assert_eq!(html.matches("<svg").count(), n, "one SVG per figure");
    n
}

#[test]
fn a_wild_point_taken_without_gating_turns_the_verdict_red_with_its_reason() {
    let dir = tempfile::tempdir().unwrap();
    estimated(dir.path(), "paper-fig6", "1700");
    let d = dir.path().to_str().unwrap();
    let text = aidnav_ok(&["report", d, "--max-horizontal-sigma-m", "0.1"]);
    println!("{text}");
    assert!(text.contains("verdict: RED"), "{text}");
    assert!(
        text.contains("usbl: NIS/dim") && text.contains("outside its 99 % bounds"),
        "{text}"
    );
    assert!(text.contains("above the 0.1 m requirement"), "{text}");
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    assert!(html.contains("class=\"verdict red\""));
    // Track, 9 error plots (truth is there), sigma, 3 innovation plots, sensor states.
    assert!(plots(&html) >= 14);
}

#[test]
fn a_consistent_run_is_green_and_renders_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    estimated(dir.path(), "auv-survey", "300");
    let out = aidnav(&["report", dir.path().to_str().unwrap()]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("verdict: GREEN"), "{text}");
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    let n = plots(&html);
    assert!(n >= 14, "{n} plots");
    let chromium = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists());
    let Some(chromium) = chromium else {
        // .ci/run installs chromium; only a developer machine without it skips this part.
        assert!(
            std::env::var("CI").is_err(),
            "chromium is not installed in CI"
        );
        eprintln!("chromium not installed: browser check skipped");
        return;
    };
    let url = format!("file://{}", dir.path().join("report.html").display());
    let user = format!(
        "--user-data-dir={}",
        dir.path().join("chromium-profile").display()
    );
    let base = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ];
    // The DOM after rendering holds every figure with its SVG and its plotted lines.
    let dom = std::process::Command::new(chromium)
        .args(base)
        .arg(&user)
        .arg("--dump-dom")
        .arg(&url)
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&dom.stdout);
    assert_eq!(
        plots(&dom),
        n,
        "chromium rendered a different number of figures"
    );
    assert!(dom.contains("<polyline"), "no plotted lines in the DOM");
    // And a screenshot: a real PNG of the page.
    let shot = dir.path().join("report.png");
    let out = std::process::Command::new(chromium)
        .args(base)
        .arg(&user)
        .arg("--window-size=1000,3000")
        .arg(format!("--screenshot={}", shot.display()))
        .arg(&url)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "chromium: {stderr}");
    let png = std::fs::read(&shot).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() > 50_000, "screenshot of {} bytes", png.len());
}

/// A dataset with one IMU sample stamped 5 s ahead of its neighbours (written by another
/// tool, or corrupt): the estimate bridges to it and refuses the 500 samples it hides, and the
/// report is RED naming them. Before, only the summary's line counted them (and 1 of the 500,
/// see `timing::a_sample_stamped_ahead_counts_every_sample_it_hides`); the report was RED here
/// for the constraint's NIS alone, without a word on the IMU.
#[test]
fn refused_imu_samples_make_the_report_red() {
    use aidnav_core::dataset::records::Record;
    use aidnav_core::dataset::{DatasetReader, DatasetWriter};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    aidnav_ok(&["simulate", "car-gnss", "-o", d, "--duration-s", "60"]);
    let src = dir.path().join("dataset.mcap");
    let mut r = DatasetReader::new(std::fs::File::open(&src).unwrap()).unwrap();
    let header = r.header().clone();
    let mut recs = Vec::new();
    while let Some(rec) = r.next_record() {
        recs.push(rec.unwrap());
    }
    drop(r);
    let k = recs
        .iter()
        .position(|r| matches!(r, Record::Imu(i) if i.t > 30.0))
        .unwrap();
    let Record::Imu(i) = &mut recs[k] else {
        unreachable!()
    };
    i.t += 5.0;
    let data = dir.path().join("jumped.mcap");
    let mut w = DatasetWriter::new(
        std::io::BufWriter::new(std::fs::File::create(&data).unwrap()),
        &header,
    )
    .unwrap();
    for rec in &recs {
        w.write(rec).unwrap();
    }
    w.finish().unwrap();
    let out = dir.path().join("est");
    let o = out.to_str().unwrap();
    let text = estimated_report(data.to_str().unwrap(), None, o);
    let summary = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    assert!(summary.contains("500 out of order"), "{summary}");
    println!("{text}");
    assert!(
        text.contains("verdict: RED")
            && text.contains(
                "refused 500 IMU samples (0 bad values, bridged as gaps; 500 out of order, dropped)"
            ),
        "{text}"
    );
    // The same data with its stamps as simulated: GREEN (the reason is the sample's).
    let clean = dir.path().join("clean");
    let c = clean.to_str().unwrap();
    let text = estimated_report(src.to_str().unwrap(), None, c);
    assert!(text.contains("verdict: GREEN"), "{text}");
}

/// A sensor the estimator could not use is named in the verdict: the car's odometer delivered
/// 5.5 s late (older than the 5 s replay window: all but the last readings refused), and the
/// same odometer shifted 1000 s back by a preprocessing step (every reading before the
/// estimate's start: none used). Both reports were GREEN, the refusals only in the table.
#[test]
fn a_sensor_the_estimator_refused_makes_the_report_red() {
    let car = include_str!("../../config/scenarios/car-gnss.toml");
    let dir = tempfile::tempdir().unwrap();
    let text = car.replace(
        "scale_factor_ppm = 3000.0\n",
        "scale_factor_ppm = 3000.0\ndelivery_delay_s = 5.5\n",
    );
    assert_ne!(text, car);
    let s = dir.path().join("late.toml");
    std::fs::write(&s, text).unwrap();
    let d = dir.path().to_str().unwrap();
    aidnav_ok(&[
        "simulate",
        s.to_str().unwrap(),
        "-o",
        d,
        "--duration-s",
        "60",
    ]);
    let text = estimated_report(&format!("{d}/dataset.mcap"), None, d);
    println!("odometer 5.5 s late: {text}");
    assert!(
        text.contains("verdict: RED")
            && text.contains("odometer: the estimator refused")
            && text.contains("older than the replay window; limit 5.0 %)"),
        "{text}"
    );
    // Shifted before the start.
    let sim = dir.path().join("sim");
    let p = sim.to_str().unwrap();
    aidnav_ok(&["simulate", "car-gnss", "-o", p, "--duration-s", "60"]);
    let cfg = dir.path().join("shift.toml");
    std::fs::write(
        &cfg,
        "[[sensor]]\nname = \"odometer\"\ntime_offset_s = -1000.0\n",
    )
    .unwrap();
    let pre = dir.path().join("pre");
    let q = pre.to_str().unwrap();
    aidnav_ok(&[
        "preproc",
        &format!("{p}/dataset.mcap"),
        "-c",
        cfg.to_str().unwrap(),
        "-o",
        q,
    ]);
    let text = estimated_report(&format!("{q}/dataset.mcap"), None, q);
    println!("odometer 1000 s early: {text}");
    assert!(
        text.contains("verdict: RED")
            && text.contains(
                "odometer: none of its 601 measurements used (601 refused: 601 before the start)"
            ),
        "{text}"
    );
    // ... and with a start chosen just after the first IMU sample: the readings still precede
    // the IMU data, and still count (a probe found this GREEN with a note).
    let cfg = dir.path().join("late.toml");
    std::fs::write(&cfg, "[estimator]\nstart_s = 0.5\n").unwrap();
    let text = estimated_report(&format!("{q}/dataset.mcap"), cfg.to_str(), q);
    println!("odometer 1000 s early, start 0.5 s: {text}");
    assert!(
        text.contains("verdict: RED")
            && text.contains("odometer: none of its 601 measurements used"),
        "{text}"
    );
}

/// `pipeline` ends with the report its help promises (it had stopped after the estimate).
/// On the ready-made stationary alignment it is GREEN: the ZUPT's NIS/dim far below its bounds (0.069) is a note, since a constraint's sigma bounds
/// the motion and a ZUPT's declared zero is exact at rest (it had made the scenario RED). A
/// constraint broken (the filter made overconfident: an accelerometer random walk 100 times
/// below the truth's, the ZUPT's sigma 10 um/s) is still RED on its NIS.
#[test]
fn the_pipeline_writes_its_report() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let out = aidnav(&["pipeline", "stationary-alignment", "-o", d]);
    let (text, err) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    println!("{text}{err}");
    assert!(out.status.success(), "{err}");
    assert!(text.contains("verdict: GREEN"), "{text}");
    assert!(
        err.contains("zupt: NIS/dim") && err.contains("below its 99 % bounds"),
        "{err}"
    );
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    assert!(html.contains("class=\"verdict green\""), "{html}");
    assert!(plots(&html) >= 5);
    let cfg = dir.path().join("broken.toml");
    std::fs::write(
        &cfg,
        "[estimator.imu]\naccel_vrw_mps_per_sqrt_h = 0.00002\n[estimator.sensors.zupt]\nsigma = 0.00001\n",
    )
    .unwrap();
    let broken = dir.path().join("broken");
    let text = estimated_report(
        &format!("{d}/dataset.mcap"),
        cfg.to_str(),
        broken.to_str().unwrap(),
    );
    println!("{text}");
    assert!(
        text.contains("verdict: RED")
            && text.contains("zupt: NIS/dim")
            && text.contains("outside its 99 % bounds"),
        "{text}"
    );
}

/// A sensor whose measurements all come before a start chosen after the data began (here
/// `start_s = 35`, the car's ZARU only at its first stand) gets a note, not a reason: its
/// measurements before that start are expected. (The first form of the sensor reasons made it
/// RED, as it would a recorded log's initial stand before an alignment's epoch.)
#[test]
fn measurements_before_a_chosen_start_are_a_note() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    aidnav_ok(&["simulate", "car-gnss", "-o", d, "--duration-s", "60"]);
    let cfg = dir.path().join("start.toml");
    std::fs::write(&cfg, "[estimator]\nstart_s = 35.0\n").unwrap();
    aidnav_ok(&[
        "estimate",
        &format!("{d}/dataset.mcap"),
        "-c",
        cfg.to_str().unwrap(),
        "-o",
        d,
    ]);
    let summary = std::fs::read_to_string(dir.path().join("summary.txt")).unwrap();
    assert!(summary.contains("before the start: 301"), "{summary}");
    let out = aidnav(&["report", d]);
    let (text, err) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    println!("{text}{err}");
    assert!(!text.contains("zaru:"), "{text}");
    assert!(
        err.contains("zaru: all 301 measurements came before the estimate's start"),
        "{err}"
    );
}

/// The constraint rule goes by each sensor's kind as the estimate's manifest records it, by
/// its exact name: with the car's constraint renamed `gnss nhc` and listed first, a GNSS whose sigma is
/// overstated tenfold (NIS far below its bounds) is still RED. With the kinds read from the
/// summary's text table, `gnss` had been read off the `gnss nhc` row as a constraint: a note,
/// and GREEN (a hostile probe's case).
#[test]
fn a_sensor_named_like_a_constraint_is_judged_by_its_own_kind() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let car = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/scenarios/car-gnss.toml"
    ))
    .unwrap();
    let nhc_at = car.find("[[sensor]]\nname = \"nhc\"").unwrap();
    let nhc_end = nhc_at + 10 + car[nhc_at + 10..].find("[[sensor]]").unwrap();
    let nhc = car[nhc_at..nhc_end].replace("name = \"nhc\"", "name = \"gnss nhc\"");
    let rest = format!("{}{}", &car[..nhc_at], &car[nhc_end..]);
    let first = rest.find("[[sensor]]").unwrap();
    let scenario = format!(
        "{}{nhc}{}\n[estimator.sensors.gnss]\nsigma = 15.0\n",
        &rest[..first],
        &rest[first..]
    );
    std::fs::write(d.join("car.toml"), scenario).unwrap();
    let out = d.join("out");
    let o = out.to_str().unwrap();
    aidnav_ok(&[
        "simulate",
        d.join("car.toml").to_str().unwrap(),
        "-o",
        o,
        "--duration-s",
        "120",
    ]);
    let r = aidnav(&["estimate", &format!("{o}/dataset.mcap"), "-o", o]);
    let text = String::from_utf8_lossy(&r.stdout);
    // The constraint's row first in the summary's table, as in the probe's case.
    let row = |name: &str| text.find(&format!("\n{name}   ")).unwrap();
    assert!(
        r.status.success() && row("gnss nhc") < row("gnss"),
        "{text}"
    );
    let r = aidnav(&["report", o]);
    let (text, err) = (
        String::from_utf8_lossy(&r.stdout),
        String::from_utf8_lossy(&r.stderr),
    );
    println!("{text}{err}");
    assert!(
        text.contains("verdict: RED")
            && text.contains("  gnss: NIS/dim")
            && text.contains("outside its 99 % bounds"),
        "{text}"
    );
    assert!(!err.contains("gnss: NIS/dim"), "{err}");
}

/// `aidnav estimate DATA [-c CFG] -o OUT` (which must succeed), then `aidnav report OUT`: the
/// report's stdout.
fn estimated_report(data: &str, cfg: Option<&str>, out: &str) -> String {
    let mut args = vec!["estimate", data, "-o", out];
    if let Some(c) = cfg {
        args.extend(["-c", c]);
    }
    aidnav_ok(&args);
    String::from_utf8(aidnav(&["report", out]).stdout).unwrap()
}
