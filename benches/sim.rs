//! Simulation throughput: 60 s of the AUV survey (100 Hz IMU, USBL, 5 Hz DVL, depth,
//! compass, truth at 100 Hz). Run: `cargo bench --bench sim`. Simulated seconds per wall
//! second = 60 s / median.

use std::io::Cursor;

use aidnav_core::dataset::DatasetWriter;
use aidnav_core::sim::builtin;
use aidnav_core::sim::run::simulate;
use divan::Bencher;

fn main() {
    divan::main();
}

fn scenario() -> aidnav_core::sim::scenario::Scenario {
    let mut s = builtin::load("auv-survey").unwrap().unwrap();
    s.trajectory.duration = 60.0;
    s
}

/// Trajectory, IMU and sensor simulation only (records counted, not stored).
#[divan::bench(sample_count = 20)]
fn auv_60s_records(bencher: Bencher) {
    let s = scenario();
    bencher.bench(|| {
        let mut n = 0u64;
        simulate::<std::io::Error>(
            &s,
            |_| {
                n += 1;
                Ok(())
            },
            |_| {},
        )
        .unwrap();
        n
    });
}

/// The same, written as an MCAP dataset in memory (zstd chunks).
#[divan::bench(sample_count = 20)]
fn auv_60s_to_mcap(bencher: Bencher) {
    let s = scenario();
    let header = s.dataset_header(None);
    bencher.bench(|| {
        let mut w = DatasetWriter::new(Cursor::new(Vec::with_capacity(4 << 20)), &header).unwrap();
        simulate(&s, |r| w.write(&r), |_| {}).unwrap();
        w.finish().unwrap().into_inner().len()
    });
}
