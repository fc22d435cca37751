//! `aidnav preproc`: the configured preprocessing steps over a dataset, into a new dataset with
//! the steps in its header, a log and a list of every record dropped or changed.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};

use aidnav_core::dataset::DatasetWriter;
use aidnav_core::preproc::{PreprocConfig, parse_config, preprocess};

/// The dataset, the steps file and the output directory.
pub type Args = super::DatasetJob;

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
    let mut reader = super::open_dataset(&a.dataset)?;
    let header = reader.header().clone();
    let mut records = Vec::new();
    while let Some(r) = reader.next_record() {
        records.push(r.with_context(|| format!("reading {}", a.dataset.display()))?);
    }
    super::warn_dataset(&a.dataset, &reader);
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
    // Created and locked: one run at a time writes the directory.
    let lock = aidnav_core::manifest::lock_dir(&a.output)?;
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
    let mut run = aidnav_core::manifest::Run::with_lock("preproc", &a.output, lock);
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
