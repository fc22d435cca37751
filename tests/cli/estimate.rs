//! `aidnav estimate`: filter, smoother and summary; warnings, cut-off and empty datasets, bad
//! settings.

use super::{aidnav, aidnav_err, aidnav_ok};

fn simulated(dir: &std::path::Path, name: &str, seconds: &str) -> std::path::PathBuf {
    aidnav_ok(&[
        "simulate",
        name,
        "-o",
        dir.to_str().unwrap(),
        "--duration-s",
        seconds,
    ]);
    dir.join("dataset.mcap")
}

/// A dataset whose scenario has no `[estimator]` table: the estimate runs with the default
/// initial uncertainty and says so (a warning the library hands to the command, which
/// prints it).
#[test]
fn a_scenario_without_estimator_settings_is_estimated_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let text = aidnav_core::sim::builtin::scenario("auv-survey").unwrap().1;
    let mut kept = Vec::new();
    let mut skipping = false;
    for l in text.lines() {
        if l.starts_with('[') {
            skipping = l.trim() == "[estimator]";
        }
        if !skipping {
            kept.push(l);
        }
    }
    assert!(
        kept.len() < text.lines().count(),
        "no [estimator] table removed"
    );
    let scenario = dir.path().join("plain.toml");
    std::fs::write(&scenario, kept.join("\n")).unwrap();
    let data = simulated(dir.path(), scenario.to_str().unwrap(), "20");
    let out = aidnav(&[
        "estimate",
        data.to_str().unwrap(),
        "-o",
        dir.path().join("est").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("aidnav: warning: ")
            && err.contains("has no [estimator] table; using the default initial uncertainty"),
        "{err}"
    );
}

#[test]
fn writes_filter_csv_and_summary() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), "auv-survey", "60");
    let stdout = aidnav_ok(&[
        "estimate",
        data.to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
    ]);
    let csv = std::fs::read_to_string(dir.path().join("filter.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(header.starts_with(
            "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg,sigma_n,sigma_e,sigma_d,sigma_v_n,sigma_v_e,sigma_v_d,sigma_roll_deg,sigma_pitch_deg,sigma_heading_deg,flags,gyro_bias_x_deg_per_h"
        ), "{header}");
    assert!(header.contains("sigma_accel_scale_factor_z_ppm"));
    // 10 Hz for 60 s, plus t = 0.
    assert_eq!(csv.lines().count(), 1 + 601);
    let cols = header.split(',').count();
    assert!(csv.lines().skip(1).all(|l| l.split(',').count() == cols));
    let summary = std::fs::read_to_string(dir.path().join("summary.txt")).unwrap();
    assert_eq!(
        summary,
        stdout
            .lines()
            .take_while(|l| !l.starts_with("wrote"))
            .map(|l| format!("{l}\n"))
            .collect::<String>()
    );
    super::assert_contains(
        &summary,
        &[
            "usbl",
            "dvl",
            "depth",
            "compass",
            "NIS/dim",
            "smoothed           601 rows",
        ],
    );
    let smoothed = std::fs::read_to_string(dir.path().join("smoothed.csv")).unwrap();
    assert_eq!(smoothed.lines().next().unwrap(), header);
    assert_eq!(smoothed.lines().count(), 1 + 601);
    // No temporary store is left behind.
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("aidnav-") || n.ends_with(".partial"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_cut_off_dataset_is_estimated_up_to_the_cut_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), "auv-survey", "120");
    let bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &bytes[..bytes.len() / 2]).unwrap();
    let out = aidnav(&[
        "estimate",
        data.to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("warning") && err.contains("cut off after"),
        "{err}"
    );
    let rows = std::fs::read_to_string(dir.path().join("filter.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(rows > 100 && rows < 1202, "{rows}");
}

#[test]
fn a_dataset_without_imu_data_is_an_error() {
    use aidnav_core::dataset::DatasetWriter;
    use aidnav_core::dataset::records::{MeasValue, Measurement, Record};
    let dir = tempfile::tempdir().unwrap();
    let s = aidnav_core::sim::builtin::load("auv-survey")
        .unwrap()
        .unwrap();
    let text = aidnav_core::sim::builtin::scenario("auv-survey").unwrap().1;
    let header = s.dataset_header(Some(text));
    let path = dir.path().join("noimu.mcap");
    let mut w = DatasetWriter::new(
        std::io::BufWriter::new(std::fs::File::create(&path).unwrap()),
        &header,
    )
    .unwrap();
    w.write(&Record::Measurement(Measurement {
        sensor: 2,
        t: 1.0,
        value: MeasValue::Depth {
            depth_m: 50.0,
            sigma_m: 0.1,
        },
    }))
    .unwrap();
    w.finish().unwrap();
    let err = aidnav_err(&[
        "estimate",
        path.to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
    ]);
    assert!(err.contains("has no IMU data"), "{err}");
    assert!(!dir.path().join("filter.csv").exists());
}

#[test]
fn bad_estimator_settings_name_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), "auv-survey", "5");
    let cfg = dir.path().join("est.toml");
    let refused = |settings: &str| {
        std::fs::write(&cfg, settings).unwrap();
        aidnav_err(&[
            "estimate",
            data.to_str().unwrap(),
            "-c",
            cfg.to_str().unwrap(),
            "-o",
            dir.path().to_str().unwrap(),
        ])
    };
    let err = refused("[estimator]\ninitial_horizontal_sigma_m = 1.0\niterations = 0\n");
    assert!(
        err.contains("est.toml:3: `estimator.iterations`: must be in 1..=50"),
        "{err}"
    );
    let err = refused("[estimator.sensors.sonar]\nsigma = 1.0\n");
    assert!(err.contains("no sensor named `sonar`"), "{err}");
    // A misspelt table: refused (it ran on the defaults, with a warning that there was no
    // [estimator] table).
    let err = refused("[estimater]\ngating = false\n");
    assert!(
        err.contains("est.toml:1: `estimater`: not a key of a settings file"),
        "{err}"
    );
    // Absurd magnitudes (both ended the estimate at its first update, naming nothing).
    let err = refused("[estimator.sensors.usbl]\nsigma = 1e300\n");
    assert!(
        err.contains("est.toml:2: `estimator.sensors.usbl.sigma`: 1e300 is outside 1e-9 .. 1e9"),
        "{err}"
    );
    let err = refused("[estimator.imu]\naccel_bias_sigma_mg = 1e-300\n");
    assert!(
        err.contains("est.toml:2: `estimator.imu.accel_bias_sigma_mg`"),
        "{err}"
    );
    // An output rate far above any IMU's (it hung the estimate: a step per 1 ns slot).
    let err = refused("[estimator]\noutput_rate_hz = 1e9\n");
    assert!(
        err.contains("est.toml:2: `estimator.output_rate_hz`: must be at most 10000 Hz"),
        "{err}"
    );
}

/// Two runs into one directory at once: the second is refused at once, naming the
/// directory and its lock, and the first ends as if alone (its report reads every file its
/// manifest lists). Both had written the same `*.partial` files: one failed, the other ended
/// with exit 0 and a garbled filter.csv that its manifest vouched for.
#[test]
fn a_second_run_into_a_directory_being_written_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(&dir.path().join("sim"), "auv-survey", "1200");
    let out = dir.path().join("out");
    let (d, o) = (data.to_str().unwrap(), out.to_str().unwrap());
    // The directory held (as by another run): estimate and simulate are refused at once.
    let held = aidnav_core::manifest::lock_dir(&out).unwrap();
    for cmd in [
        vec!["estimate", d, "-o", o],
        vec!["simulate", "car-gnss", "-o", o, "--duration-s", "5"],
    ] {
        let r = aidnav(&cmd);
        let err = String::from_utf8_lossy(&r.stderr);
        println!("{}: {err}", cmd[0]);
        assert!(!r.status.success());
        assert!(
            err.contains("another aidnav run is writing this directory")
                && err.contains(".aidnav.lock"),
            "{err}"
        );
    }
    assert!(!out.join("dataset.mcap").exists() && !out.join("filter.csv").exists());
    drop(held);
    // A running estimate holds it from its start to its end.
    let mut first = std::process::Command::new(env!("CARGO_BIN_EXE_aidnav"))
        .args(["estimate", d, "-o", o])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !out.join("filter.csv.partial").exists() {
        assert!(
            first.try_wait().unwrap().is_none(),
            "the estimate ended early"
        );
        assert!(
            t0.elapsed().as_secs() < 120,
            "the estimate never began writing"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let busy = aidnav_core::manifest::lock_dir(&out).is_err();
    assert!(first.wait().unwrap().success());
    assert!(busy, "the running estimate did not hold its directory");
    let text = aidnav_ok(&["report", o]);
    assert!(text.contains("verdict:"), "{text}");
    // The lock went with the run: a new one into the directory goes ahead.
    aidnav_ok(&["estimate", d, "-o", o, "--no-smooth"]);
}

#[test]
fn the_pipeline_holds_its_directory_from_simulate_to_report() {
    let dir = tempfile::tempdir().unwrap();
    // Run from a working directory holding a directory named like the ready-made scenario
    // (the output of an earlier `pipeline auv-survey -o auv-survey`): the name is still the
    // ready-made scenario's. It had been "reading auv-survey: Is a directory".
    let name = "auv-survey";
    let out = dir.path().join(name);
    std::fs::create_dir(&out).unwrap();
    let mut pipeline = std::process::Command::new(env!("CARGO_BIN_EXE_aidnav"))
        .args(["pipeline", name, "-o", name])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !out.join("dataset.mcap.partial").exists() {
        assert!(
            pipeline.try_wait().unwrap().is_none(),
            "the pipeline ended before it simulated"
        );
        assert!(t0.elapsed().as_secs() < 120, "the pipeline never simulated");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    // Wait for the directory's lock as another run would: the kernel grants it the moment the
    // pipeline lets go. Between its steps (simulate, estimate, report) the pipeline had let go,
    // and a waiting run got in (which then made the pipeline's next step fail).
    let file = std::fs::File::open(out.join(".aidnav.lock")).unwrap();
    file.lock().unwrap();
    // Granted: the pipeline must have written everything by now (its report's manifest is
    // its last file). Held a moment, so that a pipeline still going would meet it.
    let report_done = aidnav_core::manifest::read(&out, "report")
        .unwrap()
        .is_some();
    std::thread::sleep(std::time::Duration::from_millis(200));
    file.unlock().unwrap();
    let end = pipeline.wait_with_output().unwrap();
    assert!(
        end.status.success(),
        "{}",
        String::from_utf8_lossy(&end.stderr)
    );
    assert!(
        report_done,
        "another run got the directory before the pipeline's report"
    );
    for f in ["dataset.mcap", "filter.csv", "smoothed.csv", "report.html"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}
