//! Reading a dataset as a stream of records through the bounded walk.

use super::*;

#[derive(Debug, Clone)]
pub(super) enum Topic {
    Imu,
    Truth,
    Sensor(u16, SensorKind),
    Header,
    Live,
}

/// One message with its channel.
pub(super) struct RawMessage {
    channel_id: u16,
    data: Vec<u8>,
    sequence: u32,
    /// Chunk number and its byte offset, for errors.
    at: (u32, u64),
}

/// Reads a dataset as a stream, through the bounded record walk of [`walk`]: every chunk's
/// CRC is checked before any of its records is returned, and damage to what is only an index
/// or a copy (a chunk's time range, a message index, the summary, the footer) is collected in
/// [`DatasetReader::warnings`] without stopping the stream.
pub struct DatasetReader<R: Read> {
    walker: walk::Walker<R>,
    header: DatasetHeader,
    /// Channel id -> topic and message encoding.
    channels: HashMap<u16, (String, String)>,
    topics: HashMap<u16, Topic>,
    records: u64,
    last_t: f64,
    done: bool,
    last_sequence: u32,
}

impl<R: Read> std::fmt::Debug for DatasetReader<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DatasetReader")
            .field("records", &self.records)
            .finish()
    }
}

impl<R: Read> DatasetReader<R> {
    /// Open a stream: reads up to and including the header message.
    pub fn new(source: R) -> Result<Self, DatasetError> {
        let mut me = Self {
            walker: walk::Walker::new(source),
            header: DatasetHeader {
                imu_rate_hz: 0.0,
                sensors: Vec::new(),
                scenario_toml: None,
                preprocessing: Vec::new(),
            },
            channels: HashMap::new(),
            topics: HashMap::new(),
            records: 0,
            last_t: 0.0,
            last_sequence: 0,
            done: false,
        };
        let first = me
            .next_message()?
            .ok_or_else(|| DatasetError::Header("the file has no messages".into()))?;
        let topic = &me.channels[&first.channel_id].0;
        if topic != HEADER_TOPIC {
            return Err(DatasetError::Header(format!(
                "the first message is on {}, not {HEADER_TOPIC}",
                clip(topic)
            )));
        }
        let text = cdr::decode_header(&first.data).map_err(|cause| DatasetError::Cdr {
            topic: HEADER_TOPIC.into(),
            sequence: 0,
            cause,
        })?;
        me.header = DatasetHeader::from_toml(&text)?;
        Ok(me)
    }

    /// The MCAP sequence number of the record returned last.
    pub fn last_sequence(&self) -> u32 {
        self.last_sequence
    }

    /// The header.
    pub fn header(&self) -> &DatasetHeader {
        &self.header
    }

    /// Damage found so far that did not stop the stream (each names the part and its byte
    /// offset): read them after the last record.
    pub fn warnings(&self) -> &[String] {
        self.walker.warnings()
    }

    fn next_message(&mut self) -> Result<Option<RawMessage>, DatasetError> {
        loop {
            let item = match self.walker.next_item() {
                Ok(Some(item)) => item,
                Ok(None) => return Ok(None),
                Err(walk::WalkError::Truncated { at, part }) => {
                    return Err(DatasetError::Truncated {
                        records: self.records,
                        last_t_s: self.last_t,
                        cause: format!("byte {at}: the file ends inside the {part}"),
                    });
                }
                Err(walk::WalkError::Corrupt { at, part, what }) => {
                    return Err(DatasetError::Corrupt { at, part, what });
                }
                Err(walk::WalkError::Io(e)) => return Err(DatasetError::Io(e)),
            };
            match item {
                walk::Item::Schema { .. } => {}
                walk::Item::Channel {
                    id,
                    topic,
                    encoding,
                    ..
                } => {
                    if let Some((t, _)) = self.channels.get(&id)
                        && *t != topic
                    {
                        return Err(DatasetError::Corrupt {
                            at: 0,
                            part: format!("channel {id}"),
                            what: format!("defined twice, as {} and as {}", clip(t), clip(&topic)),
                        });
                    }
                    self.channels.insert(id, (topic, encoding));
                }
                walk::Item::Message {
                    channel_id,
                    sequence,
                    data,
                    at,
                    ..
                } => {
                    let Some((topic, encoding)) = self.channels.get(&channel_id) else {
                        return Err(DatasetError::Corrupt {
                            at: at.1,
                            part: format!("chunk {}", at.0),
                            what: format!(
                                "a message on channel {channel_id}, which no channel record defines"
                            ),
                        });
                    };
                    if encoding != "cdr" && !topic.starts_with(LIVE_TOPIC_PREFIX) {
                        return Err(DatasetError::Corrupt {
                            at: at.1,
                            part: format!("channel {channel_id} ({})", clip(topic)),
                            what: format!("message encoding `{}`, not cdr", clip(encoding)),
                        });
                    }
                    return Ok(Some(RawMessage {
                        channel_id,
                        data,
                        sequence,
                        at,
                    }));
                }
            }
        }
    }

    fn topic(&mut self, channel_id: u16) -> Result<Topic, DatasetError> {
        if let Some(t) = self.topics.get(&channel_id) {
            return Ok(t.clone());
        }
        let topic = self.channels[&channel_id].0.as_str();
        let t = match topic {
            IMU_TOPIC => Topic::Imu,
            TRUTH_TOPIC => Topic::Truth,
            HEADER_TOPIC => Topic::Header,
            other if other.starts_with(LIVE_TOPIC_PREFIX) => Topic::Live,
            other => match other.strip_prefix(SENSOR_TOPIC_PREFIX) {
                Some(name) => {
                    let i = self
                        .header
                        .sensors
                        .iter()
                        .position(|s| s.name == name)
                        .ok_or_else(|| {
                            DatasetError::Header(format!(
                                "topic {} names a sensor the header does not list",
                                clip(other)
                            ))
                        })?;
                    Topic::Sensor(i as u16, self.header.sensors[i].kind)
                }
                None => return Err(DatasetError::UnknownTopic(clip(other).into_owned())),
            },
        };
        self.topics.insert(channel_id, t.clone());
        Ok(t)
    }

    /// The next record, `None` at the end. After an error (including [`DatasetError::Truncated`])
    /// the stream ends.
    pub fn next_record(&mut self) -> Option<Result<Record, DatasetError>> {
        if self.done {
            return None;
        }
        let r = self.next_inner();
        match &r {
            Ok(Some(rec)) => {
                self.records += 1;
                self.last_t = rec.t();
            }
            _ => self.done = true,
        }
        r.transpose()
    }

    fn next_inner(&mut self) -> Result<Option<Record>, DatasetError> {
        loop {
            let Some(RawMessage {
                channel_id,
                data,
                sequence,
                at,
            }) = self.next_message()?
            else {
                return Ok(None);
            };
            let topic = self.topic(channel_id)?;
            let channels = &self.channels;
            let cdr_err = |cause| DatasetError::Cdr {
                topic: format!(
                    "{} (chunk {} at byte {})",
                    clip(&channels[&channel_id].0),
                    at.0,
                    at.1
                ),
                sequence,
                cause,
            };
            self.last_sequence = sequence;
            return Ok(Some(match topic {
                Topic::Header | Topic::Live => continue,
                Topic::Imu => Record::Imu(cdr::decode_imu(&data).map_err(cdr_err)?),
                Topic::Truth => Record::Truth(cdr::decode_truth(&data).map_err(cdr_err)?),
                Topic::Sensor(i, kind) => {
                    let (t, value) = cdr::decode_measurement(kind, &data).map_err(cdr_err)?;
                    Record::Measurement(Measurement {
                        sensor: i,
                        t,
                        value,
                    })
                }
            }));
        }
    }
}

impl<R: Read> Iterator for DatasetReader<R> {
    type Item = Result<Record, DatasetError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record()
    }
}
