//! `aidnav preproc`: the configured preprocessing steps over a dataset, into a new dataset with
//! the steps in its header, a log and a list of every record dropped or changed.

use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};

use aidnav_core::dataset::{DatasetReader, DatasetWriter};
use aidnav_core::preproc::{PreprocConfig, parse_config, preprocess};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset to preprocess (dataset.mcap).
    dataset: PathBuf,
    /// The steps (TOML; see `aidnav_core::preproc` for the fields). Without it the dataset is
    /// copied unchanged (and the log says so).
    #[arg(short, long)]
    config: Option<PathBuf>,
    /// Output directory: dataset.mcap, estimator.toml (the stored scenario, updated),
    /// preproc-log.txt and changes.csv. Must differ from the input's directory.
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(a: &Args) -> Result<ExitCode> {
    let cfg = match &a.config {
        Some(p) => {
            let text = fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            parse_config(&text, &p.display().to_string())?
        }
        None => PreprocConfig::default(),
    };
    let out_path = a.output.join("dataset.mcap");
    if let (Ok(x), Ok(y)) = (fs::canonicalize(&a.dataset), fs::canonicalize(&out_path))
        && x == y
    {
        bail!(
            "the output {} is the input: choose another directory",
            out_path.display()
        );
    }
    let file =
        File::open(&a.dataset).with_context(|| format!("opening {}", a.dataset.display()))?;
    let mut reader = DatasetReader::new(BufReader::new(file))
        .with_context(|| format!("reading {}", a.dataset.display()))?;
    let header = reader.header().clone();
    let mut records = Vec::new();
    while let Some(r) = reader.next_record() {
        records.push(r.with_context(|| format!("reading {}", a.dataset.display()))?);
    }
    for w in reader.warnings() {
        eprintln!("aidnav: warning: {}: {w}", a.dataset.display());
    }
    let n_in = records.len();
    let (mut header, records, report) = preprocess(&header, records, &cfg).with_context(|| {
        format!(
            "preprocessing {} with {}",
            a.dataset.display(),
            a.config
                .as_ref()
                .map_or("no configuration".into(), |p| p.display().to_string())
        )
    })?;
    let steps = if report.steps.is_empty() {
        vec!["no steps configured: copied unchanged".to_owned()]
    } else {
        report.steps.clone()
    };
    header.preprocessing.extend(steps.iter().cloned());
    fs::create_dir_all(&a.output).with_context(|| format!("creating {}", a.output.display()))?;
    // Written as .partial and renamed, so an earlier result is not lost on failure.
    let partial = a.output.join("dataset.mcap.partial");
    let mut w = DatasetWriter::new(
        BufWriter::new(
            File::create(&partial).with_context(|| format!("creating {}", partial.display()))?,
        ),
        &header,
    )?;
    for r in &records {
        w.write(r)?;
    }
    w.finish()?.flush()?;
    fs::rename(&partial, &out_path)?;
    if let Some(s) = &header.scenario_toml {
        fs::write(a.output.join("estimator.toml"), s)?;
    }
    let mut log = String::new();
    log.push_str(&format!(
        "input   {}\nconfig  {}\nrecords {n_in} in, {} out\n",
        a.dataset.display(),
        a.config
            .as_ref()
            .map_or("none".into(), |p| p.display().to_string()),
        records.len()
    ));
    for s in &steps {
        log.push_str(&format!("step    {s}\n"));
    }
    let removed = report
        .changes
        .iter()
        .filter(|c| c.action == "removed")
        .count();
    let replaced = report.changes.len() - removed;
    log.push_str(&format!(
        "changes {removed} removed, {replaced} replaced (listed in changes.csv)\n"
    ));
    fs::write(a.output.join("preproc-log.txt"), &log)?;
    let mut c = BufWriter::new(File::create(a.output.join("changes.csv"))?);
    writeln!(c, "t,stream,step,action,why")?;
    for ch in &report.changes {
        writeln!(
            c,
            "{:.6},{},{},{},\"{}\"",
            ch.t,
            ch.stream,
            ch.step,
            ch.action,
            ch.why.replace('"', "'")
        )?;
    }
    c.flush()?;
    drop(c);
    let mut run = aidnav_core::manifest::Run::new("preproc", &a.output);
    run.input("dataset", &a.dataset)?;
    if let Some(p) = &a.config {
        run.input("steps", p)?;
    }
    let mut written = vec!["dataset.mcap", "preproc-log.txt", "changes.csv"];
    if header.scenario_toml.is_some() {
        written.push("estimator.toml");
    }
    let moved = run.finish(
        &written,
        &[
            "dataset.mcap",
            "preproc-log.txt",
            "changes.csv",
            "estimator.toml",
        ],
    )?;
    outln!("{}", log.trim_end());
    outln!("wrote {}", out_path.display());
    super::moved_aside(&moved)?;
    Ok(ExitCode::SUCCESS)
}
