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

/// Dataset-level information, stored as the first message.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetHeader {
    /// Nominal IMU rate [Hz].
    pub imu_rate_hz: f64,
    /// The aiding sensors, in index order.
    pub sensors: Vec<SensorInfo>,
    /// The scenario file the data was simulated from, if any.
    pub scenario_toml: Option<String>,
    /// The preprocessing steps applied to the data, one line each, in order (`aidnav preproc`).
    pub preprocessing: Vec<String>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HeaderFile {
    version: u32,
    imu_rate_hz: f64,
    #[serde(default)]
    sensor: Vec<HeaderSensor>,
    scenario: Option<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    preprocessing: Vec<String>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HeaderSensor {
    name: String,
    kind: String,
    lever_arm_b_m: [f64; 3],
    transponder_e_m: Option<[f64; 3]>,
}

impl DatasetHeader {
    /// The header of data simulated from `scenario` (whose text, if given, is stored).
    pub fn for_scenario(scenario: &crate::sim::scenario::Scenario, text: Option<&str>) -> Self {
        Self {
            imu_rate_hz: scenario.imu_rate_hz,
            sensors: scenario.sensors.iter().map(|x| x.info.clone()).collect(),
            scenario_toml: text.map(str::to_owned),
            preprocessing: Vec::new(),
        }
    }

    fn to_toml(&self) -> String {
        let file = HeaderFile {
            version: DATASET_VERSION,
            imu_rate_hz: self.imu_rate_hz,
            sensor: self
                .sensors
                .iter()
                .map(|s| HeaderSensor {
                    name: s.name.clone(),
                    kind: s.kind.name().to_owned(),
                    lever_arm_b_m: s.lever_arm_b.into(),
                    transponder_e_m: s.transponder_e.map(Into::into),
                })
                .collect(),
            scenario: self.scenario_toml.clone(),
            preprocessing: self.preprocessing.clone(),
        };
        toml::to_string(&file).expect("header serialises")
    }

    fn from_toml(text: &str) -> Result<Self, DatasetError> {
        let file: HeaderFile =
            toml::from_str(text).map_err(|e| DatasetError::Header(e.message().to_owned()))?;
        if file.version != DATASET_VERSION {
            return Err(DatasetError::Header(format!(
                "dataset version {} is not supported (this build reads {DATASET_VERSION})",
                file.version
            )));
        }
        let rate = file.imu_rate_hz;
        if !(crate::policy::MIN_IMU_RATE_HZ..=crate::policy::MAX_RATE_HZ).contains(&rate) {
            return Err(DatasetError::Header(format!(
                "imu_rate_hz {rate} is outside [{}, {}] Hz",
                crate::policy::MIN_IMU_RATE_HZ,
                crate::policy::MAX_RATE_HZ
            )));
        }
        let mut names = std::collections::HashSet::new();
        let sensors = file
            .sensor
            .into_iter()
            .enumerate()
            .map(|(i, s)| {
                let bad = |what: String| {
                    DatasetError::Header(format!("sensor {i} `{}`: {what}", clip(&s.name)))
                };
                if let Err(what) = crate::policy::check_name(&s.name) {
                    return Err(bad(what));
                }
                if !names.insert(s.name.clone()) {
                    return Err(bad("the name is used by an earlier sensor".into()));
                }
                let kind = SensorKind::from_name(&s.kind)
                    .ok_or_else(|| bad(format!("unknown kind `{}`", clip(&s.kind))))?;
                if !crate::policy::lever_arm_ok(&s.lever_arm_b_m) {
                    return Err(bad(format!(
                        "lever_arm_b_m {:?} is not finite or longer than {} m",
                        s.lever_arm_b_m,
                        crate::policy::MAX_LEVER_ARM_M
                    )));
                }
                if let Some(t) = s.transponder_e_m {
                    let r = Vector3::from(t).norm();
                    if !(r.is_finite()
                        && r > 6.0e6 + crate::earth::MIN_HEIGHT
                        && r < 6.4e6 + crate::earth::MAX_HEIGHT)
                    {
                        return Err(bad(format!(
                            "transponder_e_m {t:?} is not an ECEF position in the supported height range"
                        )));
                    }
                    if kind != SensorKind::Range {
                        return Err(bad("only a range sensor has a transponder".into()));
                    }
                }
                Ok(SensorInfo {
                    kind,
                    name: s.name,
                    lever_arm_b: Vector3::from(s.lever_arm_b_m),
                    transponder_e: s.transponder_e_m.map(Vector3::from),
                })
            })
            .collect::<Result<_, DatasetError>>()?;
        Ok(Self {
            imu_rate_hz: file.imu_rate_hz,
            sensors,
            scenario_toml: file.scenario,
            preprocessing: file.preprocessing,
        })
    }
}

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

/// Writes a dataset.
pub struct DatasetWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    imu: u16,
    truth: u16,
    sensors: Vec<u16>,
    seq: HashMap<u16, u32>,
    raw: HashMap<String, u16>,
}

/// Prefix of topics that carry the real-time service's own messages in an archive (raw
/// `#[repr(C)]` bytes, schema named by the message's type name); dataset readers skip them.
pub const LIVE_TOPIC_PREFIX: &str = "/live/";

impl<W: Write + Seek> std::fmt::Debug for DatasetWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DatasetWriter")
            .field("sensors", &self.sensors.len())
            .finish()
    }
}

impl<W: Write + Seek> DatasetWriter<W> {
    /// Start a dataset: schemas, channels, and the header message.
    pub fn new(w: W, header: &DatasetHeader) -> Result<Self, DatasetError> {
        Self::with_chunk_size(w, header, 256 * 1024)
    }

    /// As [`DatasetWriter::new`], with chunks of `chunk_bytes` (an archiver that may be killed
    /// uses small chunks: a reader recovers everything up to the last complete chunk).
    pub fn with_chunk_size(
        w: W,
        header: &DatasetHeader,
        chunk_bytes: u64,
    ) -> Result<Self, DatasetError> {
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(chunk_bytes))
            .profile("ros2")
            .library(concat!("aidnav-core ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        let none = BTreeMap::new();
        let channel = |mcap: &mut mcap::Writer<W>,
                       (name, text): (&str, &str),
                       topic: &str,
                       meta: &BTreeMap<String, String>|
         -> Result<u16, DatasetError> {
            let schema = mcap.add_schema(name, "ros2msg", text.as_bytes())?;
            Ok(mcap.add_channel(schema, topic, "cdr", meta)?)
        };
        let head = channel(&mut mcap, cdr::schema::HEADER, HEADER_TOPIC, &none)?;
        let imu = channel(&mut mcap, cdr::schema::IMU, IMU_TOPIC, &none)?;
        let truth = channel(&mut mcap, cdr::schema::TRUTH, TRUTH_TOPIC, &none)?;
        let mut sensors = Vec::new();
        for (i, s) in header.sensors.iter().enumerate() {
            let meta = BTreeMap::from([
                ("kind".to_owned(), s.kind.name().to_owned()),
                ("sensor_index".to_owned(), i.to_string()),
            ]);
            sensors.push(channel(
                &mut mcap,
                cdr::schema::of(s.kind),
                &format!("{SENSOR_TOPIC_PREFIX}{}", s.name),
                &meta,
            )?);
        }
        mcap.write_to_known_channel(
            &MessageHeader {
                channel_id: head,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            &cdr::encode_header(&header.to_toml()),
        )?;
        Ok(Self {
            mcap,
            imu,
            truth,
            sensors,
            seq: HashMap::new(),
            raw: HashMap::new(),
        })
    }

    /// Append a record.
    pub fn write(&mut self, r: &Record) -> Result<(), DatasetError> {
        self.write_inner(r, None)
    }

    /// Append a record with an explicit MCAP sequence number (an archiver stores the
    /// stream's own sequence number, so that gaps can be found in the file).
    pub fn write_with_sequence(&mut self, r: &Record, sequence: u32) -> Result<(), DatasetError> {
        self.write_inner(r, Some(sequence))
    }

    /// Append raw bytes on a [`LIVE_TOPIC_PREFIX`] topic (created on first use with the schema
    /// name `schema`).
    pub fn write_raw(
        &mut self,
        topic: &str,
        schema: &str,
        sequence: u32,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), DatasetError> {
        let enc = "aidnav-ipc-repr-c";
        self.write_topic(topic, (schema, enc, &[]), enc, sequence, t_ns, data)
    }

    /// Append a CDR message on a [`LIVE_TOPIC_PREFIX`] topic (created on first use with the
    /// `ros2msg` schema `(name, text)`): the live streams in a form Foxglove decodes.
    pub fn write_live(
        &mut self,
        topic: &str,
        (name, text): (&str, &str),
        sequence: u32,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), DatasetError> {
        let schema = (name, "ros2msg", text.as_bytes());
        self.write_topic(topic, schema, "cdr", sequence, t_ns, data)
    }

    /// A message on a topic of its own, the channel made on first use with the schema
    /// `(name, encoding, data)` and the message encoding `encoding`.
    fn write_topic(
        &mut self,
        topic: &str,
        (name, schema_encoding, schema): (&str, &str, &[u8]),
        encoding: &str,
        sequence: u32,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), DatasetError> {
        let channel = match self.raw.get(topic) {
            Some(c) => *c,
            None => {
                let sid = self.mcap.add_schema(name, schema_encoding, schema)?;
                let c = self
                    .mcap
                    .add_channel(sid, topic, encoding, &BTreeMap::new())?;
                self.raw.insert(topic.to_owned(), c);
                c
            }
        };
        self.mcap.write_to_known_channel(
            &MessageHeader {
                channel_id: channel,
                sequence,
                log_time: t_ns,
                publish_time: t_ns,
            },
            data,
        )?;
        Ok(())
    }

    /// Close the current chunk, so that everything written so far survives a crash.
    pub fn flush(&mut self) -> Result<(), DatasetError> {
        self.mcap.flush()?;
        Ok(())
    }

    fn write_inner(&mut self, r: &Record, explicit: Option<u32>) -> Result<(), DatasetError> {
        let (channel, data) = match r {
            Record::Imu(s) => (self.imu, cdr::encode_imu(s)),
            Record::Truth(t) => (self.truth, cdr::encode_truth(t)),
            Record::Measurement(m) => {
                let ch = *self.sensors.get(m.sensor as usize).ok_or_else(|| {
                    DatasetError::Header(format!(
                        "measurement of sensor {} that the header does not list",
                        m.sensor
                    ))
                })?;
                (ch, cdr::encode_measurement(m.t, &m.value))
            }
        };
        let seq = self.seq.entry(channel).or_insert(0);
        let sequence = explicit.unwrap_or(*seq);
        *seq += 1;
        let time = t_ns(r.t());
        self.mcap.write_to_known_channel(
            &MessageHeader {
                channel_id: channel,
                sequence,
                log_time: time,
                publish_time: time,
            },
            &data,
        )?;
        Ok(())
    }

    /// Write the summary and close the file.
    pub fn finish(mut self) -> Result<W, DatasetError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }
}

#[derive(Debug, Clone)]
enum Topic {
    Imu,
    Truth,
    Sensor(u16, SensorKind),
    Header,
    Live,
}

/// One message with its channel.
struct RawMessage {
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
