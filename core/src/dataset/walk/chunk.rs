//! Chunks (decompressed whole and checked against their CRC before any message is returned)
//! and the message indexes that follow them.

use super::*;

impl<R: Read> Walker<R> {
    pub(super) fn chunk(&mut self, body: &[u8], at: u64) -> Result<(), WalkError> {
        self.chunks += 1;
        let n = self.chunks;
        let part = format!("chunk {n}");
        let mut b = Body {
            b: body,
            i: 0,
            base: at + 9,
            part: &part,
        };
        let start_t = b.u64("message_start_time")?;
        let end_t = b.u64("message_end_time")?;
        let size_at = b.offset();
        let uncompressed_size = b.u64("uncompressed_size")?;
        let crc_at = b.offset();
        let crc = b.u32("uncompressed_crc")?;
        let comp_at = b.offset();
        let compression = b.string("compression")?;
        let len_at = b.offset();
        let compressed_size = b.u64("compressed_size")?;
        let rest = (body.len() - b.i) as u64;
        if compressed_size != rest {
            return Err(corrupt(
                len_at,
                &part,
                format!(
                    "compressed_size {compressed_size} disagrees with the record's length ({rest} bytes left)"
                ),
            ));
        }
        if uncompressed_size > MAX_RECORD_BYTES {
            return Err(corrupt(
                size_at,
                &part,
                format!(
                    "uncompressed_size {uncompressed_size} is above the {MAX_RECORD_BYTES}-byte limit"
                ),
            ));
        }
        let data = b.take(rest as usize, "records")?;
        let plain = match compression.as_str() {
            "" => data.to_vec(),
            "zstd" => {
                let mut out = Vec::new();
                let dec = zstd::stream::read::Decoder::new(data)
                    .map_err(|e| corrupt(len_at + 8, &part, format!("zstd decoder: {e}")))?;
                dec.take(uncompressed_size + 1)
                    .read_to_end(&mut out)
                    .map_err(|e| {
                        corrupt(
                            len_at + 8,
                            &part,
                            format!("the compressed records do not decompress: {e}"),
                        )
                    })?;
                out
            }
            other => {
                let shown: String = other.chars().take(32).collect();
                return Err(corrupt(
                    comp_at,
                    &part,
                    format!("compression `{shown}` is not supported (zstd or none)"),
                ));
            }
        };
        if plain.len() as u64 != uncompressed_size {
            return Err(corrupt(
                size_at,
                &part,
                format!(
                    "uncompressed_size {uncompressed_size} disagrees with the {} bytes the records decompress to",
                    plain.len()
                ),
            ));
        }
        let computed = crc32fast::hash(&plain);
        if crc != 0 && crc != computed {
            return Err(corrupt(
                crc_at,
                &part,
                format!(
                    "CRC mismatch (stored {crc:#010x}, computed {computed:#010x}): the chunk is damaged, none of its records is used"
                ),
            ));
        }
        // The records inside: each bounded by the chunk.
        let mut i = 0usize;
        let mut index: HashMap<u16, Vec<(u64, u64)>> = HashMap::new();
        let mut times = (u64::MAX, 0u64);
        let mut items = Vec::new();
        while i < plain.len() {
            let rec_at = i;
            if plain.len() - i < 9 {
                return Err(corrupt(
                    at,
                    &part,
                    format!("{} stray bytes at the end of its records", plain.len() - i),
                ));
            }
            let opcode = plain[i];
            let len = u64::from_le_bytes(plain[i + 1..i + 9].try_into().expect("8"));
            i += 9;
            if len > (plain.len() - i) as u64 {
                return Err(corrupt(
                    at,
                    &part,
                    format!(
                        "a {} at offset {rec_at} in the chunk claims {len} bytes, the chunk has {} left",
                        record_name(opcode),
                        plain.len() - i
                    ),
                ));
            }
            let body = &plain[i..i + len as usize];
            i += len as usize;
            let inner_part = format!("{} in chunk {n}", record_name(opcode));
            if let Some(item) = parse_item(opcode, body, at, &inner_part, (n, at))? {
                if let Item::Message {
                    channel_id,
                    log_time,
                    ..
                } = &item
                {
                    index
                        .entry(*channel_id)
                        .or_default()
                        .push((*log_time, rec_at as u64));
                    times = (times.0.min(*log_time), times.1.max(*log_time));
                }
                items.push(item);
            }
        }
        if times.0 <= times.1 && (times.0 != start_t || times.1 != end_t) {
            self.warn(
                at,
                &part,
                format!(
                    "its time range [{start_t}, {end_t}] ns disagrees with its messages' [{}, {}] ns: the chunk header is damaged (not used; the records' CRC matched)",
                    times.0, times.1
                ),
            );
        }
        self.messages += index.values().map(|v| v.len() as u64).sum::<u64>();
        self.pending.extend(items);
        self.last_chunk = Some((n, at, index));
        Ok(())
    }

    /// Check a message index record against the chunk before it. An index is not used for
    /// reading, so one that parses but disagrees is a warning; one that does not parse, or
    /// stands where no chunk precedes it, may be a chunk whose opcode is damaged: an error.
    pub(super) fn message_index(&mut self, body: &[u8], at: u64) -> Result<(), WalkError> {
        let Some((n, _, index)) = &self.last_chunk else {
            return Err(corrupt(
                at,
                "message index record",
                "not after a chunk (a chunk's damaged opcode?)",
            ));
        };
        let n = *n;
        let mut b = Body {
            b: body,
            i: 0,
            base: at + 9,
            part: "message index record",
        };
        let channel = b.u16("channel_id")?;
        let bytes = b.u32("records")? as usize;
        if !bytes.is_multiple_of(16) || bytes != body.len() - b.i {
            return Err(corrupt(
                at,
                "message index record",
                format!(
                    "its entries claim {bytes} bytes, the record has {} (a chunk's damaged opcode?)",
                    body.len() - b.i
                ),
            ));
        }
        let mut entries = Vec::with_capacity(bytes / 16);
        for _ in 0..bytes / 16 {
            entries.push((b.u64("log_time")?, b.u64("offset")?));
        }
        let mut want = index.get(&channel).cloned().unwrap_or_default();
        entries.sort_unstable();
        want.sort_unstable();
        if entries != want {
            self.warn(
                at,
                &format!("message index of channel {channel} after chunk {n}"),
                "disagrees with the chunk's messages: the index is damaged (not used)",
            );
        }
        Ok(())
    }
}
