//! The dataset format: MCAP, one channel per stream (`/imu`, `/truth`, `/sensor/<name>`), CDR
//! messages with `ros2msg` schemas, and a first message on `/dataset` (a TOML header naming the
//! sensors, their kinds, lever arms and transponders, the IMU rate, and optionally the scenario
//! text). Written chunked and zstd-compressed; read as a stream (the file is never loaded
//! whole); a file cut off by a crash reads up to its last complete chunk, and the cut is
//! reported as [`DatasetError::Truncated`] after the last good record.

pub mod cdr;
pub mod csv;
pub mod records;
pub mod walk;

use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Seek, Write};

use mcap::records::MessageHeader;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use records::{Measurement, Record, SensorInfo, SensorKind};

mod header;
mod reader;
mod writer;

pub use header::DatasetHeader;
pub use reader::DatasetReader;
pub use writer::DatasetWriter;

/// Version of the dataset layout written by this crate.
pub const DATASET_VERSION: u32 = 1;
/// Topic of the header message.
pub const HEADER_TOPIC: &str = "/dataset";
/// Topic of the IMU stream.
pub const IMU_TOPIC: &str = "/imu";
/// Topic of the truth stream.
pub const TRUTH_TOPIC: &str = "/truth";
/// Prefix of the sensor topics.
pub const SENSOR_TOPIC_PREFIX: &str = "/sensor/";

/// Errors reading or writing a dataset. Each names the part of the file it concerns, and no
/// variant repeats its cause's text (the cause is in the message, not also a `source`).
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// I/O.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The MCAP writer.
    #[error(transparent)]
    Mcap(#[from] mcap::McapError),
    /// A part of the file is damaged (see [`walk`]): nothing of it is used.
    #[error("damaged file: byte {at} ({part}): {what}")]
    Corrupt {
        /// Byte offset of the damaged part.
        at: u64,
        /// Which part (record kind, chunk number).
        part: String,
        /// What is wrong.
        what: String,
    },
    /// A message did not decode.
    #[error("message {sequence} on {topic}: {cause}")]
    Cdr {
        /// Topic (and where its message is).
        topic: String,
        /// Sequence number in the channel.
        sequence: u32,
        /// Cause.
        cause: cdr::CdrError,
    },
    /// The header is missing or invalid.
    #[error("dataset header: {0}")]
    Header(String),
    /// The file ends before its end: everything before was read.
    #[error(
        "the file is cut off after {records} complete records (last t = {last_t_s} s): {cause}"
    )]
    Truncated {
        /// Records read before the cut.
        records: u64,
        /// Time of the last good record [s].
        last_t_s: f64,
        /// Where the file ends.
        cause: String,
    },
    /// A message on a topic this reader does not know.
    #[error("unknown topic {0}")]
    UnknownTopic(String),
}

/// A text from a file shortened for an error message (at most 80 characters, control
/// characters shown escaped), so that a damaged or hostile field is never echoed whole.
pub fn clip(s: &str) -> std::borrow::Cow<'_, str> {
    crate::policy::clip(s)
}

fn t_ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

/// Prefix of topics that carry the real-time service's own messages in an archive (raw
/// `#[repr(C)]` bytes, schema named by the message's type name); dataset readers skip them.
pub const LIVE_TOPIC_PREFIX: &str = "/live/";
