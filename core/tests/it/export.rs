//! Export round trips: a trajectory written as SBET + SMRMSG, KML and GeoJSON and read back
//! (KML and GeoJSON by independent parsers) is the same trajectory.

use aidnav_core::export::{
    TrajectoryRow, read_f64_records, read_trajectory_csv, write_geojson, write_kml, write_sbet,
    write_smrmsg,
};

/// A trajectory that crosses the date line near the North Pole and turns.
fn rows() -> Vec<TrajectoryRow> {
    (0..200)
        .map(|k| {
            let t = k as f64 * 0.5;
            TrajectoryRow {
                t,
                lat: (88.5 + 0.004 * t).to_radians(),
                lon: (179.8 + 0.01 * t).rem_euclid(360.0).to_radians()
                    - if 179.8 + 0.01 * t > 180.0 {
                        2.0 * std::f64::consts::PI
                    } else {
                        0.0
                    },
                h: 100.0 + t,
                v_ned: [3.0, 2.0, -1.0],
                rph: [
                    0.01,
                    -0.02,
                    (0.5 + 0.01 * t).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI,
                ],
                sigma_ned: [0.1, 0.2, 0.3],
                sigma_v_ned: [0.01, 0.02, 0.03],
                sigma_rph: [1e-4, 2e-4, 3e-4],
            }
        })
        .collect()
}

#[test]
fn sbet_and_smrmsg_round_trip() {
    let r = rows();
    let mut sbet = Vec::new();
    write_sbet(&mut sbet, &r, 345_600.0).unwrap();
    assert_eq!(sbet.len(), 136 * r.len());
    let back = read_f64_records(&sbet, 17).unwrap();
    for (a, b) in r.iter().zip(&back) {
        assert_eq!(b[0], a.t + 345_600.0);
        assert_eq!((b[1], b[2], b[3]), (a.lat, a.lon, a.h));
        assert_eq!((b[4], b[5], b[6]), (a.v_ned[0], a.v_ned[1], a.v_ned[2]));
        assert_eq!((b[7], b[8], b[9]), (a.rph[0], a.rph[1], a.rph[2]));
        assert_eq!(b[10], 0.0, "wander angle");
    }
    // The differenced body rate relative to E: the heading turns at 0.01 rad/s, and near the
    // pole the longitude rate (0.01 deg/s) turns NED about the down axis by -sin(lat) of it.
    let mid = &back[100];
    let lat = 88.7f64.to_radians();
    let want = 0.01 - lat.sin() * 0.01f64.to_radians();
    assert!(
        (mid[16] - want).abs() < 1e-5,
        "z rate {} vs {want}",
        mid[16]
    );
    let mut rms = Vec::new();
    write_smrmsg(&mut rms, &r, 345_600.0).unwrap();
    let back = read_f64_records(&rms, 10).unwrap();
    for (a, b) in r.iter().zip(&back) {
        assert_eq!(
            (b[1], b[2], b[3]),
            (a.sigma_ned[0], a.sigma_ned[1], a.sigma_ned[2])
        );
        assert!(
            (b[9] - a.sigma_rph[2].to_degrees() * 60.0).abs() < 1e-12,
            "heading RMS in arc minutes"
        );
    }
    assert!(read_f64_records(&rms[..rms.len() - 3], 10).is_err());
}

#[test]
fn kml_parsed_by_an_xml_parser_gives_the_track() {
    let r = rows();
    let mut kml = Vec::new();
    write_kml(&mut kml, &r, "test <track> & co").unwrap();
    let text = String::from_utf8(kml).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let coords = doc
        .descendants()
        .find(|n| n.has_tag_name("coordinates"))
        .unwrap()
        .text()
        .unwrap();
    let pts: Vec<Vec<f64>> = coords
        .split_whitespace()
        .map(|p| p.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(pts.len(), r.len());
    for (a, p) in r.iter().zip(&pts) {
        assert!(
            (p[0] - a.lon.to_degrees()).abs() < 1e-9
                && (p[1] - a.lat.to_degrees()).abs() < 1e-9
                && (p[2] - a.h).abs() < 1e-4
        );
    }
    let name = doc
        .descendants()
        .find(|n| n.has_tag_name("name"))
        .unwrap()
        .text()
        .unwrap();
    assert_eq!(name, "test <track> & co");
}

#[test]
fn geojson_parsed_by_a_json_parser_gives_the_track_split_at_the_date_line() {
    let r = rows();
    let mut gj = Vec::new();
    write_geojson(&mut gj, &r, "track").unwrap();
    let v: serde_json::Value = serde_json::from_slice(&gj).unwrap();
    let geom = &v["features"][0]["geometry"];
    assert_eq!(
        geom["type"], "MultiLineString",
        "the track crosses the date line"
    );
    let parts = geom["coordinates"].as_array().unwrap();
    assert_eq!(parts.len(), 2);
    let pts: Vec<&serde_json::Value> = parts.iter().flat_map(|p| p.as_array().unwrap()).collect();
    assert_eq!(pts.len(), r.len());
    for (a, p) in r.iter().zip(pts) {
        let lon = p[0].as_f64().unwrap();
        assert!(
            (lon - a.lon.to_degrees()).abs() < 1e-9
                && (p[1].as_f64().unwrap() - a.lat.to_degrees()).abs() < 1e-9
        );
    }
    assert_eq!(
        v["features"][0]["properties"]["t_s"]
            .as_array()
            .unwrap()
            .len(),
        r.len()
    );
}

#[test]
fn csv_errors_name_file_and_line() {
    let header = "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg\n";
    let ok = format!("{header}0,1,2,3,0,0,0,0,0,0\n1,1,2,3,0,0,0,0,0,0\n");
    assert_eq!(
        read_trajectory_csv(ok.as_bytes(), "a.csv").unwrap().len(),
        2
    );
    let cut = format!("{header}0,1,2,3,0,0,0,0,0,0\n1,1,2,3,0,0");
    let e = read_trajectory_csv(cut.as_bytes(), "a.csv")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("a.csv:3:") && e.contains("truncated"), "{e}");
    let back = format!("{header}1,1,2,3,0,0,0,0,0,0\n0.5,1,2,3,0,0,0,0,0,0\n");
    let e = read_trajectory_csv(back.as_bytes(), "a.csv")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("a.csv:3:") && e.contains("does not increase"),
        "{e}"
    );
    let bad = format!("{header}0,x,2,3,0,0,0,0,0,0\n");
    let e = read_trajectory_csv(bad.as_bytes(), "a.csv")
        .unwrap_err()
        .to_string();
    assert!(e.contains("a.csv:2: column `lat_deg`"), "{e}");
    let e = read_trajectory_csv("t,lat_deg\n".as_bytes(), "a.csv")
        .unwrap_err()
        .to_string();
    assert!(e.contains("a.csv:1: no column `lon_deg`"), "{e}");
}
