//! `aidnav preproc` on the ready-made `usbl-wild-points` scenario (gating off in its
//! estimator): wild points removed before the filter, every change listed, and bad input.
use super::{aidnav, aidnav_ok};
use aidnav_core::dataset::DatasetReader;
use aidnav_core::dataset::records::Record;
use std::path::Path;

fn records(p: &Path) -> (aidnav_core::dataset::DatasetHeader, Vec<Record>) {
    let r = DatasetReader::new(std::fs::File::open(p).unwrap()).unwrap();
    let h = r.header().clone();
    (h, r.map(|x| x.unwrap()).collect())
}

/// `aidnav simulate scenario` into `dir/sim`.
fn simulated(dir: &Path, scenario: &str) -> std::path::PathBuf {
    let sim = dir.join("sim");
    aidnav_ok(&["simulate", scenario, "-o", sim.to_str().unwrap()]);
    sim
}

/// `aidnav preproc input -c cfg -o out`, whatever its outcome.
fn preproc(input: &Path, cfg: &Path, out: &Path) -> std::process::Output {
    aidnav(&[
        "preproc",
        input.to_str().unwrap(),
        "-c",
        cfg.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ])
}

/// [`preproc`] that must succeed: its standard output.
/// `aidnav preproc` of `sim`'s dataset with `[rest]` and the odometer (`d/rest.toml`) into
/// `d/pre`, which must succeed: the output directory and the log.
fn preproc_rest(d: &Path, sim: &Path) -> (std::path::PathBuf, String) {
    let cfg = d.join("rest.toml");
    std::fs::write(&cfg, "[rest]\nodometer = \"odometer\"\n").unwrap();
    let pre = d.join("pre");
    let log = preproc_ok(&sim.join("dataset.mcap"), &cfg, &pre);
    (pre, log)
}

fn preproc_ok(input: &Path, cfg: &Path, out: &Path) -> String {
    let o = preproc(input, cfg, out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The USBL's NIS per dimension from `dir/summary.txt`.
fn usbl_nis(dir: &Path) -> f64 {
    let s = std::fs::read_to_string(dir.join("summary.txt")).unwrap();
    let line = s.lines().find(|l| l.starts_with("usbl ")).unwrap();
    line.split_whitespace().nth(4).unwrap().parse().unwrap()
}

#[test]
fn wild_points_are_removed_before_the_filter_and_every_change_is_listed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let sim = simulated(d, "usbl-wild-points");
    let cfg = d.join("preproc.toml");
    std::fs::write(
        &cfg,
        "[[sensor]]\nname = \"usbl\"\nwild_points = { window = 11, threshold = 5.0 }\n\n\
             [[sensor]]\nname = \"depth\"\nmin_interval_s = 2.0\n",
    )
    .unwrap();
    let pre = d.join("pre");
    let log = preproc_ok(&sim.join("dataset.mcap"), &cfg, &pre);
    println!("{log}");
    // Every record missing from the output is a row of changes.csv.
    let (_, a) = records(&sim.join("dataset.mcap"));
    let (h, b) = records(&pre.join("dataset.mcap"));
    let changes = std::fs::read_to_string(pre.join("changes.csv")).unwrap();
    let rows: Vec<&str> = changes.lines().skip(1).collect();
    assert_eq!(a.len() - b.len(), rows.len());
    assert_eq!(
        rows.iter()
            .filter(|r| r.contains(",usbl,wild points,removed,"))
            .count(),
        3
    );
    // The steps are in the dataset's header and in the log.
    assert_eq!(h.preprocessing.len(), 2, "{:?}", h.preprocessing);
    assert!(h.preprocessing[0].contains("usbl") && h.preprocessing[0].contains("3 of 301"));
    assert!(log.contains("changes 153 removed, 0 replaced"), "{log}");
    // With gating off the filter takes the wild points; after preprocessing it does not.
    let raw = d.join("raw-est");
    let clean = d.join("clean-est");
    aidnav_ok(&[
        "estimate",
        sim.join("dataset.mcap").to_str().unwrap(),
        "-o",
        raw.to_str().unwrap(),
    ]);
    aidnav_ok(&[
        "estimate",
        pre.join("dataset.mcap").to_str().unwrap(),
        "-o",
        clean.to_str().unwrap(),
    ]);
    // The 1 Hz fixes hold the filter's sigma at 0.2 m, so a taken wild point moves it only
    // about 0.5 m; the filter's statistics show it: NIS per dimension 2.38 with the wild
    // points, about 1 without.
    let (n_raw, n_clean) = (usbl_nis(&raw), usbl_nis(&clean));
    println!("USBL NIS per dimension: {n_raw:.3} raw, {n_clean:.3} preprocessed");
    assert!(n_raw > 1.5, "{n_raw}");
    assert!((0.7..1.3).contains(&n_clean), "{n_clean}");
}

#[test]
fn bad_input_names_the_field_and_keeps_earlier_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let sim = simulated(d, "paper-sec321");
    let data = sim.join("dataset.mcap");
    let before = std::fs::read(&data).unwrap();
    // The output is the input.
    let out = aidnav(&[
        "preproc",
        data.to_str().unwrap(),
        "-o",
        sim.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("is the input"));
    assert_eq!(std::fs::read(&data).unwrap(), before);
    // An unknown field, with its line.
    let cfg = d.join("bad.toml");
    std::fs::write(&cfg, "[imu]\ndecimate = 2\nwildpoints = 3\n").unwrap();
    let out = preproc(&data, &cfg, &d.join("o"));
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        err.contains("bad.toml:3") && err.contains("wildpoints"),
        "{err}"
    );
    assert!(!d.join("o").join("dataset.mcap").exists());
}

/// A car that stands 20 s, drives 20 s and stands 20 s, with GNSS, the constraint and an
/// odometer, and no rest sensor.
const STOP_AND_GO: &str = r#"name = "stop-and-go"
seed = 3
duration_s = 60.0

[initial]
lat_deg = 78.2
lon_deg = -179.95
h_m = 10.0
roll_deg = 0.0
pitch_deg = 0.0
heading_deg = 90.0
v_n_mps = [0.0, 0.0, 0.0]

[[segment]]
duration_s = 20.0
[[segment]]
duration_s = 10.0
vdot_eb_b_mps2 = [1.0, 0.0, 0.0]
[[segment]]
duration_s = 10.0
vdot_eb_b_mps2 = [-1.0, 0.0, 0.0]
[[segment]]
duration_s = 20.0

[imu]
spec = "tactical-mems-imu"
rate_hz = 100.0

[estimator]
initial_heading_sigma_deg = 5.0

[[sensor]]
name = "gnss"
kind = "position"
sigma_m = 1.5
timing = { rate_hz = 1.0 }

[[sensor]]
name = "nhc"
kind = "nhc"
sigma_mps = 0.1
timing = { rate_hz = 10.0 }

[[sensor]]
name = "odometer"
kind = "odometer"
sigma_mps = 0.05
timing = { rate_hz = 10.0 }
"#;

/// `[rest]` through the command line, across the date line at 78 deg north: `aidnav preproc`
/// adds the `rest` sensor with ZARU measurements in the two stands only (from 1 s into each),
/// `aidnav estimate` takes the new dataset as it is and applies them, and a bad `[rest]`
/// setting is refused naming its field, with no dataset written.
#[test]
fn standstill_detection_adds_a_rest_sensor_the_estimator_takes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let scenario = d.join("stop-and-go.toml");
    std::fs::write(&scenario, STOP_AND_GO).unwrap();
    let sim = simulated(d, scenario.to_str().unwrap());
    let (pre, log) = preproc_rest(d, &sim);
    println!("{log}");
    assert!(log.contains("2 rest intervals"), "{log}");
    let (h, recs) = records(&pre.join("dataset.mcap"));
    assert_eq!(h.sensors.last().unwrap().name, "rest");
    let rest: Vec<f64> = recs
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) if m.sensor == 3 => Some(m.t),
            _ => None,
        })
        .collect();
    assert!(
        rest.iter()
            .all(|&t| (1.0..=20.0 + 1e-9).contains(&t) || (41.0..=60.0 + 1e-9).contains(&t)),
        "{rest:?}"
    );
    assert!(rest.len() >= 380, "{} ZARU", rest.len());
    let est = d.join("est");
    aidnav_ok(&[
        "estimate",
        pre.join("dataset.mcap").to_str().unwrap(),
        "-o",
        est.to_str().unwrap(),
    ]);
    // The ZARU comes after its epoch's other measurements, so none of them is taken as late.
    let summary = std::fs::read_to_string(est.join("summary.txt")).unwrap();
    assert!(!summary.contains("late, replayed"), "{summary}");
    let innov = std::fs::read_to_string(est.join("innovations.csv")).unwrap();
    let applied = innov
        .lines()
        .filter(|l| l.split(',').nth(1) == Some("rest") && l.ends_with(",0,"))
        .count();
    println!(
        "{} ZARU added, {applied} applied by the estimator",
        rest.len()
    );
    assert!(
        applied >= 370,
        "{applied} rest updates applied\n{}",
        &innov[..innov.len().min(2000)]
    );
    // A sensor name the dataset has already: refused, nothing written.
    let cfg = d.join("rest.toml");
    std::fs::write(&cfg, "[rest]\nname = \"odometer\"\n").unwrap();
    let out = preproc(&sim.join("dataset.mcap"), &cfg, &d.join("bad"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("rest.name") && err.contains("already have a sensor `odometer`"),
        "{err}"
    );
    assert!(!d.join("bad").join("dataset.mcap").exists());
}

/// `scenario_text` with `[estimator.rest]` (the odometer's speed held to zero too).
fn rest_settings(scenario_text: &str) -> String {
    let table = "[estimator]\ninitial_heading_sigma_deg = 5.0\n";
    let with_rest = scenario_text.replace(
        table,
        &format!("{table}\n[estimator.rest]\nodometer = \"odometer\"\n"),
    );
    assert_ne!(with_rest, scenario_text);
    with_rest
}

/// Simulate `scenario_text` in `d`, estimate it with `[rest]` preprocessing and with
/// `[estimator.rest]`, and check that both give the same `filter.csv`, `innovations.csv` and
/// `smoothed.csv` (`filter.csv`, the real-time output, only when `prompt`: a late ZARU is
/// replayed into the final stream, not into rows already written), with at least 370 rest
/// updates applied; the second one's summary.
fn rest_both_ways(d: &Path, scenario_text: &str, prompt: bool) -> String {
    let scenario = d.join("stop-and-go.toml");
    std::fs::write(&scenario, scenario_text).unwrap();
    let sim = simulated(d, scenario.to_str().unwrap());
    let (pre, _) = preproc_rest(d, &sim);
    let (by_step, in_estimator) = (d.join("by-step"), d.join("in-estimator"));
    aidnav_ok(&[
        "estimate",
        pre.join("dataset.mcap").to_str().unwrap(),
        "-o",
        by_step.to_str().unwrap(),
    ]);
    let settings = d.join("with-rest.toml");
    std::fs::write(&settings, rest_settings(scenario_text)).unwrap();
    aidnav_ok(&[
        "estimate",
        sim.join("dataset.mcap").to_str().unwrap(),
        "-c",
        settings.to_str().unwrap(),
        "-o",
        in_estimator.to_str().unwrap(),
    ]);
    let read = |dir: &Path, f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    let summary = read(&in_estimator, "summary.txt");
    println!("{summary}");
    let innov = read(&in_estimator, "innovations.csv");
    let applied = innov
        .lines()
        .filter(|l| l.split(',').nth(1) == Some("rest") && l.ends_with(",0,"))
        .count();
    println!("in the estimator: {applied} rest updates applied");
    assert!(applied >= 370, "{applied} rest updates applied");
    assert!(summary.contains("rest detection"), "{summary}");
    let files: &[&str] = if prompt {
        &["filter.csv", "innovations.csv", "smoothed.csv"]
    } else {
        &["innovations.csv", "smoothed.csv"]
    };
    for f in files {
        let (a, b) = (read(&by_step, f), read(&in_estimator, f));
        assert!(a.lines().count() > 100, "{f}: {} lines", a.lines().count());
        if a != b {
            let k = a.lines().zip(b.lines()).position(|(x, y)| x != y);
            panic!(
                "{f} differs at line {k:?} (of {} and {})",
                a.lines().count(),
                b.lines().count()
            );
        }
    }
    summary
}

/// The same detector inside the estimator (`[estimator.rest]` in the settings): `aidnav
/// estimate` on the dataset without a rest stream gives, row for row and update for update,
/// what `aidnav preproc`'s `[rest]` step and `aidnav estimate` on its dataset give (the
/// streaming detector sees what the step sees); with the odometer delivered 1.5 s late, the
/// detector waits for its readings and the estimator replays the late ZARU where they belong,
/// so the final stream (innovations, smoothed solution) is the step's, update for update,
/// while the real-time rows differ (they were written before the ZARU came). A dataset with
/// a rest stream already, and an odometer it does not have, are refused naming the file, line
/// and field.
#[test]
fn the_estimator_detects_rest_as_the_preprocessing_step_does() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The odometer delivered 1.5 s late: the estimator's detector waits for it, and its ZARU,
    // late too, are replayed where they belong.
    let late = d.join("late");
    std::fs::create_dir(&late).unwrap();
    let late_text = STOP_AND_GO.replace(
        "sigma_mps = 0.05\ntiming",
        "sigma_mps = 0.05\ndelivery_delay_s = 1.5\ntiming",
    );
    assert_ne!(late_text, STOP_AND_GO);
    let summary = rest_both_ways(&late, &late_text, false);
    let line = |name: &str| {
        summary
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_default()
            .to_owned()
    };
    assert!(line("odometer").contains("late, replayed"), "{summary}");
    assert!(line("rest ").contains("late, replayed"), "{summary}");
    let (sim, pre, with_rest, settings) = (
        d.join("sim"),
        d.join("pre"),
        rest_settings(STOP_AND_GO),
        d.join("with-rest.toml"),
    );
    let summary = rest_both_ways(d, STOP_AND_GO, true);
    assert!(!summary.contains("late, replayed"), "{summary}");
    std::fs::write(&settings, &with_rest).unwrap();
    // The preprocessed dataset has its rest stream (its stored scenario gives the model when
    // the settings file has no [imu]): a second detector is refused.
    let only = d.join("only-settings.toml");
    std::fs::write(
        &only,
        "[estimator]\ninitial_heading_sigma_deg = 5.0\n\n[estimator.rest]\n",
    )
    .unwrap();
    let err = estimate_refused(&pre, &only, &d.join("twice"));
    assert!(
        err.contains("only-settings.toml:4:")
            && err.contains("estimator.rest")
            && err.contains("ZARU sensor already, `rest`"),
        "{err}"
    );
    let no_wheel = with_rest.replace(
        "[estimator.rest]\nodometer = \"odometer\"",
        "[estimator.rest]\nodometer = \"wheel\"",
    );
    assert_ne!(no_wheel, with_rest);
    std::fs::write(&settings, no_wheel).unwrap();
    let err = estimate_refused(&sim, &settings, &d.join("no-wheel"));
    assert!(
        err.contains("with-rest.toml")
            && err.contains("estimator.rest.odometer")
            && err.contains("no sensor `wheel`"),
        "{err}"
    );
}

/// `aidnav estimate` of `data`'s dataset with `settings` into `out`: it must fail and write
/// no solution; its stderr.
fn estimate_refused(data: &Path, settings: &Path, out: &Path) -> String {
    let run = aidnav(&[
        "estimate",
        data.join("dataset.mcap").to_str().unwrap(),
        "-c",
        settings.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    assert!(!out.join("filter.csv").exists());
    String::from_utf8_lossy(&run.stderr).into_owned()
}

/// `[estimator.rest]` in a scenario is checked where the scenario is read: `aidnav simulate`
/// refuses a bad table (naming the file, line and field) before it writes a dataset that
/// `aidnav estimate` would refuse, and `aidnav montecarlo` refuses the table, naming it; a
/// good table's dataset, preprocessed with `[rest]`, keeps no `[estimator.rest]` in its stored
/// scenario (it has its rest stream), so `aidnav estimate` takes it without `-c`.
#[test]
fn the_detector_table_is_checked_where_the_scenario_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = rest_settings(STOP_AND_GO);
    let line = 1 + good.lines().position(|l| l == "[estimator.rest]").unwrap();
    let bad = good.replace("odometer = \"odometer\"\n\n", "odometer = \"wheel\"\n\n");
    assert_ne!(bad, good);
    let bad_file = d.join("bad.toml");
    std::fs::write(&bad_file, &bad).unwrap();
    let out = aidnav(&[
        "simulate",
        bad_file.to_str().unwrap(),
        "-o",
        d.join("bad").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    // The key's own line.
    let key_line = 1 + bad
        .lines()
        .position(|l| l == "odometer = \"wheel\"")
        .unwrap();
    assert!(key_line > line);
    assert!(
        err.contains(&format!("bad.toml:{key_line}:")) && err.contains("`estimator.rest.odometer`"),
        "{err}"
    );
    assert!(!d.join("bad").join("dataset.mcap").exists());
    let good_file = d.join("good.toml");
    std::fs::write(&good_file, &good).unwrap();
    let mc = d.join("mc");
    let out = aidnav(&[
        "montecarlo",
        good_file.to_str().unwrap(),
        "--runs",
        "2",
        "-o",
        mc.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!("good.toml:{line}:"))
            && err.contains("`estimator.rest`")
            && err.contains("does not run the standstill detector"),
        "{err}"
    );
    assert!(!mc.join("montecarlo.csv").exists());
    let sim = simulated(d, good_file.to_str().unwrap());
    let (pre, log) = preproc_rest(d, &sim);
    assert!(log.contains("[estimator.rest] removed"), "{log}");
    let summary = aidnav_ok(&[
        "estimate",
        pre.join("dataset.mcap").to_str().unwrap(),
        "-o",
        d.join("est").to_str().unwrap(),
    ]);
    assert!(!summary.contains("rest detection"), "{summary}");
    assert!(summary.contains("rest "), "{summary}");
}

/// The detector's odometer that sends nothing (here: simulated with no readings at all): no
/// window is at rest, and the summary says why in a warning, beside the readings' count that a
/// working odometer gets.
#[test]
fn a_silent_odometer_is_named_in_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let odometer =
        "name = \"odometer\"\nkind = \"odometer\"\nsigma_mps = 0.05\ntiming = { rate_hz = 10.0 }";
    assert!(STOP_AND_GO.contains(odometer));
    let mut counts = Vec::new();
    for (what, text) in [
        ("working", STOP_AND_GO.to_owned()),
        (
            "silent",
            STOP_AND_GO.replace(
                odometer,
                &odometer.replace(
                    "{ rate_hz = 10.0 }",
                    "{ intervals = [{ start_s = 0.0, end_s = 60.0, rate_hz = 0.0 }] }",
                ),
            ),
        ),
    ] {
        let scenario = d.join(format!("{what}.toml"));
        std::fs::write(&scenario, rest_settings(&text)).unwrap();
        let sim = d.join(what);
        aidnav_ok(&[
            "simulate",
            scenario.to_str().unwrap(),
            "-o",
            sim.to_str().unwrap(),
        ]);
        let summary = aidnav_ok(&[
            "estimate",
            sim.join("dataset.mcap").to_str().unwrap(),
            "-o",
            d.join(format!("{what}-est")).to_str().unwrap(),
        ]);
        let rest: Vec<&str> = summary.lines().filter(|l| l.starts_with("rest")).collect();
        println!("{what}: {rest:#?}");
        counts.push(rest.join("\n"));
    }
    assert!(
        counts[0].contains("odometer `odometer`: 601 readings"),
        "{}",
        counts[0]
    );
    assert!(!counts[0].contains("WARNING"), "{}", counts[0]);
    assert!(
        counts[1].contains("WARNING: the odometer `odometer` sent no readings")
            && counts[1].contains("0 of 601 slots at rest"),
        "{}",
        counts[1]
    );
}
