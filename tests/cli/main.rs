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

/// Write a MAT v5 file (uncompressed) holding one 1x1 struct `var` whose fields are real
/// double arrays `(name, [rows, cols], column-major values)`: NaveGo's layout, for files a
/// test derives from the rover's (a field left out, say).
fn write_mat_struct(path: &std::path::Path, var: &str, fields: &[(&str, [i32; 2], Vec<f64>)]) {
    fn elem(ty: u32, data: &[u8]) -> Vec<u8> {
        let mut v = ty.to_le_bytes().to_vec();
        v.extend((data.len() as u32).to_le_bytes());
        v.extend(data);
        v.resize(v.len().div_ceil(8) * 8, 0);
        v
    }
    fn matrix(name: &str, class: u32, dims: [i32; 2], body: &[u8]) -> Vec<u8> {
        let mut inner = elem(6, &[class.to_le_bytes(), 0u32.to_le_bytes()].concat());
        inner.extend(elem(
            5,
            &dims
                .iter()
                .flat_map(|d| d.to_le_bytes())
                .collect::<Vec<_>>(),
        ));
        inner.extend(elem(1, name.as_bytes()));
        inner.extend(body);
        elem(14, &inner)
    }
    const NAME_LEN: usize = 32;
    let mut body = Vec::new();
    body.extend(5u16.to_le_bytes());
    body.extend(4u16.to_le_bytes());
    body.extend((NAME_LEN as u32).to_le_bytes());
    let names: Vec<u8> = fields
        .iter()
        .flat_map(|(n, _, _)| {
            let mut b = n.as_bytes().to_vec();
            b.resize(NAME_LEN, 0);
            b
        })
        .collect();
    body.extend(elem(1, &names));
    for (_, dims, values) in fields {
        assert_eq!(values.len(), (dims[0] * dims[1]) as usize);
        let data: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
        body.extend(matrix("", 6, *dims, &elem(9, &data)));
    }
    let mut file = b"MATLAB 5.0 MAT-file, written by an aidnav test".to_vec();
    file.resize(116, b' ');
    file.extend([0u8; 8]);
    file.extend(0x0100u16.to_le_bytes());
    file.extend(b"IM");
    file.extend(matrix(var, 2, [1, 1], &body));
    std::fs::write(path, file).unwrap();
}
