//! The smoother process: archives every stream of the run to the MCAP dataset format and,
//! when the mission ends, runs the filter and the RTS smoother over the archive.
//!
//! Archiving: every message is read in place from the shared memory and written to this
//! process's segment (`archive/segment-NNN.mcap`, small chunks so that a killed archiver leaves
//! a readable file); a restarted archiver continues in the next segment. IMU, measurements and
//! truth are dataset records (with the stream's sequence number as the MCAP sequence), the
//! service's own messages are raw bytes on `/live/...` topics. In fast and lock-step modes the
//! streams are lossless (the source waits for this process); in real time a full buffer loses
//! samples, and every loss shows as a jump of the stream's sequence numbers, recorded in
//! `archive/gaps.csv` with the segment, stream and size.
//!
//! After the mission: the archive is read as streams, one cursor per record stream (the IMU,
//! the truth, each sensor) running through the segments in order, and the cursors are merged
//! k-way by time, then stream, then sequence number (a sample seen twice across a restart is
//! taken once), straight into the core's streaming estimator, so memory does not grow with
//! the mission's length. `filter.csv`, `smoothed.csv`, `innovations.csv`, `summary.txt` and
//! `truth.csv` are written as `aidnav estimate` writes them.

use std::fs::{self, File, OpenOptions};
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use aidnav_core::dataset::csv::{TRUTH_HEADER, write_truth_row};
use aidnav_core::dataset::records::Record;
use aidnav_core::dataset::{DatasetError, DatasetHeader, DatasetReader, DatasetWriter};
use aidnav_core::offline;
use aidnav_ipc as m;
use aidnav_service_common::convert::{self, Bad};
use aidnav_service_common::live_cdr::schema::{FILTER_STATUS, INNOVATION, NAV_STATE};
use aidnav_service_common::live_cdr::{encode_innovation, encode_nav, encode_status};
use aidnav_service_common::mission::{self, Ending, MissionEnd};
use aidnav_service_common::{Ctx, MissionArgs, Publishers, Received, StartGate, Sub};
use anyhow::{Context, Result, bail};

/// Options of the smoother process.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Connection to the run, scenario, output directory.
    #[command(flatten)]
    pub mission: MissionArgs,
    /// Archive only (no after-mission filter and smoother).
    #[arg(long)]
    pub no_post: bool,
    /// Do not archive: run only the after-mission pass over the archive already in
    /// OUTPUT/archive (again, or on an archive made elsewhere).
    #[arg(long, conflicts_with = "no_post")]
    pub post_only: bool,
    /// At the start, wait this long at the most for a publisher of every archived stream
    /// before taking the IMU stream (then go on without the missing ones; what comes
    /// meanwhile is archived, and the IMU stream itself is waited for without a limit) [s].
    #[arg(long, default_value_t = 60.0)]
    pub startup_timeout_s: f64,
}

impl Args {
    /// Check every value (and load the scenario) without starting anything.
    pub fn check(&self) -> Result<(offline::Loaded, offline::Setup)> {
        aidnav_service_common::seconds("--startup-timeout-s", self.startup_timeout_s)?;
        self.mission.check()
    }

    /// The options as command-line arguments.
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = self.mission.to_argv();
        if self.no_post {
            v.push("--no-post".into());
        }
        if self.post_only {
            v.push("--post-only".into());
        }
        v.push(format!("--startup-timeout-s={}", self.startup_timeout_s));
        v
    }
}

/// What the process did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    /// This process's segment number.
    pub segment: usize,
    /// Messages archived.
    pub archived: u64,
    /// Gaps detected while archiving (all streams).
    pub live_gaps: u64,
    /// Messages those gaps lost, and announced ones that never came.
    pub live_lost: u64,
    /// Messages refused (bad values).
    pub refused: u64,
    /// Messages refused by their sequence number (repeated, out of order), all streams.
    pub out_of_order: u64,
    /// After the mission: IMU gaps found in the archive (within and across segments).
    pub archive_imu_gaps: u64,
    /// IMU samples those gaps lost.
    pub archive_imu_lost: u64,
    /// IMU samples in the archive (each once).
    pub archive_imu: u64,
    /// Records found twice (across segments) and taken once.
    pub duplicates: u64,
    /// Records of the archive given to the estimator.
    pub merged: u64,
    /// Smoothed rows written.
    pub smoothed_rows: u64,
}

/// The archive's segment files, in order.
pub fn segments(archive: &Path) -> Result<Vec<PathBuf>> {
    let mut v = Vec::new();
    if archive.exists() {
        for e in fs::read_dir(archive).with_context(|| format!("listing {}", archive.display()))? {
            let p = e?.path();
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.starts_with("segment-") && name.ends_with(".mcap") {
                v.push(p);
            }
        }
    }
    v.sort();
    Ok(v)
}

struct Archive {
    writer: DatasetWriter<BufWriter<File>>,
    gaps: BufWriter<File>,
    segment: usize,
    summary: Summary,
}

impl Archive {
    fn gap<T: m::Stream>(&mut self, r: &Received<T>) -> Result<()> {
        if r.lost_before > 0 {
            self.summary.live_gaps += 1;
            self.summary.live_lost += r.lost_before;
            let h = r.header();
            writeln!(
                self.gaps,
                "{},{},{},{},{:.6}",
                self.segment,
                T::SERVICE,
                h.seq - r.lost_before,
                r.lost_before,
                h.t_ns as f64 * 1e-9
            )?;
            self.gaps.flush()?;
        }
        Ok(())
    }

    fn record<T: m::Stream>(&mut self, r: &Received<T>, rec: Result<Record, Bad>) -> Result<()> {
        self.gap(r)?;
        match rec {
            Ok(rec) => {
                self.writer
                    .write_with_sequence(&rec, r.header().seq as u32)?;
                self.summary.archived += 1;
            }
            Err(e) => {
                self.summary.refused += 1;
                tracing::warn!("{} message refused: {e}", T::SERVICE);
            }
        }
        Ok(())
    }

    /// A live stream in its CDR form (the schema Foxglove's live view serves too).
    fn live<T: m::Stream>(
        &mut self,
        r: &Received<T>,
        topic: &str,
        schema: (&str, &str),
        encode: fn(&T) -> Vec<u8>,
    ) -> Result<()> {
        self.gap(r)?;
        let h = r.header();
        self.writer.write_live(
            topic,
            schema,
            h.seq as u32,
            h.t_ns.max(0) as u64,
            &encode(r),
        )?;
        self.summary.archived += 1;
        Ok(())
    }

    fn raw<T: m::Stream>(&mut self, r: &Received<T>, topic: &str) -> Result<()> {
        self.gap(r)?;
        let h = r.header();
        // The bytes straight from the shared memory.
        self.writer.write_raw(
            topic,
            m::type_name::<T>(),
            h.seq as u32,
            h.t_ns.max(0) as u64,
            m::as_bytes::<T>(r),
        )?;
        self.summary.archived += 1;
        Ok(())
    }
}

/// Everything waiting on `sub` (at the end of the mission).
fn drain<T: m::Stream>(
    sub: &mut Sub<T>,
    mut f: impl FnMut(&Received<T>) -> Result<()>,
) -> Result<u64> {
    let mut n = 0;
    while let Some(r) = sub.receive()? {
        f(&r)?;
        n += 1;
    }
    Ok(n)
}

/// One pass over a stream: at most [`aidnav_service_common::PER_PASS`] messages, so that the
/// loop reads every stream in turn; `more` is set when some may still wait.
fn pass<T: m::Stream>(
    sub: &mut Sub<T>,
    more: &mut bool,
    f: impl FnMut(&Received<T>) -> Result<()>,
) -> Result<u64> {
    let (n, full) = sub.take_pass(f)?;
    *more |= full;
    Ok(n)
}

/// Run the smoother process: archive until the mission ends, then smooth.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let (loaded, setup) = args.check()?;
    if args.post_only {
        // Alone, not a child of `aidnav live` (whose parent holds the directory): it takes the
        // directory's lock, so that no other run writes the same files meanwhile.
        let _lock = aidnav_core::manifest::lock_dir(&args.mission.output)?;
        let mut summary = Summary::default();
        post_mission(&args.mission.output, &loaded, &setup, &mut summary)?;
        return Ok(summary);
    }
    let ctx = Ctx::new("smoother", &args.mission.common, stop)?;
    let mut aiding = ctx.aiding_subscribers()?;
    let mut truth = ctx.subscriber::<m::Truth>()?;
    let mut nav = ctx.subscriber::<m::NavigationState>()?;
    let mut corr = ctx.subscriber::<m::FilterCorrection>()?;
    let mut status = ctx.subscriber::<m::FilterStatus>()?;
    let mut innovation = ctx.subscriber::<m::FilterInnovation>()?;
    let mut mission_sub = ctx.subscriber::<m::MissionControl>()?;
    // The IMU subscriber last, in the loop below (which archives the other streams all along)
    // once the IMU stream has its publisher and every other archived stream has one too (see
    // `StartGate`): the simulator starts when it counts the pipeline's IMU readers.
    let imu_probe = ctx.probe::<m::ImuSample>()?;
    let mut gate = StartGate::new(Some(Duration::from_secs_f64(args.startup_timeout_s)));
    let mut imu: Option<Sub<m::ImuSample>> = None;
    let mut integrating = false;
    let waiter = ctx.waiter(m::Wake::Smoother)?;

    let dir = args.mission.output.join("archive");
    fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let segment = segments(&dir)?.len();
    let path = dir.join(format!("segment-{segment:03}.mcap"));
    let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let writer = DatasetWriter::with_chunk_size(
        BufWriter::new(file),
        &loaded.scenario.dataset_header(Some(&loaded.text)),
        16 * 1024,
    )?;
    let gaps_path = dir.join("gaps.csv");
    let new = !gaps_path.exists();
    let mut gaps = BufWriter::new(
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(&gaps_path)
            .with_context(|| format!("opening {}", gaps_path.display()))?,
    );
    if new {
        writeln!(gaps, "segment,stream,first_missing_seq,lost,t_s")?;
        gaps.flush()?;
    }
    let mut a = Archive {
        writer,
        gaps,
        segment,
        summary: Summary {
            segment,
            ..Default::default()
        },
    };
    let mut end = MissionEnd::new();
    let mut finished: Option<Instant> = None;
    let mut imu_next = 0u64;
    let mut meas_next = [0u64; 3];
    let mut last_flush = Instant::now();
    let mut ending = None;
    let mut more = false;
    while !ctx.stopping() {
        if !more {
            waiter.wait(mission::IDLE_WAIT);
        }
        more = false;
        if imu.is_none() {
            let [pos, scalar, dvl] = aiding.all();
            let wanted: [&dyn Publishers; 9] = [
                pos,
                scalar,
                dvl,
                &truth,
                &nav,
                &corr,
                &status,
                &innovation,
                &mission_sub,
            ];
            // A mission already running (this archive restarted: the mission's START seen, or
            // a strapdown state of an integrated epoch, as a resumed simulator sends no START)
            // does not wait for a stream whose producer is down too: the IMU now.
            let running = (end.started() || integrating) && imu_probe.publishers() > 0;
            if running || gate.open(&[&imu_probe], &wanted)? {
                imu = Some(ctx.subscriber::<m::ImuSample>()?);
            }
        }
        let mut n = 0;
        if let Some(imu) = imu.as_mut() {
            n += pass(imu, &mut more, |r| {
                imu_next = imu_next.max(r.header.seq + 1);
                a.record(r, convert::imu_sample(r).map(Record::Imu))
            })?;
        }
        n += pass(&mut aiding.pos, &mut more, |r| {
            meas_next[0] = meas_next[0].max(r.header.seq + 1);
            a.record(r, convert::position(r).map(Record::Measurement))
        })?;
        n += pass(&mut aiding.scalar, &mut more, |r| {
            meas_next[1] = meas_next[1].max(r.header.seq + 1);
            a.record(r, convert::scalar(r).map(Record::Measurement))
        })?;
        n += pass(&mut aiding.dvl, &mut more, |r| {
            meas_next[2] = meas_next[2].max(r.header.seq + 1);
            a.record(r, convert::vector(r).map(Record::Measurement))
        })?;
        n += pass(&mut truth, &mut more, |r| {
            a.record(r, convert::truth(r).map(Record::Truth))
        })?;
        n += pass(&mut nav, &mut more, |r| {
            integrating |= r.flags & m::NAV_WAITING == 0 && r.imu_seq != m::EPOCH_INITIAL;
            a.live(r, "/live/nav", NAV_STATE, encode_nav)
        })?;
        n += pass(&mut innovation, &mut more, |r| {
            a.live(r, "/live/innovation", INNOVATION, encode_innovation)
        })?;
        n += pass(&mut corr, &mut more, |r| a.raw(r, "/live/correction"))?;
        n += pass(&mut status, &mut more, |r| {
            if r.flags & m::STATUS_FINISHED != 0 {
                finished.get_or_insert_with(Instant::now);
            }
            a.live(r, "/live/status", FILTER_STATUS, encode_status)
        })?;
        n += pass(&mut mission_sub, &mut more, |r| {
            end.take(r);
            a.raw(r, "/live/mission")
        })?;
        if n > 0 {
            end.input();
        }
        if last_flush.elapsed() > Duration::from_millis(500) {
            a.writer.flush()?;
            last_flush = Instant::now();
        }
        if more {
            // A stream still has messages waiting: read them before asking about the end.
            continue;
        }
        match end.ending(imu_next, Some(meas_next.iter().sum())) {
            // Everything announced is here: wait for the filter's last status (it comes after
            // the filter has taken the last sample), or for silence.
            Some(Ending::Complete) if finished.is_some() || end.silent() => {
                ending = Some(Ending::Complete);
                break;
            }
            Some(Ending::Complete) => {}
            Some(e) => {
                ending = Some(e);
                break;
            }
            None => {}
        }
    }
    // The streams' last messages (the filter's FINISHED status may trail the END).
    if let Some(Ending::Complete) = ending {
        drain(&mut status, |r| {
            a.live(r, "/live/status", FILTER_STATUS, encode_status)
        })?;
        drain(&mut innovation, |r| {
            a.live(r, "/live/innovation", INNOVATION, encode_innovation)
        })?;
        // The strapdown's last states (integrated again after the filter's last correction)
        // trail the filter's FINISHED status: take the navigation stream until its publisher,
        // the strapdown, has gone (it leaves right after its last state), END_SILENCE at the
        // most (a strapdown that stays, or one killed before its port was cleaned up).
        let t0 = Instant::now();
        loop {
            let gone = nav.publishers() == 0;
            drain(&mut corr, |r| a.raw(r, "/live/correction"))?;
            drain(&mut nav, |r| a.live(r, "/live/nav", NAV_STATE, encode_nav))?;
            if gone || t0.elapsed() > mission::END_SILENCE {
                break;
            }
            waiter.wait(mission::IDLE_WAIT);
        }
    }
    let out_of_order = [
        imu.as_ref().map_or(0, |imu| imu.stats.out_of_order),
        aiding.out_of_order(),
        truth.stats.out_of_order,
        nav.stats.out_of_order,
        corr.stats.out_of_order,
        status.stats.out_of_order,
        innovation.stats.out_of_order,
        mission_sub.stats.out_of_order,
    ]
    .iter()
    .sum();
    let Archive {
        writer,
        mut gaps,
        mut summary,
        ..
    } = a;
    summary.out_of_order = out_of_order;
    if let Some((imu_missing, measurements_missing)) = ending.as_ref().and_then(Ending::missing) {
        summary.live_lost += imu_missing + measurements_missing;
        writeln!(
            gaps,
            "{segment},imu+aiding (announced at the end, never received),,{},",
            imu_missing + measurements_missing
        )?;
    }
    writer.finish()?.flush()?;
    gaps.flush()?;
    if ctx.stopping() {
        tracing::info!("stopped by a signal; segment {segment} is complete up to here");
    }
    tracing::info!(
        "segment {segment}: {} messages archived, {} gaps ({} lost) while archiving, {} refused, {} out of order",
        summary.archived,
        summary.live_gaps,
        summary.live_lost,
        summary.refused,
        summary.out_of_order
    );
    if !ctx.stopping()
        && !args.no_post
        && matches!(ending, Some(Ending::Complete | Ending::Silent { .. }))
    {
        post_mission(&args.mission.output, &loaded, &setup, &mut summary)?;
    }
    tracing::info!(
        "summary: segment {segment}: {} messages archived, {} gaps ({} lost) while archiving, {} refused, {} out of order; after the mission: {} records merged, {} duplicates, {} IMU gaps in the archive, {} smoothed rows",
        summary.archived,
        summary.live_gaps,
        summary.live_lost,
        summary.refused,
        summary.out_of_order,
        summary.merged,
        summary.duplicates,
        summary.archive_imu_gaps,
        summary.smoothed_rows
    );
    Ok(summary)
}

/// Which record stream of the archive: the merge order at equal times (IMU, truth, then the
/// sensors by index), as `aidnav simulate` writes a dataset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Stream {
    Imu,
    Truth,
    Sensor(u16),
}

fn stream_of(r: &Record) -> Stream {
    match r {
        Record::Imu(_) => Stream::Imu,
        Record::Truth(_) => Stream::Truth,
        Record::Measurement(mm) => Stream::Sensor(mm.sensor),
    }
}

/// One record stream across the archive's segments, in order, each sequence number once.
struct Cursor {
    stream: Stream,
    segments: Arc<Vec<PathBuf>>,
    next_segment: usize,
    reader: Option<(usize, DatasetReader<BufReader<File>>)>,
    last_seq: Option<u32>,
    head: Option<(Record, usize)>,
}

/// What the cursors counted.
#[derive(Default)]
struct MergeCounts {
    duplicates: u64,
    imu: u64,
    imu_gaps: Vec<(usize, u32, u32, f64)>,
}

impl Cursor {
    fn new(stream: Stream, segments: Arc<Vec<PathBuf>>) -> Self {
        Self {
            stream,
            segments,
            next_segment: 0,
            reader: None,
            last_seq: None,
            head: None,
        }
    }

    /// Move to the next record of this stream (duplicates skipped); `head` is `None` at the
    /// end.
    fn advance(&mut self, counts: &mut MergeCounts) -> Result<()> {
        self.head = None;
        loop {
            if self.reader.is_none() {
                let Some(seg) = self.segments.get(self.next_segment) else {
                    return Ok(());
                };
                let index = self.next_segment;
                self.next_segment += 1;
                let file = File::open(seg).with_context(|| format!("opening {}", seg.display()))?;
                match DatasetReader::new(BufReader::new(file)) {
                    Ok(r) => self.reader = Some((index, r)),
                    // A segment killed before its first chunk holds nothing.
                    Err(e) => {
                        if self.stream == Stream::Imu {
                            tracing::warn!("{}: {e}; skipped", seg.display());
                        }
                        continue;
                    }
                }
            }
            let (index, r) = self.reader.as_mut().unwrap();
            let index = *index;
            let rec = match r.next_record() {
                None => {
                    self.reader = None;
                    continue;
                }
                Some(Ok(rec)) => rec,
                // A killed archiver's segment ends at its last complete chunk.
                Some(Err(DatasetError::Truncated { .. })) => {
                    self.reader = None;
                    continue;
                }
                Some(Err(e)) => {
                    return Err(e)
                        .with_context(|| format!("reading {}", self.segments[index].display()));
                }
            };
            if stream_of(&rec) != self.stream {
                continue;
            }
            let seq = r.last_sequence();
            if let Some(prev) = self.last_seq {
                if seq <= prev {
                    counts.duplicates += 1;
                    continue;
                }
                if self.stream == Stream::Imu && seq > prev + 1 {
                    counts
                        .imu_gaps
                        .push((index, prev + 1, seq - prev - 1, rec.t()));
                }
            }
            self.last_seq = Some(seq);
            if self.stream == Stream::Imu {
                counts.imu += 1;
            }
            self.head = Some((rec, index));
            return Ok(());
        }
    }
}

/// The k-way merge of the archive's streams: records by time, then stream, then sequence
/// number (within a stream the cursor gives them in sequence order).
struct Merge {
    cursors: Vec<Cursor>,
    counts: MergeCounts,
}

impl Merge {
    fn open(dir: &Path) -> Result<(Self, DatasetHeader)> {
        let segs = segments(dir)?;
        let mut header = None;
        for s in &segs {
            let file = File::open(s).with_context(|| format!("opening {}", s.display()))?;
            if let Ok(r) = DatasetReader::new(BufReader::new(file)) {
                header = Some(r.header().clone());
                break;
            }
        }
        let header = header.with_context(|| {
            format!(
                "{} holds no readable segment (segment-NNN.mcap)",
                dir.display()
            )
        })?;
        let segs = Arc::new(segs);
        let mut streams = vec![Stream::Imu, Stream::Truth];
        streams.extend((0..header.sensors.len() as u16).map(Stream::Sensor));
        let mut me = Self {
            cursors: streams
                .into_iter()
                .map(|s| Cursor::new(s, Arc::clone(&segs)))
                .collect(),
            counts: MergeCounts::default(),
        };
        for c in &mut me.cursors {
            c.advance(&mut me.counts)?;
        }
        Ok((me, header))
    }

    fn next(&mut self) -> Result<Option<Record>> {
        let mut best: Option<usize> = None;
        for (i, c) in self.cursors.iter().enumerate() {
            let Some((r, _)) = &c.head else { continue };
            let better = match best {
                None => true,
                Some(b) => {
                    let (rb, _) = self.cursors[b].head.as_ref().unwrap();
                    r.t()
                        .total_cmp(&rb.t())
                        .then(c.stream.cmp(&self.cursors[b].stream))
                        .is_lt()
                }
            };
            if better {
                best = Some(i);
            }
        }
        let Some(b) = best else { return Ok(None) };
        let (rec, _) = self.cursors[b].head.take().unwrap();
        self.cursors[b].advance(&mut self.counts)?;
        Ok(Some(rec))
    }
}

/// Filter and smoother over the archive into `output`, plus `truth.csv`, in memory bounded by
/// the number of streams (not the mission's length).
pub fn post_mission(
    output: &Path,
    loaded: &offline::Loaded,
    setup: &offline::Setup,
    summary: &mut Summary,
) -> Result<()> {
    let dir = output.join("archive");
    let (mut merge, header) = Merge::open(&dir)?;
    // truth.csv at the scenario's truth rate, written as the records pass.
    let tmp = output.join("truth.csv.partial");
    let mut truth_csv =
        BufWriter::new(File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?);
    writeln!(truth_csv, "{TRUTH_HEADER}")?;
    let dt = 1.0 / loaded.scenario.truth_csv_rate_hz;
    let mut next_truth = 0.0;
    let mut failure: Option<anyhow::Error> = None;
    let mut merged = 0u64;
    let mut next_rec = || -> Option<Result<Record, DatasetError>> {
        if failure.is_some() {
            return None;
        }
        let rec = match merge.next() {
            Ok(Some(r)) => r,
            Ok(None) => return None,
            Err(e) => {
                failure = Some(e);
                return None;
            }
        };
        if let Record::Truth(t) = &rec
            && t.t >= next_truth - 1e-9
        {
            if let Err(e) = write_truth_row(&mut truth_csv, &t.nav_state()) {
                failure = Some(e.into());
                return None;
            }
            next_truth += dt;
        }
        merged += 1;
        Some(Ok(rec))
    };
    let mut progress = |_: &str, _: f64| {};
    let out = offline::estimate(
        offline::Input {
            name: dir.display().to_string(),
            sensors: &header.sensors,
            next: &mut next_rec,
            progress: &mut progress,
            warn: &mut |w| tracing::warn!("{w}"),
        },
        setup,
        output,
        true,
    );
    if let Some(e) = failure {
        return Err(e.context("reading the archive"));
    }
    let out = out?;
    truth_csv.flush()?;
    drop(truth_csv);
    fs::rename(&tmp, output.join("truth.csv"))?;
    let counts = &merge.counts;
    summary.merged = merged;
    summary.duplicates = counts.duplicates;
    summary.archive_imu = counts.imu;
    summary.archive_imu_gaps = counts.imu_gaps.len() as u64;
    summary.archive_imu_lost = counts.imu_gaps.iter().map(|g| u64::from(g.2)).sum();
    summary.smoothed_rows = out.smoothed_rows;
    if !counts.imu_gaps.is_empty() {
        let path = dir.join("gaps.csv");
        let new = !path.exists();
        let mut g = OpenOptions::new().create(true).append(true).open(&path)?;
        if new {
            writeln!(g, "segment,stream,first_missing_seq,lost,t_s")?;
        }
        for (index, first, lost, t) in &counts.imu_gaps {
            writeln!(
                g,
                "{index},{} (in the archive),{first},{lost},{t:.6}",
                <m::ImuSample as m::Stream>::SERVICE
            )?;
        }
    }
    let text = format!(
        "{}archive            {} IMU samples, {} IMU gaps ({} samples lost), {} duplicates across segments; {} gaps while archiving\n",
        out.summary,
        summary.archive_imu,
        summary.archive_imu_gaps,
        summary.archive_imu_lost,
        summary.duplicates,
        summary.live_gaps
    );
    fs::write(output.join("summary.txt"), &text)?;
    if out.rows == 0 {
        bail!("the archive gave no filter output");
    }
    tracing::info!(
        "after the mission: {} records merged from the archive, {} smoothed rows; {} IMU samples, {} gaps",
        merged,
        out.smoothed_rows,
        summary.archive_imu,
        summary.archive_imu_gaps
    );
    Ok(())
}

/// An archive as restarted archivers leave it, made from a dataset's records (for the tests
/// and benchmarks of the after-mission pass): `segments` segment files, each stream numbered
/// as the live streams are (the IMU and the truth on their own, the measurements per sensor),
/// every later segment starting with the last `overlap` records of each stream of the one
/// before (the history a restarted archiver receives again), and within a segment the
/// records of a stream written in batches of `batch`, stream after stream, as the archiver
/// drains its subscribers (so the file is not in time order). Returns the records written
/// (duplicates included) and the dataset's records (each once).
pub fn synthesize_archive(
    dataset: &Path,
    dir: &Path,
    segments: usize,
    overlap: usize,
    batch: usize,
) -> Result<(u64, u64)> {
    use std::collections::{BTreeMap, VecDeque};
    if segments == 0 || batch == 0 {
        bail!("synthesize_archive: at least one segment and a batch of one");
    }
    let open = || -> Result<DatasetReader<BufReader<File>>> {
        let f = File::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
        Ok(DatasetReader::new(BufReader::new(f))?)
    };
    // First pass: the number of records, for the segment boundaries.
    let mut total = 0u64;
    let header = {
        let mut r = open()?;
        for rec in r.by_ref() {
            rec?;
            total += 1;
        }
        r.header().clone()
    };
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let per_segment = total.div_ceil(segments as u64).max(1);
    let mut reader = open()?;
    let mut seq: BTreeMap<Stream, u32> = BTreeMap::new();
    let mut recent: BTreeMap<Stream, VecDeque<(Record, u32)>> = BTreeMap::new();
    let mut written = 0u64;
    for s in 0..segments {
        let path = dir.join(format!("segment-{s:03}.mcap"));
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = DatasetWriter::with_chunk_size(BufWriter::new(file), &header, 16 * 1024)?;
        let mut pending: BTreeMap<Stream, Vec<(Record, u32)>> = BTreeMap::new();
        // The history again.
        for (k, q) in &recent {
            pending.entry(*k).or_default().extend(q.iter().cloned());
        }
        let flush = |pending: &mut BTreeMap<Stream, Vec<(Record, u32)>>,
                     w: &mut DatasetWriter<BufWriter<File>>|
         -> Result<u64> {
            let mut n = 0;
            for v in pending.values_mut() {
                for (r, q) in v.drain(..) {
                    w.write_with_sequence(&r, q)?;
                    n += 1;
                }
            }
            Ok(n)
        };
        let mut taken = 0u64;
        while taken < per_segment {
            let Some(rec) = reader.next_record() else {
                break;
            };
            let rec = rec?;
            let k = stream_of(&rec);
            let q = seq.entry(k).or_insert(0);
            let n = *q;
            *q += 1;
            let h = recent.entry(k).or_default();
            h.push_back((rec.clone(), n));
            while h.len() > overlap {
                h.pop_front();
            }
            let p = pending.entry(k).or_default();
            p.push((rec, n));
            if p.len() >= batch {
                written += flush(&mut pending, &mut w)?;
            }
            taken += 1;
        }
        written += flush(&mut pending, &mut w)?;
        w.finish()?.flush()?;
    }
    Ok((written, total))
}
