//! `aidnav export`: a trajectory CSV (or an estimate directory) to SBET + SMRMSG, KML,
//! GeoJSON or CSV.

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};

use aidnav_core::export::{
    read_trajectory_csv, write_csv, write_geojson, write_kml, write_sbet, write_smrmsg,
};
use aidnav_core::manifest;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Format {
    /// Applanix SBET (sbet_NAME.out) and its accuracy file (smrmsg_NAME.out).
    Sbet,
    /// Google Earth track (NAME.kml).
    Kml,
    /// GeoJSON track (NAME.geojson).
    Geojson,
    /// The DESIGN.md CSV columns (NAME.csv).
    Csv,
    /// All of the above.
    All,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A trajectory CSV (filter.csv, smoothed.csv, truth.csv) or an estimate output directory
    /// (its smoothed.csv, else its filter.csv).
    input: PathBuf,
    /// What to write.
    #[arg(long, value_enum, default_value_t = Format::All)]
    format: Format,
    /// Output directory (default: beside the input).
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Added to the mission time to give SBET's GPS seconds of week [s].
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    gps_time_offset_s: f64,
}

/// The trajectory to export: in an estimate directory the smoothed (else the filtered) CSV
/// its run manifest lists, checked against the manifest; a file as given, checked against a
/// manifest beside it that lists it.
fn pick_input(p: &Path) -> Result<PathBuf> {
    if p.is_dir() {
        let m = match manifest::read(p, "estimate")? {
            Some(m) => m,
            None => manifest::read(p, "live")?.with_context(|| {
                format!(
                    "{} has no {} (export reads only files a run manifest lists): run aidnav estimate first, or name the CSV file",
                    p.display(),
                    manifest::file_name("estimate")
                )
            })?,
        };
        for name in ["smoothed.csv", "filter.csv"] {
            if let Some(path) = m.verified(p, name)? {
                return Ok(path);
            }
        }
        bail!(
            "the {} run in {} lists neither smoothed.csv nor filter.csv",
            m.command,
            p.display()
        );
    }
    let dir = p.parent().unwrap_or(Path::new("."));
    let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
    for (_, m) in manifest::all(if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    })? {
        if m.output(name).is_some() {
            m.verified(
                if dir.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    dir
                },
                name,
            )?;
        }
    }
    Ok(p.to_path_buf())
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if !args.gps_time_offset_s.is_finite() {
        bail!("--gps-time-offset-s must be finite");
    }
    let input = pick_input(&args.input)?;
    let file = input.display().to_string();
    let rows = read_trajectory_csv(
        BufReader::new(File::open(&input).with_context(|| format!("opening {file}"))?),
        &file,
    )?;
    if rows.is_empty() {
        bail!("{file} has no rows");
    }
    // A reference track may have no attitude (NaN, e.g. imported truth) and no sigma columns:
    // only the track formats can be written from it.
    let all = args.format == Format::All;
    let needs_full = matches!(args.format, Format::Sbet | Format::Csv | Format::All);
    if needs_full {
        if let Some(r) = rows.iter().find(|r| r.rph.iter().any(|x| !x.is_finite())) {
            bail!(
                "{file}: no attitude at t = {} s (an attitude-free reference track): SBET and CSV need one; use --format kml or geojson",
                r.t
            );
        }
        if let Some(r) = rows.iter().find(|r| {
            r.sigma_ned
                .iter()
                .chain(&r.sigma_v_ned)
                .chain(&r.sigma_rph)
                .any(|x| !x.is_finite())
        }) {
            bail!(
                "{file}: no sigmas at t = {} s (a file without sigma columns): SMRMSG and CSV need them; use --format kml or geojson",
                r.t
            );
        }
    }
    let dir = match &args.output {
        Some(d) => d.clone(),
        None => input.parent().map(Path::to_path_buf).unwrap_or_default(),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let stem = input
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("trajectory")
        .to_owned();
    let mut run = manifest::Run::new("export", &dir)?;
    run.input("trajectory", &input)?;
    run.setting("format", format!("{:?}", args.format).to_lowercase());
    run.setting("gps_time_offset_s", args.gps_time_offset_s);
    // Written as NAME.partial and renamed when complete (an earlier export is not lost).
    let create = |name: String| -> Result<(PathBuf, BufWriter<File>)> {
        let p = dir.join(format!("{name}.partial"));
        let f = File::create(&p).with_context(|| format!("creating {}", p.display()))?;
        Ok((p, BufWriter::new(f)))
    };
    let mut written = Vec::new();
    if all || args.format == Format::Sbet {
        let (p, mut w) = create(format!("sbet_{stem}.out"))?;
        write_sbet(&mut w, &rows, args.gps_time_offset_s)?;
        w.flush()?;
        written.push(p);
        let (p, mut w) = create(format!("smrmsg_{stem}.out"))?;
        write_smrmsg(&mut w, &rows, args.gps_time_offset_s)?;
        w.flush()?;
        written.push(p);
    }
    if all || args.format == Format::Kml {
        let (p, mut w) = create(format!("{stem}.kml"))?;
        write_kml(&mut w, &rows, &stem)?;
        w.flush()?;
        written.push(p);
    }
    if all || args.format == Format::Geojson {
        let (p, mut w) = create(format!("{stem}.geojson"))?;
        write_geojson(&mut w, &rows, &stem)?;
        w.flush()?;
        written.push(p);
    }
    if all || args.format == Format::Csv {
        let (p, mut w) = create(format!("{stem}_export.csv"))?;
        write_csv(&mut w, &rows)?;
        w.flush()?;
        written.push(p);
    }
    let mut names = Vec::new();
    for p in &written {
        let done = PathBuf::from(p.to_string_lossy().trim_end_matches(".partial"));
        std::fs::rename(p, &done).with_context(|| format!("renaming {}", p.display()))?;
        names.push(done.file_name().unwrap().to_string_lossy().into_owned());
    }
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let moved = run.finish(&refs, &[])?;
    outln!("{}: {} epochs", file, rows.len());
    for n in &names {
        outln!("wrote {}", dir.join(n).display());
    }
    super::moved_aside(&moved)?;
    Ok(ExitCode::SUCCESS)
}
