//! A bounded, checked walk over the records of an MCAP file (the format's specification:
//! magic, then `opcode u8 | length u64 | body` records; chunks hold compressed schema, channel
//! and message records; a data-end record with the data section's CRC; a summary; a footer;
//! the magic again).
//!
//! Why our own walk rather than the mcap crate's streaming reader: every length read from
//! the file is checked against [`MAX_RECORD_BYTES`] and against the bytes that contain it
//! before anything is allocated (a flipped bit in a length must not make the reader reserve
//! 70 TB), every chunk is decompressed whole and its CRC checked before any of its messages
//! is returned (a damaged chunk never yields different numbers), and every error and warning
//! names the byte offset and the record it concerns.
//!
//! What is an error and what a warning: damage to anything the records are decoded from (a
//! chunk's header fields that decoding uses, its compressed bytes, its CRC, a record's length)
//! is an error, because the reader cannot tell what the records were. Damage to what is only
//! an index or a copy (a chunk's time range, a message index, the data section's CRC when
//! every chunk's own CRC matched, the summary, the footer, the end magic) is a warning: the
//! records read are intact, and the warning says which part is damaged. A file that ends in
//! the data section is [`WalkError::Truncated`], after every complete chunk was returned.

use std::collections::{HashMap, VecDeque};
use std::io::Read;

mod body;
mod chunk;
mod summary;

use body::*;

/// Longest record (and longest decompressed chunk) the reader accepts [bytes]. aidnav writes
/// chunks of 256 KiB (16 KiB in the live archive); a length above this is taken as damage.
pub const MAX_RECORD_BYTES: u64 = 64 << 20;

/// The MCAP magic at the start and the end of a file.
pub const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0a;
    pub const STATISTICS: u8 = 0x0b;
    pub const METADATA: u8 = 0x0c;
    pub const METADATA_INDEX: u8 = 0x0d;
    pub const SUMMARY_OFFSET: u8 = 0x0e;
    pub const DATA_END: u8 = 0x0f;
}

fn record_name(opcode: u8) -> &'static str {
    match opcode {
        0x01 => "header record",
        0x02 => "footer record",
        0x03 => "schema record",
        0x04 => "channel record",
        0x05 => "message record",
        0x06 => "chunk record",
        0x07 => "message index record",
        0x08 => "chunk index record",
        0x09 => "attachment record",
        0x0a => "attachment index record",
        0x0b => "statistics record",
        0x0c => "metadata record",
        0x0d => "metadata index record",
        0x0e => "summary offset record",
        0x0f => "data end record",
        _ => "record of unknown type",
    }
}

/// What the walk could not read.
#[derive(Debug, thiserror::Error)]
pub enum WalkError {
    /// I/O.
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    /// The file ends inside the data section.
    #[error("byte {at}: the file ends inside the {part}")]
    Truncated {
        /// Byte offset of the part that is cut.
        at: u64,
        /// Which part.
        part: String,
    },
    /// A part of the file is damaged.
    #[error("byte {at} ({part}): {what}")]
    Corrupt {
        /// Byte offset of the damaged part.
        at: u64,
        /// Which part (record kind, chunk number).
        part: String,
        /// What is wrong.
        what: String,
    },
}

fn corrupt(at: u64, part: impl Into<String>, what: impl Into<String>) -> WalkError {
    WalkError::Corrupt {
        at,
        part: part.into(),
        what: what.into(),
    }
}

/// A schema, channel or message record.
#[derive(Clone, Debug, PartialEq)]
pub enum Item {
    /// A schema.
    Schema {
        /// Schema id.
        id: u16,
        /// Schema name.
        name: String,
    },
    /// A channel.
    Channel {
        /// Channel id.
        id: u16,
        /// Its schema (0: none).
        schema_id: u16,
        /// Topic.
        topic: String,
        /// Message encoding.
        encoding: String,
    },
    /// A message.
    Message {
        /// Channel id.
        channel_id: u16,
        /// Sequence number.
        sequence: u32,
        /// Log time [ns].
        log_time: u64,
        /// The message bytes.
        data: Vec<u8>,
        /// Where it is: the chunk number and the chunk's offset in the file, for errors.
        at: (u32, u64),
    },
}

#[derive(Clone, Copy, PartialEq)]
enum Section {
    Start,
    Data,
    Summary,
    Done,
}

/// The messages of a chunk per channel: (log time, offset in the chunk).
type ChunkIndex = HashMap<u16, Vec<(u64, u64)>>;

/// The record walk over a byte stream.
pub struct Walker<R: Read> {
    src: R,
    /// Bytes read so far (the offset of the next byte).
    pos: u64,
    /// CRC of the data section so far (from the magic up to the data end record).
    data_crc: crc32fast::Hasher,
    /// CRC of the summary section so far (from the data end record's end).
    summary_crc: crc32fast::Hasher,
    summary_start: u64,
    section: Section,
    pending: VecDeque<Item>,
    chunks: u32,
    /// The messages of the last chunk, per channel: (log time, offset in the chunk), to check
    /// the message index records that follow it.
    last_chunk: Option<(u32, u64, ChunkIndex)>,
    /// Messages read from chunks.
    messages: u64,
    /// The summary's statistics record: its offset, message and chunk counts.
    statistics: Option<(u64, u64, u32)>,
    warnings: Vec<String>,
}

impl<R: Read> std::fmt::Debug for Walker<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Walker")
            .field("pos", &self.pos)
            .field("chunks", &self.chunks)
            .finish()
    }
}

enum Got {
    All(Vec<u8>),
    /// The stream ended after this many of the wanted bytes.
    Short(usize),
}

impl<R: Read> Walker<R> {
    /// Start a walk at the beginning of a file.
    pub fn new(src: R) -> Self {
        Self {
            src,
            pos: 0,
            data_crc: crc32fast::Hasher::new(),
            summary_crc: crc32fast::Hasher::new(),
            summary_start: 0,
            section: Section::Start,
            pending: VecDeque::new(),
            chunks: 0,
            last_chunk: None,
            messages: 0,
            statistics: None,
            warnings: Vec::new(),
        }
    }

    /// What was found damaged without stopping the walk (each names the part).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    fn warn(&mut self, at: u64, part: &str, what: impl Into<String>) {
        self.warnings
            .push(format!("byte {at} ({part}): {}", what.into()));
    }

    /// Read `n` bytes (bounded by the caller), growing the buffer only as bytes arrive.
    fn read(&mut self, n: u64) -> Result<Got, WalkError> {
        let mut buf = Vec::new();
        (&mut self.src).take(n).read_to_end(&mut buf)?;
        match self.section {
            Section::Start | Section::Data => self.data_crc.update(&buf),
            Section::Summary => self.summary_crc.update(&buf),
            Section::Done => {}
        }
        self.pos += buf.len() as u64;
        if (buf.len() as u64) < n {
            return Ok(Got::Short(buf.len()));
        }
        Ok(Got::All(buf))
    }

    /// The next schema, channel or message, `None` at the end of the data section's records
    /// (the summary and footer are then checked).
    pub fn next_item(&mut self) -> Result<Option<Item>, WalkError> {
        loop {
            if let Some(item) = self.pending.pop_front() {
                return Ok(Some(item));
            }
            match self.section {
                Section::Done => return Ok(None),
                Section::Start => self.start()?,
                Section::Data => self.data_record()?,
                Section::Summary => self.summary()?,
            }
        }
    }

    fn start(&mut self) -> Result<(), WalkError> {
        match self.read(8)? {
            Got::All(m) if m == MAGIC => {}
            Got::All(_) => {
                return Err(corrupt(
                    0,
                    "magic",
                    "not an MCAP file (the first 8 bytes are not the MCAP magic)",
                ));
            }
            Got::Short(n) => {
                return Err(corrupt(
                    0,
                    "magic",
                    format!("not an MCAP file ({n} bytes, shorter than the magic)"),
                ));
            }
        }
        self.section = Section::Data;
        Ok(())
    }

    /// Opcode and length of the next record; `None` at a clean end of the stream.
    fn record_head(&mut self, part: &str) -> Result<Option<(u8, u64, u64)>, WalkError> {
        let at = self.pos;
        match self.read(9)? {
            Got::All(b) => {
                let len = u64::from_le_bytes(b[1..9].try_into().expect("8"));
                Ok(Some((b[0], len, at)))
            }
            Got::Short(0) => Ok(None),
            Got::Short(_) => Err(WalkError::Truncated {
                at,
                part: part.to_owned(),
            }),
        }
    }

    fn body(&mut self, opcode: u8, len: u64, at: u64) -> Result<Vec<u8>, WalkError> {
        let part = record_name(opcode);
        if len == u64::MAX {
            // The mcap writer's placeholder, backfilled when a chunk is closed: the writer
            // was killed while this record was open, so the file ends here.
            return Err(WalkError::Truncated {
                at,
                part: format!("{part} left open by its writer (its length never written)"),
            });
        }
        if len > MAX_RECORD_BYTES {
            return Err(corrupt(
                at,
                part,
                format!(
                    "claims {len} bytes, more than the {MAX_RECORD_BYTES}-byte limit (a damaged length)"
                ),
            ));
        }
        match self.read(len)? {
            Got::All(b) => Ok(b),
            Got::Short(_) => Err(WalkError::Truncated {
                at,
                part: part.to_owned(),
            }),
        }
    }

    fn data_record(&mut self) -> Result<(), WalkError> {
        // The data section's CRC covers every byte before the data end record: take it before
        // reading that record's opcode.
        let crc_before = self.data_crc.clone().finalize();
        let Some((opcode, len, at)) = self.record_head("data section")? else {
            return Err(WalkError::Truncated {
                at: self.pos,
                part: "data section (no data end record)".into(),
            });
        };
        if opcode != op::MESSAGE_INDEX {
            self.last_chunk = None;
        }
        match opcode {
            op::CHUNK => {
                let body = self.body(opcode, len, at)?;
                self.chunk(&body, at)
            }
            op::SCHEMA | op::CHANNEL => {
                let body = self.body(opcode, len, at)?;
                let item = parse_item(opcode, &body, at + 9, record_name(opcode), (0, at))?;
                if let Some(item) = item {
                    self.pending.push_back(item);
                }
                Ok(())
            }
            op::MESSAGE => Err(corrupt(
                at,
                "message record",
                "a message outside any chunk (aidnav writes every message in a chunk: a damaged opcode?)",
            )),
            op::MESSAGE_INDEX => {
                let body = self.body(opcode, len, at)?;
                self.message_index(&body, at)
            }
            op::DATA_END => {
                let body = self.body(opcode, len, at)?;
                if body.len() < 4 {
                    return Err(corrupt(at, "data end record", "shorter than its CRC"));
                }
                let saved = u32::from_le_bytes(body[..4].try_into().expect("4"));
                if saved != 0 && saved != crc_before {
                    self.warn(
                        at,
                        "data section",
                        format!(
                            "CRC mismatch (stored {saved:#010x}, computed {crc_before:#010x}): a byte outside the chunks' contents is damaged (a chunk's header, a message index or the file header); every chunk's own CRC matched, so the records read are intact"
                        ),
                    );
                }
                self.section = Section::Summary;
                self.summary_start = self.pos;
                Ok(())
            }
            op::HEADER if at == 8 => {
                let body = self.body(opcode, len, at)?;
                let mut b = Body {
                    b: &body,
                    i: 0,
                    base: at + 9,
                    part: "header record",
                };
                let profile = b.string("profile");
                let library = profile.is_ok().then(|| b.string("library"));
                let end = b.end("header");
                match (profile, library, end) {
                    (Ok(_), Some(Ok(_)), Ok(())) => {}
                    _ => self.warn(
                        at,
                        "header record",
                        "its profile or library string is damaged (not used)",
                    ),
                }
                Ok(())
            }
            op::ATTACHMENT | op::METADATA => {
                // Records a data section may hold that a dataset does not use: skipped, bounded.
                let _ = self.body(opcode, len, at)?;
                if at == 8 {
                    self.warn(
                        at,
                        "header record",
                        format!(
                            "the first record has opcode {opcode:#04x}, not the MCAP header's 0x01 (skipped)"
                        ),
                    );
                }
                Ok(())
            }
            _ => Err(corrupt(
                at,
                record_name(opcode),
                format!(
                    "opcode {opcode:#04x} has no place in the data section (a damaged opcode or a lost record boundary)"
                ),
            )),
        }
    }
}
