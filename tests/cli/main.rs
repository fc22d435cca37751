//! End-to-end tests of the `aidnav` binary: one binary, a module per command (a file each);
//! the helpers they share are here.

mod csv_mapping;
mod estimate;
mod export;
mod hostile;
mod kf_gins;
mod montecarlo;
mod position;
mod preproc;
mod report;
mod rover;
mod simulate;
mod strapdown_check;

use std::process::{Command, Output};

fn aidnav<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aidnav"))
        .args(args)
        .output()
        .expect("run aidnav")
}

/// Run `aidnav`, which must end with exit code `code` (else the test fails with its stderr).
fn aidnav_exits<S: AsRef<str> + AsRef<std::ffi::OsStr>>(args: &[S], code: i32) -> Output {
    let out = aidnav(args);
    let line: Vec<&str> = args.iter().map(|a| AsRef::<str>::as_ref(a)).collect();
    assert_eq!(
        out.status.code(),
        Some(code),
        "aidnav {}: {}",
        line.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Run `aidnav`, which must fail with exit code 2 (a refused input); its stderr.
fn aidnav_err<S: AsRef<str> + AsRef<std::ffi::OsStr>>(args: &[S]) -> String {
    String::from_utf8(aidnav_exits(args, 2).stderr).expect("stderr is UTF-8")
}

/// Run `aidnav`, which must succeed; its stdout.
fn aidnav_ok<S: AsRef<str> + AsRef<std::ffi::OsStr>>(args: &[S]) -> String {
    String::from_utf8(aidnav_exits(args, 0).stdout).expect("stdout is UTF-8")
}

/// Every one of `parts` is in `text` (else the test fails naming the missing one).
fn assert_contains(text: &str, parts: &[&str]) {
    for p in parts {
        assert!(text.contains(p), "{p:?} missing from\n{text}");
    }
}

/// The IMU model given to the KF-GINS and CSV importers in the tests.
const MODEL_FLAGS: [&str; 12] = [
    "--gyro-arw-deg-per-sqrt-h",
    "0.8",
    "--accel-vrw-mps-per-sqrt-h",
    "0.05",
    "--gyro-gm-sigma-deg-per-h",
    "1000",
    "--gyro-gm-tau-s",
    "1000",
    "--accel-gm-sigma-mg",
    "2",
    "--accel-gm-tau-s",
    "1000",
];

/// `args`, then `extra`, then the tests' IMU model flags (an import's command line).
fn with_model(args: &[&str], extra: &[&str]) -> Vec<String> {
    args.iter()
        .chain(extra)
        .chain(&MODEL_FLAGS)
        .map(|s| s.to_string())
        .collect()
}

/// The NaveGo rover set copied into the repo.
const ROVER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/navego-canada");

/// The rover's IMU file `name` (in the NaveGo set), read as the importer reads it.
fn rover_imu(name: &str) -> aidnav_core::import::navego::NavegoImu {
    let p = format!("{ROVER}/{name}");
    let mat = aidnav_core::import::mat::read_mat(std::fs::File::open(&p).unwrap()).unwrap();
    aidnav_core::import::navego::read_imu(&mat, &p).unwrap()
}

/// The rover's GNSS file `name`, read as the importer reads it.
fn rover_gnss(name: &str) -> aidnav_core::import::navego::NavegoGnss {
    let p = format!("{ROVER}/{name}");
    let mat = aidnav_core::import::mat::read_mat(std::fs::File::open(&p).unwrap()).unwrap();
    aidnav_core::import::navego::read_gnss(&mat, &p).unwrap()
}

/// The rover's IMU and its RTK reference track, read from the MAT files.
fn rover() -> (
    aidnav_core::import::navego::NavegoImu,
    aidnav_core::import::navego::NavegoGnss,
) {
    (
        rover_imu("imu_planetary.mat"),
        rover_gnss("gnss_planetary_r.mat"),
    )
}

/// From an `estimate` summary: the GNSS fixes used, and those refused as before the start (the
/// only refusal allowed).
fn fixes_used(summary: &str) -> (usize, usize) {
    let line = summary
        .lines()
        .find(|l| l.starts_with("gnss "))
        .unwrap_or_else(|| panic!("no gnss line in {summary}"));
    let f: Vec<&str> = line.split_whitespace().collect();
    let used: usize = f[2].parse().unwrap();
    let refused: usize = f[3].parse().unwrap();
    let before = line
        .split("before the start: ")
        .nth(1)
        .map_or(0, |x| x.trim().parse().unwrap());
    assert_eq!(
        refused, before,
        "refusals other than before the start: {line}"
    );
    (used, before)
}

/// The first IMU record of a dataset.
fn first_imu(path: &std::path::Path) -> aidnav_core::dataset::records::ImuSample {
    let reader =
        aidnav_core::dataset::DatasetReader::new(std::fs::File::open(path).unwrap()).unwrap();
    reader
        .filter_map(|r| match r.unwrap() {
            aidnav_core::dataset::records::Record::Imu(s) => Some(s),
            _ => None,
        })
        .next()
        .unwrap()
}
