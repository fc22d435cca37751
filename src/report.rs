//! `aidnav report`: a self-contained HTML page with SVG plots (plotters) of an estimate
//! directory, and a green/red verdict (the paper's one-click mode).
//!
//! Colours follow the NavLab paper: truth black, measurements blue, filter green, smoother red.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::prelude::*;

use aidnav_core::dataset::records::SensorKind;
use aidnav_core::export::{TrajectoryRow, read_trajectory_csv};
use aidnav_core::manifest;
use aidnav_core::nvector::Position;

const GREEN: RGBColor = RGBColor(0, 150, 0);
const GREEN_LIGHT: RGBColor = RGBColor(140, 210, 140);
const RED_LIGHT: RGBColor = RGBColor(240, 150, 150);
const W: u32 = 900;
const MAX_POINTS: usize = 2500;
const H: u32 = 300;

/// What the report found.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Green (true) or red.
    pub ok: bool,
    /// Why it is red (empty when green).
    pub reasons: Vec<String>,
    /// Number of plots in the page.
    pub plots: usize,
    /// Files present but not used, and why.
    pub notes: Vec<String>,
    /// Earlier outputs moved aside.
    pub moved: Vec<PathBuf>,
}

/// Options of the report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Red when the smoothed (or filtered) horizontal sigma exceeds this anywhere [m].
    pub max_horizontal_sigma_m: Option<f64>,
    /// Red when a sensor's gate rejects more than this fraction of its measurements, or the
    /// estimator refuses more (other than before the start); a sensor with none used is red.
    pub max_rejection_rate: f64,
}

/// The default of [`Options::max_rejection_rate`] (`report --max-rejection-percent`).
pub const DEFAULT_MAX_REJECTION_RATE: f64 = 0.05;

impl Default for Options {
    /// No horizontal-sigma requirement, the default rejection limit: the verdict of
    /// `pipeline` and `live`.
    fn default() -> Self {
        Self {
            max_horizontal_sigma_m: None,
            max_rejection_rate: DEFAULT_MAX_REJECTION_RATE,
        }
    }
}

struct Table {
    names: Vec<String>,
    cols: Vec<Vec<f64>>,
}

fn read_table(path: &Path) -> Result<Table> {
    let text = fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let names: Vec<String> = lines
        .next()
        .with_context(|| format!("{}: empty file", path.display()))?
        .split(',')
        .map(str::to_owned)
        .collect();
    let mut cols = vec![Vec::new(); names.len()];
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != names.len() {
            bail!(
                "{}:{}: {} fields, the header has {}",
                path.display(),
                i + 2,
                f.len(),
                names.len()
            );
        }
        for (k, f) in f.iter().enumerate() {
            let x = f.trim().parse::<f64>().ok().filter(|x| x.is_finite());
            let Some(x) = x else {
                bail!(
                    "{}:{}: column `{}`: `{}` is not a finite number",
                    path.display(),
                    i + 2,
                    clip(&names[k]),
                    clip(f)
                );
            };
            cols[k].push(x);
        }
    }
    Ok(Table { names, cols })
}

impl Table {
    fn col(&self, name: &str) -> Option<&Vec<f64>> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| &self.cols[i])
    }
}

struct Innovation {
    t: f64,
    sensor: String,
    nis: f64,
    dim: f64,
    gate: f64,
    rejected: bool,
    refused: Option<String>,
}

fn read_innovations(path: &Path) -> Result<Vec<Innovation>> {
    let text = fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let at = || format!("{}:{}", path.display(), i + 1);
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 7 {
            bail!("{}: {} fields, expected 7", at(), f.len());
        }
        let num = |k: usize, name: &str, nan_ok: bool| -> Result<f64> {
            match f[k].trim().parse::<f64>() {
                Ok(x) if x.is_finite() || (nan_ok && x.is_nan()) => Ok(x),
                _ => bail!(
                    "{}: `{name}`: `{}` is not a finite number",
                    at(),
                    clip(f[k])
                ),
            }
        };
        let refused = (!f[6].is_empty()).then(|| f[6].to_owned());
        let t = num(0, "t", false)?;
        // A refused measurement has no NIS; a gate is NaN when gating is off.
        let nis = num(2, "nis", refused.is_some())?;
        let dim = num(3, "dim", false)?;
        let gate = num(4, "gate", true)?;
        if !(0.0..=6.0).contains(&dim) || dim.fract() != 0.0 || !matches!(f[5], "0" | "1") {
            bail!("{}: `dim` or `rejected` is not what aidnav writes", at());
        }
        if f[1].is_empty() {
            bail!("{}: no sensor name", at());
        }
        out.push(Innovation {
            t,
            sensor: f[1].to_owned(),
            nis,
            dim,
            gate,
            rejected: f[5] == "1",
            refused,
        });
    }
    Ok(out)
}

/// Text from data or paths made safe for HTML (element content and attribute values).
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

fn clip(s: &str) -> std::borrow::Cow<'_, str> {
    aidnav_core::policy::clip(s)
}

/// The sensors' names and kinds, from the manifest of the run reported (`sensor.NAME`
/// settings, [`aidnav_core::offline::record_sensor_kinds`]: the filter's own list, with any
/// sensor the settings added), or for an estimate's manifest from before them, the dataset it
/// read (verified against the manifest of the run that wrote it). Empty when neither has
/// them: no sensor is then taken for a constraint. (The kinds had been read from the
/// summary's text table, where a sensor named `gnss nhc` listed first made `gnss` read as a
/// constraint.)
fn sensor_kinds(run: &manifest::Manifest, dataset: Option<&Path>) -> Vec<(String, SensorKind)> {
    let recorded: Vec<(String, SensorKind)> = run
        .settings
        .iter()
        .filter_map(|(k, v)| {
            let name = k.strip_prefix(aidnav_core::offline::SENSOR_KIND_PREFIX)?;
            Some((name.to_owned(), SensorKind::from_name(v)?))
        })
        .collect();
    if !recorded.is_empty() {
        return recorded;
    }
    dataset
        .and_then(|p| fs::File::open(p).ok())
        .and_then(|f| aidnav_core::dataset::DatasetReader::new(std::io::BufReader::new(f)).ok())
        .map(|r| aidnav_core::offline::sensor_kinds_of(&r.header().sensors))
        .unwrap_or_default()
}

/// The files of an estimate directory that its run manifest lists and that are unchanged,
/// and the truth and dataset of the run that wrote the dataset the estimate read.
struct Inputs {
    /// The directory's lock ([`manifest::lock_dir`]), for the report's run.
    lock: manifest::DirLock,
    filter: PathBuf,
    /// A live run's list of what it lost or refused (only when the live run's manifest is the
    /// one read: an estimate into the directory afterwards has its own summary).
    live_failures: Option<PathBuf>,
    smoothed: Option<PathBuf>,
    innovations: Option<PathBuf>,
    summary: Option<PathBuf>,
    truth: Option<PathBuf>,
    dataset: Option<PathBuf>,
    /// Why a file present was not used.
    notes: Vec<String>,
    /// The sensors' names and kinds ([`sensor_kinds`]).
    kinds: Vec<(String, SensorKind)>,
}

fn inputs(dir: &Path, held: Option<manifest::DirLock>) -> Result<Inputs> {
    if dir.is_file() {
        bail!(
            "{} is a file: report takes an estimate directory (the -o of aidnav estimate)",
            dir.display()
        );
    }
    if !dir.is_dir() {
        bail!("{}: no such directory", dir.display());
    }
    // Held while the inputs are read and until the report's manifest is written, so that no
    // run rewrites them under the report (`held`: the caller's, which it took before the runs
    // that wrote them).
    let lock = match held {
        Some(l) => l,
        None => manifest::lock_dir(dir)?,
    };
    // The later of an estimate's and a live run's manifests: a live run into a directory that
    // an estimate (or a pipeline) wrote before rewrites its files, and the estimate's manifest
    // then vouches for files that are gone (the report had read it first and failed: "changed
    // since the estimate run wrote it").
    let newest = match (
        manifest::read(dir, "estimate")?,
        manifest::read(dir, "live")?,
    ) {
        (Some(e), Some(l)) => Some(if l.run_id > e.run_id { l } else { e }),
        (e, l) => e.or(l),
    };
    let est = newest.with_context(|| {
        format!(
            "{} has no {} (report reads only files a run manifest lists): run aidnav estimate DATASET -o {} first",
            dir.display(),
            manifest::file_name("estimate"),
            dir.display()
        )
    })?;
    let filter = est.verified(dir, "filter.csv")?.with_context(|| {
        format!(
            "{}: the {} run lists no filter.csv",
            dir.display(),
            est.command
        )
    })?;
    let mut notes = Vec::new();
    let (truth, dataset) = if est.command == "live" {
        (est.verified(dir, "truth.csv")?, None)
    } else {
        match est.input("dataset") {
            Some(d) => dataset_origin(d, 0)?,
            None => (None, None),
        }
    };
    let here = dir.join("truth.csv");
    if here.exists()
        && truth
            .as_ref()
            .is_none_or(|t| manifest_path_differs(t, &here))
    {
        notes.push(format!(
            "{} is not from the run that wrote the dataset this estimate read (no manifest says so): not used",
            here.display()
        ));
    }
    let live_failures = if est.command == "live" {
        est.verified(dir, "live-failures.txt")?
    } else {
        None
    };
    Ok(Inputs {
        lock,
        filter,
        live_failures,
        smoothed: est.verified(dir, "smoothed.csv")?,
        innovations: est.verified(dir, "innovations.csv")?,
        summary: est.verified(dir, "summary.txt")?,
        kinds: sensor_kinds(&est, dataset.as_deref()),
        truth,
        dataset,
        notes,
    })
}

fn manifest_path_differs(a: &Path, b: &Path) -> bool {
    match (fs::canonicalize(a), fs::canonicalize(b)) {
        (Ok(x), Ok(y)) => x != y,
        _ => true,
    }
}

/// The truth and the dataset of the run whose manifest lists `dataset` (by its hash) as an
/// output, beside the dataset; a preprocessed dataset leads to the truth of its input.
fn dataset_origin(
    dataset: &manifest::FileEntry,
    depth: usize,
) -> Result<(Option<PathBuf>, Option<PathBuf>)> {
    let path = Path::new(&dataset.path);
    let (Some(dir), Some(name)) = (path.parent(), path.file_name().and_then(|n| n.to_str())) else {
        return Ok((None, None));
    };
    for (_, m) in manifest::all(dir)? {
        let Some(out) = m.output(name) else { continue };
        if out.sha256 != dataset.sha256 {
            continue;
        }
        let ds = m.verified(dir, name)?;
        if let Some(t) = m.verified(dir, "truth.csv")? {
            return Ok((Some(t), ds));
        }
        if let (Some(input), true) = (m.input("dataset"), depth < 4) {
            let (t, _) = dataset_origin(input, depth + 1)?;
            return Ok((t, ds));
        }
        return Ok((None, ds));
    }
    Ok((None, None))
}

/// Local north/east/down [m] of each row relative to `origin`, by the ECEF difference rotated
/// to NED at the origin (nonsingular, also over a pole).
fn local_ned(rows: &[TrajectoryRow], origin: &Position) -> Vec<[f64; 3]> {
    rows.iter()
        .map(|r| {
            let p = Position::from_lat_lon(r.lat, r.lon, r.h).unwrap_or(*origin);
            origin.delta_n_to(&p).into_vector().into()
        })
        .collect()
}

/// Errors (estimate minus truth) at the estimate's times, in NED at the truth point [m, m/s,
/// rad]: position N, E, D, velocity N, E, D, roll, pitch, heading.
fn errors(est: &[TrajectoryRow], truth: &[TrajectoryRow]) -> Vec<(f64, [f64; 9])> {
    let mut out = Vec::new();
    for e in est {
        let i = truth.partition_point(|t| t.t < e.t - 1e-6);
        let Some(t) = truth.get(i).filter(|t| (t.t - e.t).abs() < 1e-3) else {
            continue;
        };
        let (Ok(pe), Ok(pt)) = (
            Position::from_lat_lon(e.lat, e.lon, e.h),
            Position::from_lat_lon(t.lat, t.lon, t.h),
        ) else {
            continue;
        };
        let dn = pt.delta_n_to(&pe);
        let wrap = aidnav_core::rotation::wrap_pi;
        out.push((
            e.t,
            [
                dn.get(0),
                dn.get(1),
                dn.get(2),
                e.v_ned[0] - t.v_ned[0],
                e.v_ned[1] - t.v_ned[1],
                e.v_ned[2] - t.v_ned[2],
                wrap(e.rph[0] - t.rph[0]),
                wrap(e.rph[1] - t.rph[1]),
                wrap(e.rph[2] - t.rph[2]),
            ],
        ));
    }
    out
}

type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>, bool);

fn bounds(series: &[Series<'_>]) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (_, _, pts, _) in series {
        for &(x, y) in pts {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !x0.is_finite() {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = |a: f64, b: f64| {
        let d = (b - a).abs().max(1e-9) * 0.05;
        (a - d, b + d)
    };
    (pad(x0, x1), pad(y0, y1))
}

/// One chart as an SVG string: lines (or points where the flag is set) with a legend.
fn chart(
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[Series<'_>],
    equal_axes: bool,
) -> Result<String> {
    let mut svg = String::new();
    {
        let (w, h) = if equal_axes { (W, 600) } else { (W, H) };
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let ((mut x0, mut x1), (mut y0, mut y1)) = bounds(series);
        if equal_axes {
            // Same metres per pixel on both axes.
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            let half = ((x1 - x0) / (w as f64 - 60.0)).max((y1 - y0) / (h as f64 - 60.0)) / 2.0;
            x0 = cx - half * (w as f64 - 60.0);
            x1 = cx + half * (w as f64 - 60.0);
            y0 = cy - half * (h as f64 - 60.0);
            y1 = cy + half * (h as f64 - 60.0);
        }
        let mut c = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        c.configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (name, color, pts, as_points) in series {
            let color = *color;
            // At most MAX_POINTS per series: a plot has fewer pixels than that.
            let stride = pts.len().div_ceil(MAX_POINTS).max(1);
            let pts: Vec<(f64, f64)> = pts.iter().step_by(stride).copied().collect();
            if *as_points {
                c.draw_series(pts.iter().map(|&p| Circle::new(p, 2, color.filled())))?
                    .label(*name)
                    .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
            } else {
                c.draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(1)))?
                    .label(*name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
    }
    Ok(svg)
}

/// Write `dir/report.html` from the files an estimate left there, holding `held` (the
/// directory's lock, for a command that wrote those files first) or else taking the lock.
pub fn write_report(dir: &Path, o: &Options, held: Option<manifest::DirLock>) -> Result<Verdict> {
    let inp = inputs(dir, held)?;
    let load = |p: &Option<PathBuf>| -> Result<Option<Vec<TrajectoryRow>>> {
        let Some(p) = p else { return Ok(None) };
        let f = fs::File::open(p).with_context(|| format!("opening {}", p.display()))?;
        Ok(Some(read_trajectory_csv(
            std::io::BufReader::new(f),
            &p.display().to_string(),
        )?))
    };
    let filter = load(&Some(inp.filter.clone()))?.expect("given");
    let smoothed = load(&inp.smoothed)?;
    let truth = load(&inp.truth)?;
    if filter.is_empty() {
        bail!("{}: filter.csv has no rows", dir.display());
    }
    let origin = Position::from_lat_lon(filter[0].lat, filter[0].lon, filter[0].h)?;
    let mut plots: Vec<(String, String)> = Vec::new();
    let mut reasons = Vec::new();

    // 1. Track.
    let en = |rows: &[TrajectoryRow]| {
        local_ned(rows, &origin)
            .into_iter()
            .map(|d| (d[1], d[0]))
            .collect::<Vec<_>>()
    };
    let mut series: Vec<Series<'_>> = Vec::new();
    if let Some(t) = &truth {
        series.push(("truth", BLACK, en(t), false));
    }
    let mut notes = inp.notes.clone();
    let fixes = match &inp.dataset {
        Some(p) => read_fixes(p, &origin, &mut notes),
        None => Vec::new(),
    };
    if !fixes.is_empty() {
        series.push(("position fixes", BLUE, fixes, true));
    }
    series.push(("filter", GREEN, en(&filter), false));
    if let Some(s) = &smoothed {
        series.push(("smoother", RED, en(s), false));
    }
    plots.push((
        "Track".into(),
        chart(
            "Track (east, north from the start)",
            "east [m]",
            "north [m]",
            &series,
            true,
        )?,
    ));

    // 2. Errors against +-sigma, when the truth is known.
    if let Some(t) = &truth {
        let fe = errors(&filter, t);
        let se = smoothed.as_ref().map(|s| errors(s, t));
        let labels = [
            ("north position", "m", 1.0),
            ("east position", "m", 1.0),
            ("down position", "m", 1.0),
            ("north velocity", "m/s", 1.0),
            ("east velocity", "m/s", 1.0),
            ("down velocity", "m/s", 1.0),
            ("roll", "deg", 180.0 / std::f64::consts::PI),
            ("pitch", "deg", 180.0 / std::f64::consts::PI),
            ("heading", "deg", 180.0 / std::f64::consts::PI),
        ];
        let sig = |r: &TrajectoryRow, k: usize| match k {
            0..=2 => r.sigma_ned[k],
            3..=5 => r.sigma_v_ned[k - 3],
            _ => r.sigma_rph[k - 6],
        };
        for (k, (name, unit, scale)) in labels.iter().enumerate() {
            let mut s: Vec<Series<'_>> = Vec::new();
            let env = |rows: &[TrajectoryRow], sign: f64| {
                rows.iter()
                    .map(|r| (r.t, sign * sig(r, k) * scale))
                    .collect::<Vec<_>>()
            };
            s.push(("filter +sigma", GREEN_LIGHT, env(&filter, 1.0), false));
            s.push(("filter -sigma", GREEN_LIGHT, env(&filter, -1.0), false));
            s.push((
                "filter error",
                GREEN,
                fe.iter().map(|(t, e)| (*t, e[k] * scale)).collect(),
                false,
            ));
            if let (Some(sm), Some(se)) = (&smoothed, &se) {
                s.push(("smoother +sigma", RED_LIGHT, env(sm, 1.0), false));
                s.push(("smoother -sigma", RED_LIGHT, env(sm, -1.0), false));
                s.push((
                    "smoother error",
                    RED,
                    se.iter().map(|(t, e)| (*t, e[k] * scale)).collect(),
                    false,
                ));
            }
            plots.push((
                format!("{name} error"),
                chart(
                    &format!("{name} error and 1-sigma"),
                    "t [s]",
                    unit,
                    &s,
                    false,
                )?,
            ));
        }
    }

    // 3. Filter versus smoother sigma (the paper's Figure 5).
    let mut s: Vec<Series<'_>> = vec![(
        "filter north sigma",
        GREEN,
        filter.iter().map(|r| (r.t, r.sigma_ned[0])).collect(),
        false,
    )];
    if let Some(sm) = &smoothed {
        s.push((
            "smoother north sigma",
            RED,
            sm.iter().map(|r| (r.t, r.sigma_ned[0])).collect(),
            false,
        ));
    }
    plots.push((
        "Sigma".into(),
        chart(
            "North position sigma: filter and smoother",
            "t [s]",
            "m",
            &s,
            false,
        )?,
    ));

    // The estimate's summary: its IMU refusals, and whether it began after the data did (IMU
    // samples before its start), in which case measurements before the start are expected.
    let summary_text = match &inp.summary {
        Some(p) => Some(fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?),
        None => None,
    };
    let imu = summary_text.as_deref().and_then(imu_refusals);
    let late_start = imu.is_some_and(|(_, _, before)| before > 0);
    // Where the IMU data begin (summaries since 2026-12-24): measurements before the start but
    // before the IMU data too count (a stream shifted before the data, with a start chosen a
    // little after the first sample, had been taken as expected).
    let first_imu = summary_text.as_deref().and_then(|t| {
        t.lines()
            .find_map(|l| l.strip_prefix("imu data from"))
            .and_then(|r| r.trim().trim_end_matches('s').trim().parse::<f64>().ok())
    });

    // 4. Innovations with gates and rejections; per-sensor statistics.
    let mut table = String::new();
    if let Some(innov_path) = &inp.innovations {
        let inn = read_innovations(innov_path)?;
        let mut sensors: Vec<String> = Vec::new();
        for i in &inn {
            if !sensors.contains(&i.sensor) {
                sensors.push(i.sensor.clone());
            }
        }
        for name in &sensors {
            let mine: Vec<&Innovation> = inn.iter().filter(|i| &i.sensor == name).collect();
            let used: Vec<&&Innovation> = mine
                .iter()
                .filter(|i| i.refused.is_none() && !i.rejected)
                .collect();
            let rejected: Vec<&&Innovation> = mine.iter().filter(|i| i.rejected).collect();
            let refused = mine.iter().filter(|i| i.refused.is_some()).count();
            let nis_sum: f64 = used.iter().map(|i| i.nis).sum();
            let dim_sum: f64 = used.iter().map(|i| i.dim).sum();
            let norm = nis_sum / dim_sum.max(1.0);
            let (lo, hi) = if dim_sum > 0.0 {
                aidnav_core::stats::averaged_chi2_bounds(1, dim_sum as usize, 0.01)
            } else {
                (f64::NAN, f64::NAN)
            };
            let rate = rejected.len() as f64 / (used.len() + rejected.len()).max(1) as f64;
            let mut flags = Vec::new();
            // A constraint's sigma is a bound the motion keeps to (SensorKind::is_constraint):
            // a NIS below its bounds says the vehicle kept well within it (a ZUPT's declared
            // zero is exact at rest, so its NIS is the filter's own velocity variance over the
            // sigma's); only one above them says the constraint failed (a skid, motion during
            // a ZUPT).
            let constraint = inp
                .kinds
                .iter()
                .any(|(n, k)| n == name && k.is_constraint());
            if dim_sum > 0.0 && constraint && norm < lo {
                notes.push(format!(
                    "{name}: NIS/dim {norm:.3} below its 99 % bounds [{lo:.3}, {hi:.3}]: a constraint's sigma bounds the vehicle's motion (a ZUPT declares zero, with no noise drawn), so the motion stayed within it; not a failure"
                ));
            } else if dim_sum > 0.0 && !(lo..=hi).contains(&norm) {
                flags.push(format!(
                    "NIS/dim {norm:.3} outside its 99 % bounds [{lo:.3}, {hi:.3}]"
                ));
            }
            if rate > o.max_rejection_rate {
                flags.push(format!(
                    "the gate rejected {:.1} % of its measurements (limit {:.1} %)",
                    rate * 100.0,
                    o.max_rejection_rate * 100.0
                ));
            }
            // Measurements the estimator refused (late, future, unusable where they are):
            // a sensor that gave nothing, or lost more than the limit for other reasons than
            // coming before the estimate's start, is named.
            let mut why: BTreeMap<&str, usize> = BTreeMap::new();
            for i in &mine {
                if let Some(r) = &i.refused {
                    *why.entry(r.as_str()).or_default() += 1;
                }
            }
            // Between the first IMU sample and a start chosen after it (an alignment's epoch,
            // `start_s`) measurements are expected and not counted; before the first IMU
            // sample they precede the IMU data (a clock offset, a shifted stream) and count.
            let expected = match first_imu {
                Some(t0) if late_start => mine
                    .iter()
                    .filter(|i| i.refused.as_deref() == Some("before the start") && i.t >= t0)
                    .count(),
                None if late_start => why.get("before the start").copied().unwrap_or(0),
                _ => 0,
            };
            let counted = mine.len() - expected;
            let unusable = refused - expected;
            if let Some(n) = why.get_mut("before the start") {
                *n -= expected;
                if *n == 0 {
                    why.remove("before the start");
                }
            }
            let listed = || {
                let mut v: Vec<(&&str, &usize)> = why.iter().collect();
                v.sort_by(|a, b| b.1.cmp(a.1));
                v.iter()
                    .map(|(r, n)| format!("{n} {r}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            if counted == 0 {
                notes.push(format!(
                    "{name}: all {} measurements came before the estimate's start: none used",
                    mine.len()
                ));
            } else if used.is_empty() && rejected.is_empty() {
                flags.push(format!(
                    "none of its {} measurements used ({} refused: {})",
                    counted,
                    unusable,
                    listed()
                ));
            } else if unusable as f64 > o.max_rejection_rate * counted as f64 {
                flags.push(format!(
                    "the estimator refused {:.1} % of its measurements ({}; limit {:.1} %)",
                    100.0 * unusable as f64 / counted as f64,
                    listed(),
                    o.max_rejection_rate * 100.0
                ));
            }
            for f in &flags {
                reasons.push(format!("{name}: {f}"));
            }
            let _ = writeln!(
                table,
                "<tr class=\"{}\"><td>{}</td><td>{}</td><td>{}</td><td>{refused}</td><td>{norm:.3}</td><td>{lo:.3} .. {hi:.3}</td></tr>",
                if flags.is_empty() { "ok" } else { "bad" },
                esc(name),
                used.len(),
                rejected.len()
            );
            let gate = mine
                .iter()
                .find(|i| i.gate.is_finite())
                .map(|i| i.gate / i.dim.max(1.0));
            let mut s: Vec<Series<'_>> = vec![(
                "NIS / dim (used)",
                BLUE,
                used.iter().map(|i| (i.t, i.nis / i.dim.max(1.0))).collect(),
                true,
            )];
            if !rejected.is_empty() {
                s.push((
                    "rejected (wild points)",
                    BLACK,
                    rejected
                        .iter()
                        .map(|i| (i.t, i.nis / i.dim.max(1.0)))
                        .collect(),
                    true,
                ));
            }
            if let Some(g) = gate {
                let (t0, t1) = (
                    mine.first().map_or(0.0, |i| i.t),
                    mine.last().map_or(1.0, |i| i.t),
                );
                s.push(("gate", RED, vec![(t0, g), (t1, g)], false));
            }
            plots.push((
                format!("{name} innovations"),
                chart(
                    &format!("{name}: normalised innovation squared"),
                    "t [s]",
                    "NIS / dim",
                    &s,
                    false,
                )?,
            ));
        }
    }

    // 5. Sensor-error estimates with their sigma (smoother if present).
    let est_path = inp.smoothed.clone().unwrap_or_else(|| inp.filter.clone());
    let tab = read_table(&est_path)?;
    let t = tab.col("t").cloned().unwrap_or_default();
    let extra: Vec<String> = tab
        .names
        .iter()
        .skip(19)
        .filter(|n| !n.starts_with("sigma_"))
        .cloned()
        .collect();
    for name in &extra {
        let (Some(v), Some(sg)) = (tab.col(name), tab.col(&format!("sigma_{name}"))) else {
            continue;
        };
        let s: Vec<Series<'_>> = vec![
            (
                "+sigma",
                RED_LIGHT,
                t.iter()
                    .zip(v.iter().zip(sg))
                    .map(|(t, (v, s))| (*t, v + s))
                    .collect(),
                false,
            ),
            (
                "-sigma",
                RED_LIGHT,
                t.iter()
                    .zip(v.iter().zip(sg))
                    .map(|(t, (v, s))| (*t, v - s))
                    .collect(),
                false,
            ),
            (
                "estimate",
                RED,
                t.iter().zip(v).map(|(t, v)| (*t, *v)).collect(),
                false,
            ),
        ];
        plots.push((
            name.clone(),
            chart(
                name,
                "t [s]",
                name.rsplit('_').next().unwrap_or(""),
                &s,
                false,
            )?,
        ));
    }

    // Requirement on the horizontal sigma.
    if let Some(req) = o.max_horizontal_sigma_m {
        let rows = smoothed.as_ref().unwrap_or(&filter);
        let worst = rows
            .iter()
            .map(|r| r.sigma_ned[0].hypot(r.sigma_ned[1]))
            .fold(0.0, f64::max);
        if worst > req {
            reasons.push(format!(
                "the horizontal sigma reaches {worst:.2} m, above the {req} m requirement"
            ));
        }
    }

    // IMU samples the estimator refused (its summary's count; a live run names its own
    // refusals in live-failures.txt below): dropped (out of order) or bridged as a gap (bad
    // values).
    if inp.live_failures.is_none()
        && let Some((bad, order, _)) = imu
        && bad + order > 0
    {
        reasons.push(format!(
            "the estimator refused {} IMU samples ({bad} bad values, bridged as gaps; {order} out of order, dropped)",
            bad + order
        ));
    }

    // What a live run (`aidnav live`) lost or refused, one reason per line.
    if let Some(p) = &inp.live_failures
        && let Ok(text) = fs::read_to_string(p)
    {
        reasons.extend(
            text.lines()
                .filter(|l| !l.trim().is_empty())
                .map(|l| format!("live run: {l}")),
        );
    }

    let ok = reasons.is_empty();
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>aidnav report</title><style>\
body{{font-family:sans-serif;margin:20px;max-width:960px}} .verdict{{padding:12px;font-size:20px;color:white}}\
.green{{background:#2a2}} .red{{background:#c22}} table{{border-collapse:collapse}} td,th{{border:1px solid #aaa;padding:4px 8px}}\
tr.bad{{background:#fdd}} figure{{margin:16px 0}} figcaption{{font-weight:bold}}</style></head><body>\
<h1>aidnav report</h1><p>{}</p><div id=\"verdict\" class=\"verdict {}\">{}</div>",
        esc(&dir.display().to_string()),
        if ok { "green" } else { "red" },
        esc(&if ok {
            "GREEN: consistent".to_owned()
        } else {
            format!("RED: {}", reasons.join("; "))
        })
    );
    for n in &notes {
        let _ = write!(html, "<p class=\"note\">{}</p>", esc(n));
    }
    if let Some(summary) = &summary_text {
        let _ = write!(html, "<h2>Summary</h2><pre>{}</pre>", esc(summary));
    }
    if !table.is_empty() {
        let _ = write!(
            html,
            "<h2>Sensors</h2><table><tr><th>sensor</th><th>used</th><th>rejected</th><th>refused</th><th>NIS/dim</th><th>99 % bounds</th></tr>{table}</table>"
        );
    }
    for (name, svg) in &plots {
        let _ = write!(
            html,
            "<figure class=\"plot\"><figcaption>{}</figcaption>{svg}</figure>",
            esc(name)
        );
    }
    html.push_str("</body></html>\n");
    let mut run = manifest::Run::with_lock("report", dir, inp.lock);
    for p in [
        Some(&inp.filter),
        inp.smoothed.as_ref(),
        inp.innovations.as_ref(),
        inp.summary.as_ref(),
        inp.truth.as_ref(),
        inp.dataset.as_ref(),
    ]
    .into_iter()
    .flatten()
    {
        let role = p
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned());
        run.input(&role, p)?;
    }
    if let Some(m) = o.max_horizontal_sigma_m {
        run.setting("max_horizontal_sigma_m", m);
    }
    run.setting("max_rejection_rate", o.max_rejection_rate);
    let out = dir.join("report.html");
    let tmp = dir.join("report.html.partial");
    fs::write(&tmp, html).with_context(|| format!("writing {}", tmp.display()))?;
    fs::rename(&tmp, &out).with_context(|| format!("writing {}", out.display()))?;
    let moved = run.finish(&["report.html"], &["report.html"])?;
    Ok(Verdict {
        ok,
        reasons,
        plots: plots.len(),
        notes,
        moved,
    })
}

/// The IMU samples refused as bad values, as out of order, and before the start, from a
/// summary's `imu samples  N (B refused as bad values, O out of order, S before the start)`
/// line.
fn imu_refusals(summary: &str) -> Option<(u64, u64, u64)> {
    let line = summary.lines().find(|l| l.starts_with("imu samples"))?;
    let (_, inner) = line.split_once('(')?;
    let mut counts = inner.split(", ").map(|part| {
        part.split_whitespace()
            .next()
            .and_then(|n| n.parse::<u64>().ok())
    });
    Some((counts.next()??, counts.next()??, counts.next()??))
}

/// Position fixes from the dataset, as (east, north) from the origin; a dataset that does not
/// read to its end adds a note (the fixes read up to there are shown).
fn read_fixes(path: &Path, origin: &Position, notes: &mut Vec<String>) -> Vec<(f64, f64)> {
    use aidnav_core::dataset::DatasetReader;
    use aidnav_core::dataset::records::{MeasValue, Record};
    let reader = fs::File::open(path)
        .map_err(anyhow::Error::from)
        .and_then(|f| Ok(DatasetReader::new(std::io::BufReader::new(f))?));
    let mut reader = match reader {
        Ok(r) => r,
        Err(e) => {
            notes.push(format!("{}: {e}: no fixes shown", path.display()));
            return Vec::new();
        }
    };
    let mut out = Vec::new();
    for r in reader.by_ref() {
        match r {
            Ok(Record::Measurement(m)) => {
                if let MeasValue::Position { n_e, h, .. } = m.value
                    && let Ok(p) = Position::from_n(n_e, h)
                {
                    let d = origin.delta_n_to(&p);
                    out.push((d.get(1), d.get(0)));
                }
            }
            Ok(_) => {}
            Err(e) => {
                notes.push(format!("{}: {e}: fixes shown up to there", path.display()));
                break;
            }
        }
    }
    for w in reader.warnings() {
        notes.push(format!("{}: {w}", path.display()));
    }
    out
}
