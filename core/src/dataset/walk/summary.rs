//! The summary section, footer and end magic: copies and indexes, checked against what the
//! walk read, damage to them a warning.

use super::*;

impl<R: Read> Walker<R> {
    pub(super) fn summary(&mut self) -> Result<(), WalkError> {
        let at = self.pos;
        // After the data section every record read is whole; damage here is a warning.
        let head = match self.record_head("summary") {
            Ok(Some(h)) => h,
            Ok(None) | Err(WalkError::Truncated { .. }) => {
                self.warn(
                    at,
                    "summary or footer",
                    "the file ends before its footer (cut off after the data, or the footer is damaged); every record was read",
                );
                self.section = Section::Done;
                return Ok(());
            }
            Err(e) => return Err(e),
        };
        let (opcode, len, at) = head;
        // The summary CRC covers the summary records and the footer up to its CRC field.
        let mut crc = self.summary_crc.clone();
        let body = match self.body(opcode, len, at) {
            Ok(b) => b,
            Err(WalkError::Io(e)) => return Err(WalkError::Io(e)),
            Err(_) => {
                self.warn(
                    at,
                    record_name(opcode),
                    format!("a damaged length ({len} bytes) in the summary or footer; every record was read"),
                );
                self.section = Section::Done;
                return Ok(());
            }
        };
        match opcode {
            op::FOOTER => {}
            op::STATISTICS => {
                if body.len() >= 26 {
                    let messages = u64::from_le_bytes(body[..8].try_into().expect("8"));
                    let chunks = u32::from_le_bytes(body[22..26].try_into().expect("4"));
                    self.statistics = Some((at, messages, chunks));
                }
                return Ok(());
            }
            op::SCHEMA
            | op::CHANNEL
            | op::CHUNK_INDEX
            | op::ATTACHMENT_INDEX
            | op::METADATA_INDEX
            | op::SUMMARY_OFFSET => return Ok(()),
            op::CHUNK | op::MESSAGE_INDEX | op::MESSAGE | op::DATA_END => {
                // Data after the data end record: that record (or this opcode) is damaged,
                // and the records after it would be lost.
                return Err(corrupt(
                    at,
                    record_name(opcode),
                    "a data record after the data end record (the data end record or this opcode is damaged)",
                ));
            }
            _ => {
                self.warn(
                    at,
                    "summary section",
                    format!(
                        "opcode {opcode:#04x} has no place in the summary: the summary is damaged (not used; every record was read)"
                    ),
                );
                self.section = Section::Done;
                return Ok(());
            }
        }
        self.section = Section::Done;
        if body.len() != 20 {
            self.warn(at, "footer record", format!("{} bytes, not 20", body.len()));
            return Ok(());
        }
        let summary_start = u64::from_le_bytes(body[..8].try_into().expect("8"));
        let saved = u32::from_le_bytes(body[16..20].try_into().expect("4"));
        crc.update(&body[..16]);
        let computed = crc.finalize();
        if saved != 0 && saved != computed {
            self.warn(
                at,
                "summary section or footer",
                format!(
                    "CRC mismatch (stored {saved:#010x}, computed {computed:#010x}): the summary is damaged (not used: the data section was read in full)"
                ),
            );
        } else if let Some((sat, messages, chunks)) = self.statistics
            && (messages != self.messages || chunks != self.chunks)
        {
            // The summary is intact (its CRC matched) and counts other records than were
            // read: records of the data section were lost (e.g. a chunk skipped).
            return Err(corrupt(
                sat,
                "statistics record",
                format!(
                    "the summary counts {messages} messages in {chunks} chunks; the data section held {} in {}: records were lost",
                    self.messages, self.chunks
                ),
            ));
        } else if summary_start != 0 && summary_start != self.summary_start {
            self.warn(
                at,
                "footer record",
                format!(
                    "summary_start {summary_start} is not where the summary starts ({})",
                    self.summary_start
                ),
            );
        }
        let end = self.pos;
        match self.read(8)? {
            Got::All(m) if m == MAGIC => {
                let mut extra = [0u8; 1];
                if self.src.read(&mut extra)? > 0 {
                    self.warn(self.pos, "end of file", "bytes after the end magic");
                }
            }
            _ => self.warn(end, "end magic", "missing or damaged"),
        }
        Ok(())
    }
}
