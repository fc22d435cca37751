//! CSV import with a column/unit/axis mapping: the rover set written as CSV in FLU axes,
//! deg/s and g, GPS week seconds, GNSS in radians.
use super::aidnav;
use std::fmt::Write as _;

const WEEK: f64 = 2200.0;
const T0: f64 = 345_600.0;

const MAPPING: &str = r#"[imu]
file = "imu.csv"
time_column = "sow"
week_column = "week"
kind = "rate"
gyro_columns = ["wx", "wy", "wz"]
gyro_unit = "deg_per_s"
accel_columns = ["ax", "ay", "az"]
accel_unit = "g"
axes = "flu"

[gnss]
file = "gnss.csv"
time_column = "sow"
week_column = "week"
lat_column = "lat"
lon_column = "lon"
height_column = "h"
angle_unit = "rad"
sigma_horizontal_m = 1.0
sigma_vertical_m = 1.0
lever_arm_b_m = [-0.156, 0.511, 0.004]
"#;

fn fixture(dir: &std::path::Path) -> (f64, f64) {
    let (imu, g) = super::rover();
    let mut s = String::from("week,sow,wx,wy,wz,ax,ay,az\n");
    for k in 0..imu.t.len() {
        let (w, f) = (
            imu.wb[k] * (180.0 / std::f64::consts::PI),
            imu.fb[k] / 9.806_65,
        );
        // FRD -> FLU: x stays, y and z change sign.
        writeln!(
            s,
            "{WEEK},{:.9},{:.12e},{:.12e},{:.12e},{:.12e},{:.12e},{:.12e}",
            T0 + imu.t[k],
            w.x,
            -w.y,
            -w.z,
            f.x,
            -f.y,
            -f.z
        )
        .unwrap();
    }
    std::fs::write(dir.join("imu.csv"), s).unwrap();
    let mut s = String::from("week,sow,lat,lon,h\n");
    for (i, &t) in g.t.iter().enumerate().step_by(20) {
        let [lat, lon, h] = g.llh[i];
        writeln!(s, "{WEEK},{:.6},{lat:.14},{lon:.14},{h:.4}", T0 + t).unwrap();
    }
    std::fs::write(dir.join("gnss.csv"), s).unwrap();
    std::fs::write(dir.join("mapping.toml"), MAPPING).unwrap();
    let dt = imu.t[1] - imu.t[0];
    (imu.wb[1].y * dt, imu.fb[1].z * dt)
}

fn import(dir: &std::path::Path, mapping: &str) -> std::process::Output {
    let d = dir.to_str().unwrap();
    aidnav(&super::with_model(
        &[
            "import",
            "csv",
            "--mapping",
            &format!("{d}/{mapping}"),
            "-o",
            d,
        ],
        &[],
    ))
}

#[test]
fn units_axes_and_week_seconds_are_converted() {
    let dir = tempfile::tempdir().unwrap();
    let (dtheta_y, dv_z) = fixture(dir.path());
    let out = import(dir.path(), "mapping.toml");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let first = super::first_imu(&dir.path().join("dataset.mcap"));
    // Back in forward-right-down, rad and m/s, against the source's own values (to the
    // 1e-7 relative that the CSV's 9-decimal times leave of a 5 ms interval).
    assert!(
        (first.inc.dtheta_ib_b.get(1) / dtheta_y - 1.0).abs() < 1e-7,
        "{} vs {dtheta_y}",
        first.inc.dtheta_ib_b.get(1)
    );
    assert!(
        (first.inc.dv_ib_b.get(2) / dv_z - 1.0).abs() < 1e-7,
        "{} vs {dv_z}",
        first.inc.dv_ib_b.get(2)
    );
    // Mission time starts at the first sample (week seconds removed).
    assert!(first.t > 0.0 && first.t < 0.01, "{}", first.t);
    let out = aidnav(&[
        "estimate",
        dir.path().join("dataset.mcap").to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
        "--no-smooth",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let (used, _) = super::fixes_used(&text);
    assert!(used > 200, "{text}");
}

#[test]
fn mapping_mistakes_are_named() {
    let dir = tempfile::tempdir().unwrap();
    fixture(dir.path());
    let cases = [
        (
            MAPPING.replace("\"wz\"", "\"omega_z\""),
            "mapping.toml:6: `imu.gyro_columns`",
            "has no column `omega_z` (it has: week, sow, wx",
        ),
        (
            MAPPING.replace("gyro_unit = \"deg_per_s\"", "gyro_unit = \"deg\""),
            "mapping.toml:7: `imu.gyro_unit`",
            "does not go with kind = rate",
        ),
        (
            MAPPING.replace("axes = \"flu\"", "axes = \"nwu\""),
            "mapping.toml:10: `imu.axes`",
            "axes `nwu`: expected frd, flu, rfu",
        ),
        (
            MAPPING.replace(
                "time_column = \"sow\"\nweek_column = \"week\"\nkind",
                "time_column = \"t\"\nweek_column = \"week\"\nkind",
            ),
            "mapping.toml:3: `imu.time_column`",
            "has no column `t`",
        ),
        (
            MAPPING.replace("sigma_vertical_m = 1.0\n", ""),
            "mapping.toml",
            "give exactly one of `gnss.sigma_vertical_m`",
        ),
        (
            MAPPING.replace("kind = \"rate\"", "kinds = \"rate\""),
            "mapping.toml:5",
            "unknown field `kinds`",
        ),
    ];
    for (i, (text, at, what)) in cases.iter().enumerate() {
        let name = format!("m{i}.toml");
        std::fs::write(dir.path().join(&name), text.replace("mapping.toml", &name)).unwrap();
        let out = import(dir.path(), &name);
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8(out.stderr).unwrap();
        let at = at.replace("mapping.toml", &name);
        assert!(
            err.contains(&at) && err.contains(what),
            "case {i}: got {err}\nwant {at} ... {what}"
        );
    }
    // A truncated last line of the IMU file.
    let imu = std::fs::read_to_string(dir.path().join("imu.csv")).unwrap();
    let cut = &imu[..imu.len() - 40];
    std::fs::write(dir.path().join("imu.csv"), cut).unwrap();
    let err = String::from_utf8(import(dir.path(), "mapping.toml").stderr).unwrap();
    let lines = cut.lines().count();
    assert!(
        err.contains(&format!("imu.csv:{lines}: ")) && err.contains("truncated"),
        "{err}"
    );
}

/// The GNSS columns are held to what the other importers check, each error at its own file
/// line (blank lines counted): a sigma column negative from one row on, a sigma of 1e-300 m,
/// a longitude of 500 deg, a height of 1e9 m. All four imported with exit 0 (the negative
/// sigmas were refused one by one by the estimator, 178 m RMS; 1e-300 ended the estimate with
/// a covariance not positive definite). A repeated IMU stamp after a blank line is named at
/// its line, and a byte-order mark before the header is not part of a column's name.
#[test]
fn gnss_values_out_of_range_are_refused_at_their_line() {
    let dir = tempfile::tempdir().unwrap();
    fixture(dir.path());
    let d = dir.path();
    let gnss = std::fs::read_to_string(d.join("gnss.csv")).unwrap();
    // A sigma column.
    let with_sigma: String = gnss
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 {
                format!("{l},sn\n")
            } else {
                format!("{l},{}\n", if i >= 100 { "-1.0" } else { "1.0" })
            }
        })
        .collect();
    let mapping = MAPPING.replace(
        "sigma_horizontal_m = 1.0",
        "sigma_horizontal_column = \"sn\"",
    );
    std::fs::write(d.join("ms.toml"), &mapping).unwrap();
    let edit_row = |row: usize, col: usize, value: &str| -> String {
        with_sigma
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i == row {
                    let mut f: Vec<&str> = l.split(',').collect();
                    f[col] = value;
                    f.join(",") + "\n"
                } else {
                    format!("{l}\n")
                }
            })
            .collect()
    };
    let clean_sigma = edit_row(usize::MAX, 0, "");
    let clean_sigma = clean_sigma.replace(",-1.0\n", ",1.0\n");
    let cases = [
        (with_sigma.clone(), 101, "column `sn`: a fix sigma of -1 m"),
        (edit_row(50, 5, "1e-300"), 51, "a fix sigma of 1e-300 m"),
        (edit_row(30, 3, "8.726646259971648"), 31, "longitude 500"),
        (
            edit_row(40, 4, "1e9"),
            41,
            "column `h`: height 1000000000 m outside",
        ),
    ];
    for (i, (text, line, what)) in cases.iter().enumerate() {
        let text = if i >= 2 {
            text.replace(",-1.0\n", ",1.0\n")
        } else {
            text.clone()
        };
        std::fs::write(d.join("gnss.csv"), &text).unwrap();
        let out = import(d, "ms.toml");
        let err = String::from_utf8_lossy(&out.stderr);
        println!("case {i}: {err}");
        assert_eq!(out.status.code(), Some(2), "case {i}: {err}");
        assert!(
            err.contains(&format!("gnss.csv:{line}: ")) && err.contains(what),
            "case {i}: {err}"
        );
    }
    // The clean file with its sigma column imports.
    std::fs::write(d.join("gnss.csv"), &clean_sigma).unwrap();
    let out = import(d, "ms.toml");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A byte-order mark before the IMU header, and a repeated stamp after a blank line.
    let imu = std::fs::read_to_string(d.join("imu.csv")).unwrap();
    std::fs::write(d.join("imu.csv"), format!("\u{feff}{imu}")).unwrap();
    let out = import(d, "ms.toml");
    assert!(
        out.status.success(),
        "BOM: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // ... alone on a line before a blank one and the header.
    std::fs::write(d.join("imu.csv"), format!("\u{feff}\n\n{imu}")).unwrap();
    let out = import(d, "ms.toml");
    assert!(
        out.status.success(),
        "BOM line: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Comment lines (`#`, `%`: a receiver's or RTKLIB's notes) before the header and between
    // rows; they had been refused as a field-count error.
    let mut lines: Vec<String> = imu.lines().map(str::to_owned).collect();
    lines.insert(50, "# engine started".into());
    std::fs::write(
        d.join("imu.csv"),
        format!(
            "# exported by a logger\n% t in GPS week seconds\n{}\n",
            lines.join("\n")
        ),
    )
    .unwrap();
    let out = import(d, "ms.toml");
    assert!(
        out.status.success(),
        "comments: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A repeated stamp after a blank line and a comment, at its file line.
    let mut lines: Vec<String> = imu.lines().map(str::to_owned).collect();
    let dup = lines[100].clone();
    lines.insert(101, String::new());
    lines.insert(102, "# a note".into());
    lines.insert(103, dup);
    std::fs::write(d.join("imu.csv"), lines.join("\n") + "\n").unwrap();
    let err = String::from_utf8_lossy(&import(d, "ms.toml").stderr).into_owned();
    assert!(
        err.contains("imu.csv:104: ") && err.contains("does not increase"),
        "{err}"
    );
}

/// The dataset's GNSS velocity measurements: (t, v north, east, down, sigma).
fn velocities(path: &std::path::Path) -> Vec<[f64; 5]> {
    use aidnav_core::dataset::records::{MeasValue, Record};
    let reader =
        aidnav_core::dataset::DatasetReader::new(std::fs::File::open(path).unwrap()).unwrap();
    reader
        .filter_map(|r| match r.unwrap() {
            Record::Measurement(m) => match m.value {
                MeasValue::Velocity {
                    v_n,
                    sigma_horizontal_mps,
                    ..
                } => Some([m.t, v_n.x, v_n.y, v_n.z, sigma_horizontal_mps]),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

/// GNSS velocity columns (the issue's "GNSS velocity imported where present"; the CSV mapping
/// had none): the rover's RTK velocity written north-east-down and, in other columns,
/// east-north-up. Either mapping gives a `gnss-velocity` sensor whose measurements are the
/// file's NED velocity at every fix, with the stated sigma, and the estimate uses them. A
/// missing frame, a frame not known and a sigma out of range are refused at their line.
#[test]
fn gnss_velocity_columns_in_either_frame_are_the_same_measurements() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    fixture(d);
    let (_, g) = super::rover();
    // A status column of text and gaps, which the mapping does not read (a column not read
    // had to hold numbers too); every tenth fix without velocity (empty cells).
    let mut s = String::from("week,sow,lat,lon,h,vn,ve,vd,e_rate,n_rate,u_rate,sv,status\n");
    let mut want = Vec::new();
    for (j, (i, &t)) in g.t.iter().enumerate().step_by(20).enumerate() {
        let [lat, lon, h] = g.llh[i];
        let [vn, ve, vd] = g.vel.as_ref().unwrap()[i];
        // A sigma column that varies from fix to fix.
        let sv = 0.02 + 0.01 * (i % 3) as f64;
        let status = if j % 2 == 0 { "RTK fixed" } else { "" };
        if j % 10 == 5 {
            writeln!(
                s,
                "{WEEK},{:.6},{lat:.14},{lon:.14},{h:.4},,,,,,,,{status}",
                T0 + t
            )
            .unwrap();
            continue;
        }
        writeln!(
            s,
            "{WEEK},{:.6},{lat:.14},{lon:.14},{h:.4},{vn:.6},{ve:.6},{vd:.6},{ve:.6},{vn:.6},{:.6},{sv},{status}",
            T0 + t,
            -vd
        )
        .unwrap();
        want.push([vn, ve, vd, sv]);
    }
    std::fs::write(d.join("gnss.csv"), s).unwrap();
    let ned = MAPPING.to_owned()
        + "velocity_columns = [\"vn\", \"ve\", \"vd\"]\nvelocity_frame = \"ned\"\nvelocity_sigma_column = \"sv\"\n";
    let enu = MAPPING.to_owned()
        + "velocity_columns = [\"e_rate\", \"n_rate\", \"u_rate\"]\nvelocity_frame = \"enu\"\nvelocity_sigma_column = \"sv\"\n";
    let mut got = Vec::new();
    for (name, text) in [("ned.toml", &ned), ("enu.toml", &enu)] {
        std::fs::write(d.join(name), text).unwrap();
        let out = import(d, name);
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v = velocities(&d.join("dataset.mcap"));
        let toml = std::fs::read_to_string(d.join("estimator.toml")).unwrap();
        assert!(toml.contains("name = \"gnss-velocity\""), "{toml}");
        got.push(v);
    }
    assert_eq!(got[0], got[1], "the two frames differ");
    // The fixes from the first IMU sample on, each the file's own velocity and sigma.
    let v = &got[0];
    assert!(v.len() > 200, "{} velocities", v.len());
    let first = want.len() - v.len();
    for (m, w) in v.iter().zip(&want[first..]) {
        for k in 0..4 {
            assert!((m[k + 1] - w[k]).abs() < 1e-6, "{m:?} vs {w:?}");
        }
    }
    let out = aidnav(&[
        "estimate",
        d.join("dataset.mcap").to_str().unwrap(),
        "-o",
        d.to_str().unwrap(),
        "--no-smooth",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    let line = text
        .lines()
        .find(|l| l.starts_with("gnss-velocity "))
        .unwrap_or_else(|| panic!("no gnss-velocity line in {text}"));
    println!("{line}");
    let used: usize = line.split_whitespace().nth(2).unwrap().parse().unwrap();
    assert!(used > 200, "{line}");
    // Mistakes, at their lines (the mapping's velocity keys are its last three, lines 23-25).
    for (text, at, what) in [
        (
            ned.replace("velocity_frame = \"ned\"\n", ""),
            "m.toml:23: `gnss.velocity_columns`",
            "give `gnss.velocity_frame` (ned or enu)",
        ),
        (
            ned.replace("\"ned\"", "\"nwu\""),
            "m.toml:24: `gnss.velocity_frame`",
            "`nwu`: ned or enu",
        ),
        (
            ned.replace(
                "velocity_sigma_column = \"sv\"",
                "velocity_sigma_mps = 1e-300",
            ),
            "m.toml:25: `gnss.velocity_sigma_mps`",
            "must be 0.0001 .. 100 m/s",
        ),
    ] {
        std::fs::write(d.join("m.toml"), &text).unwrap();
        let out = import(d, "m.toml");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(at) && err.contains(what), "{err}");
    }
    // A velocity partly given, the same column twice, a column name the header has twice.
    let gnss = std::fs::read_to_string(d.join("gnss.csv")).unwrap();
    let mut lines: Vec<String> = gnss.lines().map(str::to_owned).collect();
    let f: Vec<&str> = lines[30].split(',').collect();
    let partial = [&f[..5], &["1.0", "", "0.5"], &f[8..]].concat().join(",");
    lines[30] = partial;
    std::fs::write(d.join("gnss.csv"), lines.join("\n") + "\n").unwrap();
    let out = import(d, "ned.toml");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(
            "gnss.csv:31: column `ve`: `` is not a finite number (a velocity is three numbers"
        ),
        "{err}"
    );
    std::fs::write(d.join("gnss.csv"), &gnss).unwrap();
    std::fs::write(
        d.join("m.toml"),
        ned.replace("[\"vn\", \"ve\", \"vd\"]", "[\"vn\", \"vn\", \"vd\"]"),
    )
    .unwrap();
    let err = String::from_utf8_lossy(&import(d, "m.toml").stderr).into_owned();
    assert!(
        err.contains("m.toml:23: `gnss.velocity_columns`: three different columns"),
        "{err}"
    );
    std::fs::write(
        d.join("m.toml"),
        ned.replace(
            "velocity_sigma_column = \"sv\"",
            "velocity_sigma_column = \"vd\"",
        ),
    )
    .unwrap();
    let err = String::from_utf8_lossy(&import(d, "m.toml").stderr).into_owned();
    assert!(
        err.contains("m.toml:25: `gnss.velocity_sigma_column`: one of the velocity columns"),
        "{err}"
    );
    // Velocity columns mapped, every cell empty.
    let empty: String = gnss
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let mut f: Vec<&str> = l.split(',').collect();
            if i > 0 {
                f[5..12].fill("");
            }
            f.join(",") + "\n"
        })
        .collect();
    std::fs::write(d.join("gnss.csv"), empty).unwrap();
    let err = String::from_utf8_lossy(&import(d, "ned.toml").stderr).into_owned();
    assert!(
        err.contains("ned.toml:23: `gnss.velocity_columns`: every fix's velocity in")
            && err.contains("is empty"),
        "{err}"
    );
    std::fs::write(d.join("gnss.csv"), gnss.replacen(",status", ",lat", 1)).unwrap();
    let err = String::from_utf8_lossy(&import(d, "ned.toml").stderr).into_owned();
    assert!(
        err.contains("`gnss.lat_column`") && err.contains("has two columns named `lat`"),
        "{err}"
    );
    std::fs::write(d.join("gnss.csv"), &gnss).unwrap();
    // A sigma column holding a zero, at its file line.
    let gnss = std::fs::read_to_string(d.join("gnss.csv")).unwrap();
    let mut lines: Vec<String> = gnss.lines().map(str::to_owned).collect();
    let mut f: Vec<&str> = lines[40].split(',').collect();
    f[11] = "0";
    lines[40] = f.join(",");
    std::fs::write(d.join("gnss.csv"), lines.join("\n") + "\n").unwrap();
    let out = import(d, "ned.toml");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("gnss.csv:41:") && err.contains("column `sv`: a velocity sigma of 0e0 m/s"),
        "{err}"
    );
}

/// A GNSS velocity is checked against the track of its own fixes at import: the rover's RTK
/// velocity passes as north-east-down; its east-north-up columns read as north-east-down, the
/// same in km/h, and a velocity column that is a position column are refused, naming what
/// would fit. The fixes get the RTK track's own accuracy (2 cm) here, so that the slow rover
/// (150 m in 6 min) moves the check's 10 m in enough stretches; with 1 m it is not checked.
#[test]
fn a_velocity_that_misses_its_track_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    fixture(d);
    let (_, g) = super::rover();
    let mut s =
        String::from("week,sow,lat,lon,h,vn,ve,vd,e,n,u,vn_kmh,ve_kmh,vd_kmh,vn_kn,ve_kn,vd_kn\n");
    for &i in
        g.t.iter()
            .enumerate()
            .step_by(20)
            .map(|(i, _)| i)
            .collect::<Vec<_>>()
            .iter()
    {
        let [lat, lon, h] = g.llh[i];
        let [vn, ve, vd] = g.vel.as_ref().unwrap()[i];
        writeln!(
            s,
            "{WEEK},{:.6},{lat:.14},{lon:.14},{h:.4},{vn:.6},{ve:.6},{vd:.6},{ve:.6},{vn:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
            T0 + g.t[i],
            -vd,
            3.6 * vn,
            3.6 * ve,
            3.6 * vd,
            vn / 0.514_444,
            ve / 0.514_444,
            vd / 0.514_444
        )
        .unwrap();
    }
    std::fs::write(d.join("gnss.csv"), s).unwrap();
    let base = MAPPING
        .replace("sigma_horizontal_m = 1.0", "sigma_horizontal_m = 0.02")
        .replace("sigma_vertical_m = 1.0", "sigma_vertical_m = 0.02");
    let mapping = |cols: &str| {
        base.clone()
            + &format!(
                "velocity_columns = {cols}\nvelocity_frame = \"ned\"\nvelocity_sigma_mps = 0.05\n"
            )
    };
    std::fs::write(d.join("ned.toml"), mapping(r#"["vn", "ve", "vd"]"#)).unwrap();
    let out = import(d, "ned.toml");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let line = err
        .lines()
        .find(|l| l.contains("the GNSS velocity against the track"))
        .unwrap_or_else(|| panic!("not checked: {err}"));
    println!("{line}");
    let miss: f64 = line
        .split("median miss ")
        .nth(1)
        .and_then(|x| x.split(' ').next())
        .unwrap()
        .parse()
        .unwrap();
    assert!(miss < 20.0, "{line}");
    for (cols, what) in [
        (r#"["e", "n", "u"]"#, "it misses by"),
        (
            r#"["vn_kmh", "ve_kmh", "vd_kmh"]"#,
            "km/h where m/s belong?",
        ),
        // Knots miss by 0.49 only, below the half: refused by the length ratio (1.94).
        (r#"["vn_kn", "ve_kn", "vd_kn"]"#, "knots where m/s belong?"),
    ] {
        std::fs::write(d.join("m.toml"), mapping(cols)).unwrap();
        let out = import(d, "m.toml");
        let err = String::from_utf8_lossy(&out.stderr);
        println!("{cols}: {err}");
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("gnss.csv: the GNSS velocity (`gnss.velocity_columns` read with `gnss.velocity_frame = \"ned\"`")
                && err.contains("disagrees with the track of its own fixes")
                && err.contains("refused")
                && err.contains(what),
            "{err}"
        );
    }
    // Imported all the same when asked (for fixes much noisier than their sigma), warned of.
    std::fs::write(d.join("m.toml"), mapping(r#"["e", "n", "u"]"#)).unwrap();
    let dd = d.to_str().unwrap();
    let out = aidnav(&super::with_model(
        &[
            "import",
            "csv",
            "--mapping",
            &format!("{dd}/m.toml"),
            "-o",
            dd,
            "--no-velocity-check",
        ],
        &[],
    ));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("disagrees with the track")
            && err.contains("imported as --no-velocity-check asks"),
        "{err}"
    );
    std::fs::write(d.join("m.toml"), mapping(r#"["vn", "lat", "vd"]"#)).unwrap();
    let err = String::from_utf8_lossy(&import(d, "m.toml").stderr).into_owned();
    assert!(
        err.contains("m.toml:23: `gnss.velocity_columns`: column `lat` is also `gnss.lat_column`"),
        "{err}"
    );
}
