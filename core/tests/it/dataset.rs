//! Dataset round trips: identical values back, and a file cut off by a crash read up to its
//! last complete chunk with a clear error.

use std::io::Cursor;

use aidnav_core::dataset::records::Record;
use aidnav_core::dataset::{DatasetError, DatasetHeader, DatasetReader, DatasetWriter};
use aidnav_core::sim::builtin;
use aidnav_core::sim::run::simulate;

/// A scenario with the two kinds the ready-made ones lack: range and height (after its
/// [`head`](super::common::head)).
const RANGE_AND_HEIGHT: &str = r#"
[imu]
spec = "tactical-mems-imu"
[[sensor]]
name = "baro"
kind = "height"
sigma_m = 0.5
bias_m = 2.0
timing = { rate_hz = 2.0 }
[[sensor]]
name = "transponder"
kind = "range"
sigma_m = 0.3
transponder = { lat_deg = -89.95, lon_deg = 0.0, h_m = 0.0 }
lever_arm_b_m = [1.0, 0.0, 0.5]
timing = { times_s = [1.0, 2.5, 30.0] }
"#;

fn simulated(name: &str, seconds: f64) -> (DatasetHeader, Vec<Record>) {
    let (s, text) = if name == "range-and-height" {
        let at = [-89.9, -179.9, 500.0];
        let head = super::common::head(4, 60.0, at, [0.0, 0.0, 10.0], [30.0, 5.0, 0.0]);
        let text = format!("{head}{RANGE_AND_HEIGHT}");
        (super::common::parse(&text), text)
    } else {
        let mut s = builtin::load(name).unwrap().unwrap();
        s.trajectory.duration = seconds;
        (s, builtin::scenario(name).unwrap().1.to_owned())
    };
    let mut out = Vec::new();
    simulate::<std::io::Error>(
        &s,
        |r| {
            out.push(r);
            Ok(())
        },
        |_| {},
    )
    .unwrap();
    let header = s.dataset_header(Some(&text));
    (header, out)
}

fn write(header: &DatasetHeader, records: &[Record]) -> Vec<u8> {
    let mut w = DatasetWriter::new(Cursor::new(Vec::new()), header).unwrap();
    for r in records {
        w.write(r).unwrap();
    }
    w.finish().unwrap().into_inner()
}

#[test]
fn written_and_read_back_gives_identical_values() {
    // Every measurement kind: the AUV survey has position, DVL, depth and heading; the
    // stationary alignment has ZUPTs; the last scenario range and height (near the South Pole).
    for name in [
        "auv-survey",
        "stationary-alignment",
        "north-pole",
        "range-and-height",
    ] {
        let (header, records) = simulated(name, 60.0);
        let bytes = write(&header, &records);
        let mut reader = DatasetReader::new(Cursor::new(&bytes)).unwrap();
        assert_eq!(reader.header(), &header);
        let back: Vec<Record> = reader.by_ref().map(|r| r.unwrap()).collect();
        assert_eq!(back.len(), records.len(), "{name}");
        // Bit-identical (f64 written as its 8 bytes).
        assert!(back == records, "{name}: records differ");
        let kinds: std::collections::HashSet<_> = records
            .iter()
            .filter_map(|r| match r {
                Record::Measurement(m) => Some(m.value.kind()),
                _ => None,
            })
            .collect();
        assert_eq!(
            kinds.len(),
            header.sensors.len(),
            "{name}: every sensor measured"
        );
        println!("{name}: {} records, {} bytes", records.len(), bytes.len());
    }
}

#[test]
fn a_file_cut_off_reads_up_to_its_last_complete_chunk() {
    let (header, records) = simulated("auv-survey", 600.0);
    let bytes = write(&header, &records);
    for fraction in [0.3, 0.5, 0.77, 0.99] {
        let cut = (bytes.len() as f64 * fraction) as usize;
        let mut reader = DatasetReader::new(Cursor::new(&bytes[..cut])).unwrap();
        let mut good = Vec::new();
        let mut error = None;
        for r in reader.by_ref() {
            match r {
                Ok(r) => good.push(r),
                Err(e) => error = Some(e),
            }
        }
        // What was read is exactly a prefix of what was written, and it is not empty.
        assert!(
            !good.is_empty() && good.len() < records.len(),
            "cut at {fraction}: {} records",
            good.len()
        );
        assert!(good[..] == records[..good.len()]);
        match error {
            Some(DatasetError::Truncated {
                records: n,
                last_t_s,
                ..
            }) => {
                assert_eq!(n as usize, good.len());
                assert_eq!(last_t_s, good.last().unwrap().t());
                println!(
                    "cut at {:.0} %: {} of {} records read up to t = {last_t_s} s",
                    fraction * 100.0,
                    n,
                    records.len()
                );
            }
            other => panic!("cut at {fraction}: expected Truncated, got {other:?}"),
        }
    }
}

#[test]
fn other_mcap_tools_see_schemas_and_topics() {
    // Read with the mcap crate's own whole-file reader, as a foreign tool would.
    let (header, records) = simulated("auv-survey", 10.0);
    let bytes = write(&header, &records);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut topics: Vec<(String, String, String)> = summary
        .channels
        .values()
        .map(|c| {
            (
                c.topic.clone(),
                c.message_encoding.clone(),
                c.schema.as_ref().unwrap().encoding.clone(),
            )
        })
        .collect();
    topics.sort();
    let names: Vec<&str> = topics.iter().map(|t| t.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "/dataset",
            "/imu",
            "/sensor/compass",
            "/sensor/depth",
            "/sensor/dvl",
            "/sensor/usbl",
            "/truth"
        ]
    );
    assert!(topics.iter().all(|t| t.1 == "cdr" && t.2 == "ros2msg"));
    let n = mcap::MessageStream::new(&bytes).unwrap().count();
    assert_eq!(n, records.len() + 1);
}
