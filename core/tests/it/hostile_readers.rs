//! Property tests of every text and MAT reader (issue 14): mutated valid files (bytes changed,
//! inserted, deleted, truncated) never panic, and every error is one line of readable length
//! that names the file. 2000 cases per reader (`cargo test -p aidnav-core --test it
//! hostile_readers`); the counts are in the README.

use proptest::prelude::*;

use aidnav_core::filter::FilterConfig;
use aidnav_core::filter::settings::{DEFAULT_INITIAL, EstimatorSettings};
use aidnav_core::import::{csv_map, kfgins, mat, navego};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::{Scenario, Source};

const CRAFTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/data/crafted");

/// A mutation: at a relative position, replace, insert or delete bytes, or cut there.
#[derive(Clone, Debug)]
enum Edit {
    Set(f64, u8),
    Insert(f64, Vec<u8>),
    Delete(f64, usize),
    Cut(f64),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (0.0..1.0f64, any::<u8>()).prop_map(|(p, b)| Edit::Set(p, b)),
        (
            0.0..1.0f64,
            prop_oneof![
                proptest::collection::vec(any::<u8>(), 1..8),
                // Tokens that readers must weigh: numbers out of range, NaN, quotes, brackets.
                prop::sample::select(vec![
                    b"nan".to_vec(),
                    b"inf".to_vec(),
                    b"-1e300".to_vec(),
                    b"1e999".to_vec(),
                    b"\"".to_vec(),
                    b"[".to_vec(),
                    b"]".to_vec(),
                    b",".to_vec(),
                    b"\n".to_vec(),
                    b"=".to_vec(),
                    b"0".to_vec(),
                    b"-".to_vec(),
                    b"\xff\xfe".to_vec(),
                ]),
            ]
        )
            .prop_map(|(p, b)| Edit::Insert(p, b)),
        (0.0..1.0f64, 1usize..16).prop_map(|(p, n)| Edit::Delete(p, n)),
        (0.0..1.0f64).prop_map(Edit::Cut),
    ]
}

fn apply(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for e in edits {
        let at = |p: f64, n: usize| ((p * n as f64) as usize).min(n);
        match e {
            Edit::Set(p, x) if !b.is_empty() => {
                let i = at(*p, b.len() - 1);
                b[i] = *x;
            }
            Edit::Insert(p, x) => {
                let i = at(*p, b.len());
                b.splice(i..i, x.iter().copied());
            }
            Edit::Delete(p, n) => {
                let i = at(*p, b.len());
                let j = (i + n).min(b.len());
                b.drain(i..j);
            }
            Edit::Cut(p) => {
                let i = at(*p, b.len());
                b.truncate(i);
            }
            _ => {}
        }
    }
    b
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// One line, readable length, naming `file`.
fn clear(e: &str, file: &str) -> Result<(), TestCaseError> {
    prop_assert!(!e.contains('\n'), "two lines: {e}");
    prop_assert!(e.len() < 1200, "{} bytes: {}", e.len(), &e[..200]);
    prop_assert!(e.contains(file), "no file named: {e}");
    Ok(())
}

const IMU_TXT: &str = "# t gx gy gz ax ay az\n0.000 0 0 0 0 0 -0.0981\n0.010 1e-5 0 0 0 0 -0.0981\n0.020 0 1e-5 0 0 0.001 -0.0981\n0.030 0 0 1e-5 0 0 -0.0981\n";
const GNSS_TXT: &str = "0.0 45.0 7.0 100.0 1.0 1.0 2.0\n1.0 45.00001 7.0 100.0 1.0 1.0 2.0\n2.0 45.00002 7.00001 100.5 1.0 1.0 2.0\n";
const NAV_TXT: &str =
    "2000 0.0 45.0 7.0 100.0 0 0 0 0 0 30\n2000 1.0 45.00001 7.0 100.0 1 0 0 0 0 30\n";
const TRAJ: &str = "t,lat_deg,lon_deg,h,v_n,v_e,v_d,roll_deg,pitch_deg,heading_deg,sigma_n,sigma_e,sigma_d,sigma_v_n,sigma_v_e,sigma_v_d,sigma_roll_deg,sigma_pitch_deg,sigma_heading_deg\n0.0,89.9,-179.9,10.0,1,2,0,0,0,10,1,1,1,0.1,0.1,0.1,0.5,0.5,1\n0.1,89.9,-179.9,10.0,1,2,0,0,0,10,1,1,1,0.1,0.1,0.1,0.5,0.5,1\n";
const STEPS: &str = "[imu]\nwild_points = { window = 11, threshold = 8.0 }\ndecimate = 2\n[[sensor]]\nname = \"usbl\"\ntime_offset_s = -0.1\nwild_points = { window = 11, threshold = 5.0 }\n";
const MAPPING: &str = "[imu]\nfile = \"imu.csv\"\ntime_column = \"t\"\nkind = \"rate\"\ngyro_columns = [\"gx\", \"gy\", \"gz\"]\ngyro_unit = \"deg_per_s\"\naccel_columns = [\"ax\", \"ay\", \"az\"]\naccel_unit = \"g\"\naxes = \"flu\"\n[gnss]\nfile = \"gnss.csv\"\ntime_column = \"t\"\nlat_column = \"lat\"\nlon_column = \"lon\"\nheight_column = \"h\"\nangle_unit = \"deg\"\nsigma_horizontal_m = 1.0\nsigma_vertical_m = 2.0\nlever_arm_b_m = [0.0, 0.0, 0.0]\n";
const IMU_CSV: &str =
    "t,gx,gy,gz,ax,ay,az\n0.0,0,0,0,0,0,1\n0.01,0.1,0,0,0,0,1\n0.02,0,0,0.1,0.01,0,1\n";
const GNSS_CSV: &str = "t,lat,lon,h\n0.0,45.0,7.0,100\n1.0,45.00001,7.0,100\n";

/// A KF-GINS text reader.
type TextReader = fn(&str, &str) -> Result<Vec<Vec<f64>>, navego::ImportError>;

fn cfg() -> ProptestConfig {
    ProptestConfig {
        cases: 2000,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A compressed MAT file made from a crafted one: its variable as a zlib element.
fn compressed_mat() -> Vec<u8> {
    use std::io::Write;
    let plain = std::fs::read(format!("{CRAFTED}/imu-rates-in-degrees.mat")).unwrap();
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
    z.write_all(&plain[128..]).unwrap();
    let data = z.finish().unwrap();
    let mut out = plain[..128].to_vec();
    out.extend_from_slice(&15u32.to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(&data);
    out
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn mat_and_navego(which in 0usize..5, edits in proptest::collection::vec(edit(), 1..4)) {
        let seed = match which {
            0 => std::fs::read(format!("{CRAFTED}/imu-rates-in-degrees.mat")).unwrap(),
            1 => std::fs::read(format!("{CRAFTED}/gnss-lat-in-degrees.mat")).unwrap(),
            2 => std::fs::read(format!("{CRAFTED}/imu-dims-disagree.mat")).unwrap(),
            _ => compressed_mat(),
        };
        let b = apply(&seed, &edits);
        match mat::read_mat(&b[..]) {
            Ok(vars) => {
                for r in [navego::read_imu(&vars, "x.mat").err(), navego::read_gnss(&vars, "x.mat").err()].into_iter().flatten() {
                    clear(&r.to_string(), "x.mat")?;
                }
            }
            Err(e) => prop_assert!(!e.to_string().contains('\n')),
        }
    }

    #[test]
    fn kf_gins_text(which in 0usize..3, edits in proptest::collection::vec(edit(), 1..4)) {
        let (seed, f): (&str, TextReader) = match which {
            0 => (IMU_TXT, kfgins::read_imu),
            1 => (GNSS_TXT, kfgins::read_gnss),
            _ => (NAV_TXT, kfgins::read_nav),
        };
        let t = text(&apply(seed.as_bytes(), &edits));
        match f(&t, "k.txt") {
            Ok(rows) => {
                // What is accepted is finite.
                prop_assert!(rows.iter().flatten().all(|x| x.is_finite()));
            }
            Err(e) => clear(&e.to_string(), "k.txt")?,
        }
    }

    #[test]
    fn trajectory_csv(edits in proptest::collection::vec(edit(), 1..4)) {
        let b = apply(TRAJ.as_bytes(), &edits);
        match aidnav_core::export::read_trajectory_csv(&b[..], "filter.csv") {
            Ok(rows) => {
                for r in &rows {
                    prop_assert!(r.t.is_finite() && r.lat.abs() <= std::f64::consts::FRAC_PI_2 && r.h.is_finite());
                    prop_assert!(r.v_ned.iter().all(|x| x.is_finite()));
                }
            }
            Err(e) => clear(&e.to_string(), "filter.csv")?,
        }
    }

    #[test]
    fn scenario_and_sensor_spec(spec in any::<bool>(), edits in proptest::collection::vec(edit(), 1..4)) {
        let base = builtin::scenario("usbl-wild-points").unwrap().1;
        if spec {
            // The sensor specification file is the damaged one.
            let usbl = builtin::sensor_spec("usbl").unwrap().1;
            let t = text(&apply(usbl.as_bytes(), &edits));
            let resolve = |n: &str| if n == "usbl" { Some(("usbl.toml".to_owned(), t.clone())) } else { builtin::sensor_spec(n) };
            if let Err(e) = Scenario::parse(Source::new("s.toml", base), &resolve) {
                let m = e.to_string();
                prop_assert!(!m.contains('\n') && m.len() < 1200, "{}", m);
                prop_assert!(m.contains("usbl.toml") || m.contains("s.toml"), "{}", m);
            }
        } else {
            let t = text(&apply(base.as_bytes(), &edits));
            if let Err(e) = Scenario::parse(Source::new("s.toml", &t), &builtin::sensor_spec) {
                let m = e.to_string();
                prop_assert!(!m.contains('\n') && m.len() < 1200, "{}", m);
                prop_assert!(m.contains("s.toml") || m.contains(".toml"), "{}", m);
            }
        }
    }

    #[test]
    fn estimator_settings(edits in proptest::collection::vec(edit(), 1..4)) {
        let base = builtin::scenario("auv-survey").unwrap().1;
        let s = builtin::load("auv-survey").unwrap().unwrap();
        let cfg = FilterConfig::matching(&s, DEFAULT_INITIAL);
        let t = text(&apply(base.as_bytes(), &edits));
        match EstimatorSettings::parse(Source::new("e.toml", &t), &cfg) {
            Ok(st) => {
                let i = &st.filter.initial;
                prop_assert!(i.horizontal_m > 0.0 && i.heading_rad > 0.0 && st.output_rate_hz > 0.0);
                prop_assert!(st.filter.propagation_interval_s > 0.0);
            }
            Err(e) => clear(&e.to_string(), "e.toml")?,
        }
    }

    #[test]
    fn preprocessing_steps(edits in proptest::collection::vec(edit(), 1..4)) {
        let t = text(&apply(STEPS.as_bytes(), &edits));
        if let Err(e) = aidnav_core::preproc::parse_config(&t, "steps.toml") {
            clear(&e.to_string(), "steps.toml")?;
        }
    }

    #[test]
    fn csv_mapping_and_its_files(which in 0usize..3, edits in proptest::collection::vec(edit(), 1..4)) {
        let dir = tempfile::tempdir().unwrap();
        let mut files = [MAPPING.to_owned(), IMU_CSV.to_owned(), GNSS_CSV.to_owned()];
        files[which] = text(&apply(files[which].as_bytes(), &edits));
        let p = dir.path().join("map.toml");
        std::fs::write(&p, &files[0]).unwrap();
        std::fs::write(dir.path().join("imu.csv"), &files[1]).unwrap();
        std::fs::write(dir.path().join("gnss.csv"), &files[2]).unwrap();
        match csv_map::import(&files[0], &p) {
            Ok(m) => prop_assert!(m.imu.iter().chain(&m.gnss).flatten().all(|x| x.is_finite())),
            Err(e) => {
                let m = e.to_string();
                prop_assert!(!m.contains('\n') && m.len() < 1200, "{}", m);
                // It names the mapping or the data file it read (or tried to: a damaged name).
                prop_assert!(m.contains(&dir.path().display().to_string()), "{}", m);
            }
        }
    }
}

#[test]
fn a_nan_row_in_a_csv_import_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("map.toml");
    std::fs::write(&p, MAPPING).unwrap();
    std::fs::write(
        dir.path().join("imu.csv"),
        IMU_CSV.replace("0.01,0.1", "0.01,NaN"),
    )
    .unwrap();
    std::fs::write(dir.path().join("gnss.csv"), GNSS_CSV).unwrap();
    let e = csv_map::import(MAPPING, &p).unwrap_err().to_string();
    assert!(
        e.contains("imu.csv:3: column `gx`: `NaN` is not a finite number"),
        "{e}"
    );
}

/// The case the property test above found: an edit that turns `kind = "position"` into
/// `kind = "positi\non"` (a TOML escape for a newline) made the error echo a line break, in
/// the sensor kind, the IMU kind and a specification's name alike. Each is now one line.
#[test]
fn a_string_with_a_newline_escape_gives_a_one_line_error() {
    let base = builtin::scenario("usbl-wild-points").unwrap().1;
    let usbl = builtin::sensor_spec("usbl").unwrap().1;
    let bad_kind = usbl.replace("kind = \"position\"", "kind = \"positi\\non\"");
    assert_ne!(bad_kind, usbl, "the spec has kind = \"position\"");
    let resolve = |n: &str| {
        if n == "usbl" {
            Some(("usbl.toml".to_owned(), bad_kind.clone()))
        } else {
            builtin::sensor_spec(n)
        }
    };
    let e = Scenario::parse(Source::new("s.toml", base), &resolve).unwrap_err();
    let m = e.to_string();
    assert!(
        !m.contains('\n') && m.contains("unknown sensor kind"),
        "{m}"
    );
    let bad_spec = base.replacen("spec = \"usbl\"", "spec = \"us\\nbl\"", 1);
    assert_ne!(bad_spec, base, "the scenario names the usbl spec");
    let e = Scenario::parse(Source::new("s.toml", &bad_spec), &builtin::sensor_spec).unwrap_err();
    let m = e.to_string();
    assert!(
        !m.contains('\n') && m.contains("no sensor specification"),
        "{m}"
    );
}
