//! Writing a dataset: the header, then records on their topics in time order, in chunks.

use super::*;

/// Writes a dataset.
pub struct DatasetWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    imu: u16,
    truth: u16,
    sensors: Vec<u16>,
    seq: HashMap<u16, u32>,
    raw: HashMap<String, u16>,
}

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
