//! `aidnav simulate`: the list, the dataset and truth written, bad scenarios and failed reruns
//! writing nothing.

use super::{aidnav, aidnav_err, aidnav_ok};

#[test]
fn lists_the_ready_made_scenarios() {
    let out = aidnav(&["simulate", "--list"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for name in [
        "paper-fig3",
        "paper-fig5",
        "auv-survey",
        "north-pole",
        "equator-circumnavigation",
        "stationary-alignment",
        "dvl-600khz",
    ] {
        assert!(text.contains(name), "{name} missing from\n{text}");
    }
}

#[test]
fn writes_dataset_and_truth_csv() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("run");
    aidnav_ok(&[
        "simulate",
        "auv-survey",
        "-o",
        out_dir.to_str().unwrap(),
        "--duration-s",
        "30",
    ]);
    let csv = std::fs::read_to_string(out_dir.join("truth.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg,x_e,y_e,z_e"
    );
    // 10 Hz rows for 30 s, plus t = 0.
    assert_eq!(lines.count(), 301);
    assert!(
        std::fs::metadata(out_dir.join("dataset.mcap"))
            .unwrap()
            .len()
            > 10_000
    );
    assert!(!out_dir.join("dataset.mcap.partial").exists());
}

#[test]
fn a_bad_scenario_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("bad.toml");
    std::fs::write(
            &scenario,
            "seed = 1\n[initial]\nlat_deg = 10.0\nlon_deg = 0.0\nh_m = 0.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 0.0\nv_n_mps = [1.0, 0.0, 0.0]\n[[segment]]\nduration_s = -3.0\n[imu]\nrate_hz = 100.0\n",
        )
        .unwrap();
    let out_dir = dir.path().join("never");
    let err = aidnav_err(&[
        "simulate",
        scenario.to_str().unwrap(),
        "-o",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        err.contains("bad.toml:11: `segment[0].duration_s`: must be > 0"),
        "{err}"
    );
    assert!(
        !out_dir.exists(),
        "output directory created for an invalid scenario"
    );
}

#[test]
fn a_failed_rerun_keeps_the_earlier_result() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("run");
    let ok = aidnav(&[
        "simulate",
        "stationary-alignment",
        "-o",
        out_dir.to_str().unwrap(),
        "--duration-s",
        "5",
    ]);
    assert!(ok.status.success());
    let before = std::fs::read(out_dir.join("dataset.mcap")).unwrap();
    let bad = aidnav(&[
        "simulate",
        "no-such-scenario",
        "-o",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8(bad.stderr)
            .unwrap()
            .contains("no ready-made scenario")
    );
    assert_eq!(std::fs::read(out_dir.join("dataset.mcap")).unwrap(), before);
}

/// A scenario whose IMU specification is a file of the user's, beside it (`../sensors/`):
/// `aidnav simulate` finds it, for the trajectory and for the check of the scenario's
/// `[estimator]` settings alike (that check had looked among the ready-made specifications
/// only, and refused the scenario); a bad setting there is still refused, naming it.
#[test]
fn a_scenario_with_its_own_sensor_file_simulates() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir_all(d.join("scenarios")).unwrap();
    std::fs::create_dir_all(d.join("sensors")).unwrap();
    let imu = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/sensors/tactical-mems-imu.toml"),
    )
    .unwrap();
    std::fs::write(d.join("sensors/my-imu.toml"), imu).unwrap();
    let scenario = d.join("scenarios/mine.toml");
    std::fs::write(
        &scenario,
        "name = \"mine\"\nseed = 1\nduration_s = 5.0\n[initial]\nlat_deg = 10.0\nlon_deg = 179.99\nh_m = 0.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 0.0\nv_n_mps = [0.0, 0.0, 0.0]\n[[segment]]\nduration_s = 5.0\n[imu]\nspec = \"my-imu\"\nrate_hz = 100.0\n[estimator]\ninitial_heading_sigma_deg = 5.0\n",
    )
    .unwrap();
    let out = d.join("run");
    aidnav_ok(&[
        "simulate",
        scenario.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(out.join("dataset.mcap").exists());
    let bad = d.join("scenarios/bad.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&scenario).unwrap().replace(
            "initial_heading_sigma_deg = 5.0",
            "initial_heading_sigma_deg = -5.0",
        ),
    )
    .unwrap();
    let err = aidnav_err(&[
        "simulate",
        bad.to_str().unwrap(),
        "-o",
        d.join("bad").to_str().unwrap(),
    ]);
    assert!(
        err.contains("bad.toml") && err.contains("initial_heading_sigma_deg"),
        "{err}"
    );
    assert!(!d.join("bad").join("dataset.mcap").exists());
}
