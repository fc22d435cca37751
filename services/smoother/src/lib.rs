//! The smoother process: archives every stream of the run to the MCAP dataset format and,
//! when the mission ends, runs the filter and the RTS smoother over the archive.
//!
//! The archiver cannot block the IMU stream: every stream overwrites the oldest sample of a
//! full subscriber buffer rather than make its publisher wait (ten seconds of buffer at
//! 100 Hz, emptied every 20 ms), and a lost sample shows as a jump of the stream's sequence
//! numbers, which is recorded in `archive/gaps.csv` with the segment, stream and size. Each
//! archiver process writes its own segment (`archive/segment-NNN.mcap`, small chunks so that
//! a killed archiver leaves a readable file); a restarted archiver continues in the next
//! segment. IMU, measurements and truth are dataset records (with the stream's sequence number
//! as the MCAP sequence), the service's own messages are raw bytes on `/live/...` topics. After
//! the mission the segments are read in order (samples seen twice across a restart are taken
//! once), the IMU sequence is checked for gaps once more, and `filter.csv`, `smoothed.csv`,
//! `innovations.csv`, `summary.txt` and `truth.csv` are written as `aidnav estimate` writes
//! them.

use std::collections::HashMap;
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
use aidnav_service_common::{CommonArgs, Ctx, Received, Sub};
use anyhow::{Context, Result};

/// Options of the smoother process.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Connection to the run.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Scenario (file or ready-made name): the dataset header and the estimator settings.
    #[arg(long)]
    pub scenario: String,
    /// Output directory: archive/ and the after-mission results.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Archive only (no after-mission filter and smoother).
    #[arg(long)]
    pub no_post: bool,
}

/// What the process did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// This process's segment number.
    pub segment: usize,
    /// Messages archived.
    pub archived: u64,
    /// Gaps detected while archiving (all streams).
    pub live_gaps: u64,
    /// Messages those gaps lost.
    pub live_lost: u64,
    /// Messages refused (bad values).
    pub refused: u64,
    /// After the mission: IMU gaps found in the archive (within and across segments).
    pub archive_imu_gaps: u64,
    /// IMU samples those gaps lost.
    pub archive_imu_lost: u64,
    /// IMU samples in the archive (each once).
    pub archive_imu: u64,
    /// Samples found twice (across segments) and taken once.
    pub duplicates: u64,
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
            let h = r.msg.header();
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
                    .write_with_sequence(&rec, r.msg.header().seq as u32)?;
                self.summary.archived += 1;
            }
            Err(e) => {
                self.summary.refused += 1;
                eprintln!("aidnav smoother: {} message refused: {e}", T::SERVICE);
            }
        }
        Ok(())
    }

    fn raw<T: m::Stream>(&mut self, r: &Received<T>, topic: &str) -> Result<()> {
        self.gap(r)?;
        let h = r.msg.header();
        self.writer.write_raw(
            topic,
            m::type_name::<T>(),
            h.seq as u32,
            h.t_ns.max(0) as u64,
            m::as_bytes(&r.msg),
        )?;
        self.summary.archived += 1;
        Ok(())
    }
}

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

/// Run the smoother process: archive until the mission ends, then smooth.
pub fn run(args: &Args, stop: Arc<AtomicBool>) -> Result<Summary> {
    let loaded = offline::load(&args.scenario)?;
    let setup = offline::setup(Some(&loaded.text), None)?;
    let ctx = Ctx::new("smoother", &args.common, stop)?;
    let mut imu = ctx.subscriber::<m::ImuSample>()?;
    let mut pos = ctx.subscriber::<m::PositionFix>()?;
    let mut scalar = ctx.subscriber::<m::ScalarMeasurement>()?;
    let mut dvl = ctx.subscriber::<m::DvlVelocity>()?;
    let mut truth = ctx.subscriber::<m::Truth>()?;
    let mut nav = ctx.subscriber::<m::NavigationState>()?;
    let mut corr = ctx.subscriber::<m::FilterCorrection>()?;
    let mut status = ctx.subscriber::<m::FilterStatus>()?;
    let mut mission = ctx.subscriber::<m::MissionControl>()?;
    let waiter = ctx.waiter(m::Wake::Smoother)?;

    let dir = args.output.join("archive");
    fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let segment = segments(&dir)?.len();
    let path = dir.join(format!("segment-{segment:03}.mcap"));
    let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let writer = DatasetWriter::with_chunk_size(
        BufWriter::new(file),
        &DatasetHeader::for_scenario(&loaded.scenario, Some(&loaded.text)),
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
    let mut end: Option<u64> = None;
    let mut finished = false;
    let mut imu_last: Option<u64> = None;
    let mut idle_since = Instant::now();
    let mut last_flush = Instant::now();
    while !ctx.stopping() {
        waiter.wait(Duration::from_millis(20));
        let mut n = 0;
        n += drain(&mut imu, |r| {
            imu_last = Some(r.msg.header.seq);
            a.record(r, convert::imu_sample(&r.msg).map(Record::Imu))
        })?;
        n += drain(&mut pos, |r| {
            a.record(r, convert::position(&r.msg).map(Record::Measurement))
        })?;
        n += drain(&mut scalar, |r| {
            a.record(r, convert::scalar(&r.msg).map(Record::Measurement))
        })?;
        n += drain(&mut dvl, |r| {
            a.record(r, convert::dvl(&r.msg).map(Record::Measurement))
        })?;
        n += drain(&mut truth, |r| {
            a.record(r, convert::truth(&r.msg).map(Record::Truth))
        })?;
        n += drain(&mut nav, |r| a.raw(r, "/live/nav"))?;
        n += drain(&mut corr, |r| a.raw(r, "/live/correction"))?;
        n += drain(&mut status, |r| {
            if r.msg.flags & m::STATUS_FINISHED != 0 {
                finished = true;
            }
            a.raw(r, "/live/status")
        })?;
        n += drain(&mut mission, |r| {
            match r.msg.command {
                m::MISSION_END => end = Some(r.msg.imu_published),
                m::MISSION_SHUTDOWN => end = Some(0),
                _ => {}
            }
            a.raw(r, "/live/mission")
        })?;
        if n > 0 {
            idle_since = Instant::now();
        }
        if last_flush.elapsed() > Duration::from_millis(500) {
            a.writer.flush()?;
            last_flush = Instant::now();
        }
        if let Some(total) = end {
            let all = imu_last.is_some_and(|s| s + 1 >= total);
            if total == 0 || (all && finished) || idle_since.elapsed() > Duration::from_secs(3) {
                break;
            }
        }
    }
    let Archive {
        writer,
        mut gaps,
        mut summary,
        ..
    } = a;
    writer.finish()?.flush()?;
    gaps.flush()?;
    eprintln!(
        "aidnav smoother: segment {segment}: {} messages archived, {} gaps ({} lost) while archiving, {} refused",
        summary.archived, summary.live_gaps, summary.live_lost, summary.refused
    );
    if end.is_some_and(|e| e > 0) && !args.no_post {
        post_mission(&args.output, &loaded, &setup, &mut summary)?;
    }
    Ok(summary)
}

/// The records of all segments in order, each sample once; IMU gaps counted.
fn read_archive(dir: &Path, summary: &mut Summary) -> Result<(DatasetHeader, Vec<Record>)> {
    let mut out = Vec::new();
    let mut header = None;
    let mut last: HashMap<(u8, u16), u32> = HashMap::new();
    let mut found = Vec::new();
    for (index, seg) in segments(dir)?.into_iter().enumerate() {
        let file = File::open(&seg).with_context(|| format!("opening {}", seg.display()))?;
        let mut r = match DatasetReader::new(BufReader::new(file)) {
            Ok(r) => r,
            // A segment killed before its first chunk holds nothing.
            Err(e) => {
                eprintln!("aidnav smoother: {}: {e}; skipped", seg.display());
                continue;
            }
        };
        header.get_or_insert_with(|| r.header().clone());
        while let Some(rec) = r.next_record() {
            let rec = match rec {
                Ok(x) => x,
                Err(DatasetError::Truncated { .. }) => break,
                Err(e) => return Err(e).with_context(|| format!("reading {}", seg.display())),
            };
            let key = match &rec {
                Record::Imu(_) => (0, 0),
                Record::Truth(_) => (1, 0),
                Record::Measurement(mm) => (2, mm.sensor),
            };
            let seq = r.last_sequence();
            if let Some(prev) = last.get(&key) {
                if seq <= *prev {
                    summary.duplicates += 1;
                    continue;
                }
                if key.0 == 0 && seq > prev + 1 {
                    summary.archive_imu_gaps += 1;
                    summary.archive_imu_lost += u64::from(seq - prev - 1);
                    found.push(format!(
                        "{index},{} (in the archive),{},{},{:.6}",
                        <m::ImuSample as m::Stream>::SERVICE,
                        prev + 1,
                        seq - prev - 1,
                        rec.t()
                    ));
                }
            }
            last.insert(key, seq);
            if key.0 == 0 {
                summary.archive_imu += 1;
            }
            out.push(rec);
        }
    }
    let header = header.context("the archive holds no readable segment")?;
    if !found.is_empty() {
        let mut g = OpenOptions::new().append(true).open(dir.join("gaps.csv"))?;
        for line in found {
            writeln!(g, "{line}")?;
        }
    }
    // The archiver drains its streams one after the other, so the records are in time order
    // per stream only; put them back in the simulator's order: by time, at equal times the IMU
    // sample, then the truth, then the measurements by sensor (what `aidnav estimate` reads).
    let key = |r: &Record| match r {
        Record::Imu(s) => (s.t, 0u8, 0u16),
        Record::Truth(t) => (t.t, 1, 0),
        Record::Measurement(mm) => (mm.t, 2, mm.sensor),
    };
    out.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0)
            .then(ka.1.cmp(&kb.1))
            .then(ka.2.cmp(&kb.2))
    });
    Ok((header, out))
}

/// Filter and smoother over the archive into `output`, plus `truth.csv`.
pub fn post_mission(
    output: &Path,
    loaded: &offline::Loaded,
    setup: &offline::Setup,
    summary: &mut Summary,
) -> Result<()> {
    let (header, records) = read_archive(&output.join("archive"), summary)?;
    // truth.csv at the scenario's truth rate.
    let tmp = output.join("truth.csv.partial");
    let mut csv =
        BufWriter::new(File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?);
    writeln!(csv, "{TRUTH_HEADER}")?;
    let dt = 1.0 / loaded.scenario.truth_csv_rate_hz;
    let mut next = 0.0;
    for r in &records {
        if let Record::Truth(t) = r
            && t.t >= next - 1e-9
        {
            write_truth_row(&mut csv, &t.nav_state())?;
            next += dt;
        }
    }
    csv.flush()?;
    drop(csv);
    fs::rename(&tmp, output.join("truth.csv"))?;
    let mut it = records.into_iter();
    let mut next_rec = || it.next().map(Ok);
    let mut progress = |_: &str, _: f64| {};
    let out = offline::estimate(
        offline::Input {
            name: output.join("archive").display().to_string(),
            sensors: &header.sensors,
            next: &mut next_rec,
            progress: &mut progress,
        },
        setup,
        output,
        true,
    )?;
    summary.smoothed_rows = out.smoothed_rows;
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
    eprintln!(
        "aidnav smoother: after the mission: {} smoothed rows; archive {} IMU samples, {} gaps",
        out.smoothed_rows, summary.archive_imu, summary.archive_imu_gaps
    );
    Ok(())
}
