//! Damaged and crafted datasets (issue 14): a flip of each field of each MCAP record type, 200
//! seeded random single-bit flips, and property tests (random bytes, truncations, bit flips,
//! crafted lengths) each give an error or a warning naming the damaged part, or records
//! identical to the clean read: never a panic, an abort, or different numbers in silence.
//!
//! The field offsets come from a plain walk of the file written here, independent of the
//! reader's (`layout`).

use std::io::Cursor;

use aidnav_core::dataset::records::Record;
use aidnav_core::dataset::{DatasetHeader, DatasetReader, DatasetWriter};
use aidnav_core::sim::builtin;
use aidnav_core::sim::run::simulate;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};

/// A small dataset with several chunks: the AUV survey for `seconds`, 16 KiB chunks.
fn dataset(seconds: f64) -> Vec<u8> {
    let mut s = builtin::load("auv-survey").unwrap().unwrap();
    s.trajectory.duration = seconds;
    let text = builtin::scenario("auv-survey").unwrap().1;
    let header = s.dataset_header(Some(text));
    let mut w =
        DatasetWriter::with_chunk_size(Cursor::new(Vec::new()), &header, 16 * 1024).unwrap();
    simulate::<aidnav_core::dataset::DatasetError>(&s, |r| w.write(&r), |_| {}).unwrap();
    w.finish().unwrap().into_inner()
}

/// What a read gave: the header and records, the warnings, and the error that ended it.
#[derive(Debug)]
struct Read {
    header: Option<DatasetHeader>,
    records: Vec<Record>,
    warnings: Vec<String>,
    error: Option<String>,
}

fn read(bytes: &[u8]) -> Read {
    let mut reader = match DatasetReader::new(Cursor::new(bytes)) {
        Ok(r) => r,
        Err(e) => {
            return Read {
                header: None,
                records: Vec::new(),
                warnings: Vec::new(),
                error: Some(e.to_string()),
            };
        }
    };
    let header = Some(reader.header().clone());
    let mut records = Vec::new();
    let mut error = None;
    for r in reader.by_ref() {
        match r {
            Ok(r) => records.push(r),
            Err(e) => error = Some(e.to_string()),
        }
    }
    Read {
        header,
        records,
        warnings: reader.warnings().to_vec(),
        error,
    }
}

/// The outcome of a damaged read, judged against the clean one.
#[derive(Debug, PartialEq)]
enum Outcome {
    /// An error (the read stopped).
    Error(String),
    /// Records identical to the clean read, with warnings (possibly none).
    Identical(Vec<String>),
}

/// Judge a damaged read: an error, or identical records. Panics (failing the test) on the
/// one outcome the issue forbids: different records (or a different header) without an
/// error. Records before an error are allowed (a file cut off is read up to the cut), but
/// they must be a prefix of the clean records.
fn judge(clean: &Read, bytes: &[u8]) -> Outcome {
    let got = read(bytes);
    let n = got.records.len();
    if let Some(e) = got.error {
        assert!(
            n <= clean.records.len() && got.records[..] == clean.records[..n],
            "records before the error ({e}) differ from the clean ones"
        );
        return Outcome::Error(e);
    }
    assert!(
        got.header == clean.header && got.records == clean.records,
        "different records without an error (warnings: {:?})",
        got.warnings
    );
    Outcome::Identical(got.warnings)
}

/// One field of the file: its byte range, the record type and the field's name.
#[derive(Clone, Debug)]
struct Field {
    start: usize,
    len: usize,
    record: &'static str,
    name: &'static str,
}

fn u64_at(b: &[u8], i: usize) -> u64 {
    u64::from_le_bytes(b[i..i + 8].try_into().unwrap())
}
fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes(b[i..i + 4].try_into().unwrap())
}

/// The fields of every top-level record of a clean file (a plain walk of the MCAP layout).
fn layout(b: &[u8]) -> Vec<Field> {
    let mut out = vec![Field {
        start: 0,
        len: 8,
        record: "magic",
        name: "magic",
    }];
    let mut i = 8;
    let f = |start, len, record, name| Field {
        start,
        len,
        record,
        name,
    };
    while i + 9 <= b.len() {
        let op = b[i];
        let len = u64_at(b, i + 1) as usize;
        let body = i + 9;
        let record = match op {
            0x01 => "header",
            0x02 => "footer",
            0x06 => "chunk",
            0x07 => "message index",
            0x0f => "data end",
            _ => "summary",
        };
        out.push(f(i, 1, record, "opcode"));
        out.push(f(i + 1, 8, record, "length"));
        match op {
            0x01 => {
                let pl = u32_at(b, body) as usize;
                out.push(f(body, 4, record, "profile length"));
                out.push(f(body + 4, pl, record, "profile"));
                out.push(f(body + 4 + pl, 4, record, "library length"));
            }
            0x06 => {
                out.push(f(body, 8, record, "message_start_time"));
                out.push(f(body + 8, 8, record, "message_end_time"));
                out.push(f(body + 16, 8, record, "uncompressed_size"));
                out.push(f(body + 24, 4, record, "uncompressed_crc"));
                let cl = u32_at(b, body + 28) as usize;
                out.push(f(body + 28, 4, record, "compression length"));
                out.push(f(body + 32, cl, record, "compression"));
                out.push(f(body + 32 + cl, 8, record, "compressed_size"));
                out.push(f(body + 40 + cl, 16, record, "compressed records"));
            }
            0x07 => {
                out.push(f(body, 2, record, "channel_id"));
                out.push(f(body + 2, 4, record, "records length"));
                if len > 6 {
                    out.push(f(body + 6, 8, record, "log_time"));
                    out.push(f(body + 14, 8, record, "offset"));
                }
            }
            0x0f => out.push(f(body, 4, record, "data_section_crc")),
            0x02 => {
                out.push(f(body, 8, record, "summary_start"));
                out.push(f(body + 8, 8, record, "summary_offset_start"));
                out.push(f(body + 16, 4, record, "summary_crc"));
            }
            _ => out.push(f(body, len.min(8), record, "body")),
        }
        i = body + len;
    }
    out.push(f(i, 8, "end magic", "magic"));
    out
}

fn flip(bytes: &[u8], bit: usize) -> Vec<u8> {
    let mut b = bytes.to_vec();
    b[bit / 8] ^= 1 << (bit % 8);
    b
}

/// Whether a message names a part of the file: a byte offset, or the record it concerns.
fn names_a_part(m: &str) -> bool {
    m.contains("byte ") || m.contains("message ") || m.contains("dataset header")
}

#[test]
fn a_flip_of_each_field_of_each_record_type_is_reported_or_harmless() {
    let bytes = dataset(30.0);
    let clean = read(&bytes);
    assert!(
        clean.error.is_none() && clean.warnings.is_empty(),
        "{clean:?}"
    );
    let fields = layout(&bytes);
    // Every record type is present, and several chunks.
    for r in [
        "header",
        "chunk",
        "message index",
        "data end",
        "summary",
        "footer",
    ] {
        assert!(fields.iter().any(|f| f.record == r), "no {r} record");
    }
    let chunks = fields
        .iter()
        .filter(|f| f.record == "chunk" && f.name == "opcode")
        .count();
    assert!(chunks >= 5, "{chunks} chunks");
    // Each field of the first two chunks and their message indexes, of the last chunk, and
    // of every other record; in each field its lowest and its highest bit.
    let mut seen_chunks = 0;
    let mut counts = std::collections::BTreeMap::<&str, [usize; 3]>::new();
    for fd in &fields {
        if fd.record == "chunk" && fd.name == "opcode" {
            seen_chunks += 1;
        }
        let early_or_last = seen_chunks <= 2 || seen_chunks == chunks;
        if matches!(fd.record, "chunk" | "message index") && !early_or_last {
            continue;
        }
        if fd.len == 0 {
            continue;
        }
        for bit in [fd.start * 8, (fd.start + fd.len) * 8 - 1] {
            let outcome = judge(&clean, &flip(&bytes, bit));
            let c = counts.entry(fd.record).or_default();
            match &outcome {
                Outcome::Error(e) => {
                    c[0] += 1;
                    assert!(names_a_part(e), "{} {}: {e}", fd.record, fd.name);
                    assert!(!e.contains('\n'), "one line: {e}");
                }
                Outcome::Identical(w) if w.is_empty() => c[2] += 1,
                Outcome::Identical(w) => {
                    c[1] += 1;
                    assert!(w.iter().all(|m| names_a_part(m)), "{w:?}");
                }
            }
            // A damaged index or copy is a warning at most, never the loss of the data: the
            // fields the reader does not decode from.
            if matches!(
                (fd.record, fd.name),
                ("chunk", "message_start_time")
                    | ("chunk", "message_end_time")
                    | ("message index", "log_time")
                    | ("message index", "offset")
                    | ("data end", "data_section_crc")
                    | ("footer", "summary_crc")
                    | ("footer", "summary_start")
                    | ("header", "profile")
            ) {
                match &outcome {
                    Outcome::Identical(w) => assert!(
                        !w.is_empty(),
                        "{} {} flipped without a warning",
                        fd.record,
                        fd.name
                    ),
                    Outcome::Error(e) => {
                        panic!("{} {}: an error for an index: {e}", fd.record, fd.name)
                    }
                }
            }
            // A damaged chunk CRC or compressed record is always an error.
            if fd.record == "chunk"
                && matches!(
                    fd.name,
                    "uncompressed_crc" | "compressed records" | "uncompressed_size"
                )
            {
                assert!(
                    matches!(outcome, Outcome::Error(_)),
                    "{} {}: {outcome:?}",
                    fd.record,
                    fd.name
                );
            }
        }
    }
    println!("field flips per record type [error, identical with warning, identical]: {counts:?}");
    let total = |i: usize| counts.values().map(|c| c[i]).sum::<usize>();
    println!(
        "field flips: {} in all, {} errors, {} identical with a warning, {} identical in silence",
        total(0) + total(1) + total(2),
        total(0),
        total(1),
        total(2)
    );
}

#[test]
fn two_hundred_seeded_random_bit_flips_are_reported_or_harmless() {
    let bytes = dataset(30.0);
    let clean = read(&bytes);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(14);
    let (mut errors, mut warned, mut identical) = (0, 0, 0);
    for _ in 0..200 {
        let bit = rng.random_range(0..bytes.len() * 8);
        match judge(&clean, &flip(&bytes, bit)) {
            Outcome::Error(e) => {
                assert!(names_a_part(&e), "bit {bit}: {e}");
                errors += 1;
            }
            Outcome::Identical(w) if w.is_empty() => identical += 1,
            Outcome::Identical(_) => warned += 1,
        }
    }
    println!(
        "200 random flips of a {} byte dataset: {errors} errors, {warned} identical with a warning, {identical} identical",
        bytes.len()
    );
    // Most of a dataset is compressed chunk data, whose flips the chunk CRC catches.
    assert!(errors > 150, "{errors}");
}

/// The small dataset of the property tests (shared: writing it takes longer than a read).
fn small() -> &'static (Vec<u8>, Read, Vec<Field>) {
    static S: std::sync::OnceLock<(Vec<u8>, Read, Vec<Field>)> = std::sync::OnceLock::new();
    S.get_or_init(|| {
        let b = dataset(4.0);
        let r = read(&b);
        let l = layout(&b);
        (b, r, l)
    })
}

// 2000 cases each: counted in the README (`cargo test -p aidnav-core --test it hostile`).
proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096), magic in any::<bool>()) {
        let mut b = bytes;
        if magic {
            // Past the magic check, into the record walk.
            let mut m = aidnav_core::dataset::walk::MAGIC.to_vec();
            m.extend_from_slice(&b);
            b = m;
        }
        let r = read(&b);
        prop_assert!(r.error.is_some() || r.records.is_empty());
    }

    #[test]
    fn truncations_read_a_prefix(cut in 0.0f64..1.0) {
        let (bytes, clean, _) = small();
        let n = (bytes.len() as f64 * cut) as usize;
        let _ = judge(clean, &bytes[..n]);
    }

    #[test]
    fn bit_flips_are_reported_or_harmless(bit in 0usize..1_000_000_000, count in 1usize..4) {
        let (bytes, clean, _) = small();
        let mut b = bytes.clone();
        for k in 0..count {
            let x = (bit + k * 7919) % (b.len() * 8);
            b[x / 8] ^= 1 << (x % 8);
        }
        if let Outcome::Error(e) = judge(clean, &b) {
            prop_assert!(names_a_part(&e), "{}", e);
        }
    }

    #[test]
    fn crafted_lengths_and_sizes_are_refused_without_a_huge_allocation(
        which in any::<proptest::sample::Index>(),
        value in prop_oneof![Just(u64::MAX), Just(70_002_704_996_218u64), Just(1u64 << 40), 0u64..1 << 20, any::<u64>()],
    ) {
        let (bytes, clean, fields) = small();
        let sized: Vec<&Field> = fields
            .iter()
            .filter(|f| f.name.contains("length") || f.name.contains("size") || f.name.contains("start"))
            .collect();
        let f = which.get(&sized);
        let mut b = bytes.clone();
        let v = value.to_le_bytes();
        b[f.start..f.start + f.len].copy_from_slice(&v[..f.len]);
        let _ = judge(clean, &b);
    }
}
