//! `aidnav montecarlo`: NEES bounds and NIS reported.

use super::aidnav_ok;

#[test]
fn reports_nees_bounds_and_nis() {
    let dir = tempfile::tempdir().unwrap();
    let text = aidnav_ok(&[
        "montecarlo",
        "stationary-alignment",
        "--runs",
        "4",
        "--every-s",
        "30",
        "-o",
        dir.path().to_str().unwrap(),
    ]);
    super::assert_contains(
        &text,
        &[
            "position",
            "velocity",
            "attitude",
            "NIS per sensor",
            "zupt",
            "verdict",
        ],
    );
    let csv = std::fs::read_to_string(dir.path().join("montecarlo.csv")).unwrap();
    assert!(csv.starts_with("t,nees_position,nees_velocity,nees_attitude"));
    assert_eq!(csv.lines().count(), 1 + 31);
}
