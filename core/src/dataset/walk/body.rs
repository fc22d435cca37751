//! Record bodies: a bounded little-endian reader, and the schema, channel and message records
//! parsed from a body.

use super::*;

/// A little-endian reader over a record body; every read is bounded by the body.
pub(super) struct Body<'a> {
    pub(super) b: &'a [u8],
    pub(super) i: usize,
    /// File offset of `b[0]`, for errors.
    pub(super) base: u64,
    pub(super) part: &'a str,
}

impl<'a> Body<'a> {
    pub(super) fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], WalkError> {
        let rest = self.b.len() - self.i;
        if n > rest {
            return Err(corrupt(
                self.base + self.i as u64,
                self.part,
                format!("`{field}` needs {n} bytes, the record has {rest} left"),
            ));
        }
        let s = &self.b[self.i..self.i + n];
        self.i += n;
        Ok(s)
    }
    pub(super) fn u16(&mut self, field: &str) -> Result<u16, WalkError> {
        Ok(u16::from_le_bytes(
            self.take(2, field)?.try_into().expect("2"),
        ))
    }
    pub(super) fn u32(&mut self, field: &str) -> Result<u32, WalkError> {
        Ok(u32::from_le_bytes(
            self.take(4, field)?.try_into().expect("4"),
        ))
    }
    pub(super) fn u64(&mut self, field: &str) -> Result<u64, WalkError> {
        Ok(u64::from_le_bytes(
            self.take(8, field)?.try_into().expect("8"),
        ))
    }
    pub(super) fn string(&mut self, field: &str) -> Result<String, WalkError> {
        let at = self.base + self.i as u64;
        let n = self.u32(field)? as usize;
        let b = self.take(n, field)?;
        String::from_utf8(b.to_vec())
            .map_err(|_| corrupt(at, self.part, format!("`{field}` is not UTF-8")))
    }
    /// A `u32`-byte-length-prefixed field, skipped (maps of channel metadata).
    pub(super) fn skip_prefixed(&mut self, field: &str) -> Result<(), WalkError> {
        let n = self.u32(field)? as usize;
        self.take(n, field).map(|_| ())
    }
    pub(super) fn offset(&self) -> u64 {
        self.base + self.i as u64
    }
    pub(super) fn end(&self, what: &str) -> Result<(), WalkError> {
        if self.i != self.b.len() {
            return Err(corrupt(
                self.offset(),
                self.part,
                format!(
                    "{} bytes after the last field of the {what}",
                    self.b.len() - self.i
                ),
            ));
        }
        Ok(())
    }
}

/// Parse a schema, channel or message record body; other opcodes give `None`.
pub(super) fn parse_item(
    opcode: u8,
    body: &[u8],
    base: u64,
    part: &str,
    at: (u32, u64),
) -> Result<Option<Item>, WalkError> {
    let mut b = Body {
        b: body,
        i: 0,
        base,
        part,
    };
    Ok(match opcode {
        op::SCHEMA => {
            let id = b.u16("id")?;
            let name = b.string("name")?;
            let _encoding = b.string("encoding")?;
            b.skip_prefixed("data")?;
            b.end("schema")?;
            Some(Item::Schema { id, name })
        }
        op::CHANNEL => {
            let id = b.u16("id")?;
            let schema_id = b.u16("schema_id")?;
            let topic = b.string("topic")?;
            let encoding = b.string("message_encoding")?;
            b.skip_prefixed("metadata")?;
            b.end("channel")?;
            Some(Item::Channel {
                id,
                schema_id,
                topic,
                encoding,
            })
        }
        op::MESSAGE => {
            let channel_id = b.u16("channel_id")?;
            let sequence = b.u32("sequence")?;
            let log_time = b.u64("log_time")?;
            let _publish_time = b.u64("publish_time")?;
            let data = body[b.i..].to_vec();
            Some(Item::Message {
                channel_id,
                sequence,
                log_time,
                data,
                at,
            })
        }
        _ => None,
    })
}
