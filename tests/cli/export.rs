//! `aidnav export`: every format from an estimate directory, a damaged CSV located.

use super::{aidnav_err, aidnav_ok};

#[test]
fn exports_every_format_from_an_estimate_directory() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    aidnav_ok(&["simulate", "auv-survey", "-o", d, "--duration-s", "20"]);
    aidnav_ok(&["estimate", &format!("{d}/dataset.mcap"), "-o", d]);
    aidnav_ok(&["export", d, "--gps-time-offset-s", "345600"]);
    let rows = std::fs::read_to_string(dir.path().join("smoothed.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    let sbet = std::fs::read(dir.path().join("sbet_smoothed.out")).unwrap();
    assert_eq!(sbet.len(), rows * 136);
    let t0 = f64::from_le_bytes(sbet[0..8].try_into().unwrap());
    assert_eq!(t0, 345_600.0);
    assert_eq!(
        std::fs::read(dir.path().join("smrmsg_smoothed.out"))
            .unwrap()
            .len(),
        rows * 80
    );
    for f in ["smoothed.kml", "smoothed.geojson", "smoothed_export.csv"] {
        assert!(dir.path().join(f).exists(), "{f}");
    }
}

#[test]
fn a_truncated_csv_is_a_located_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cut.csv");
    std::fs::write(&p, "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg\n0,1,2,3,0,0,0,0,0,0\n1,1,2").unwrap();
    let err = aidnav_err(&["export", p.to_str().unwrap()]);
    assert!(
        err.contains("cut.csv:3:") && err.contains("truncated"),
        "{err}"
    );
}
