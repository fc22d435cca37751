//! `aidnav estimate`: dataset -> `filter.csv` + `summary.txt`.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};

use aidnav_core::manifest::{DirLock, Run, lock_dir};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    job: super::DatasetJob,
    /// Run the filter only (no smoothed.csv).
    #[arg(long)]
    no_smooth: bool,
}

use aidnav_core::offline::setup;

pub fn run(args: &Args) -> Result<ExitCode> {
    estimate(
        &args.job.dataset,
        args.job.config.as_deref(),
        &args.job.output,
        lock_dir(&args.job.output)?,
        !args.no_smooth,
    )?;
    Ok(ExitCode::SUCCESS)
}

/// What `estimate` can write (an earlier run's files that this one does not rewrite are
/// moved aside).
const WRITES: [&str; 4] = [
    "filter.csv",
    "innovations.csv",
    "smoothed.csv",
    "summary.txt",
];

/// Estimate `dataset` into `output` (see [`Args`]), holding `lock` (the directory's).
pub fn estimate(
    dataset: &Path,
    config: Option<&Path>,
    output: &Path,
    lock: DirLock,
    smooth: bool,
) -> Result<()> {
    let mut run = Run::with_lock("estimate", output, lock);
    run.input("dataset", dataset)?;
    if let Some(c) = config {
        run.input("config", c)?;
    }
    run.setting("smooth", smooth);
    let mut reader = super::open_dataset(dataset)?;
    let stored_name = format!("{} (its stored scenario)", dataset.display());
    let s = setup(
        reader
            .header()
            .scenario_toml
            .as_deref()
            .map(|t| (stored_name.as_str(), t)),
        config,
    )?;
    let sensors = reader.header().sensors.clone();
    let long = s.scenario.trajectory.duration > 600.0;
    let mut bars: Option<(String, ProgressBar)> = None;
    let mut progress = |stage: &str, f: f64| {
        if !long {
            return;
        }
        if bars.as_ref().is_none_or(|(s, _)| s != stage) {
            if let Some((_, b)) = &bars {
                b.finish_and_clear();
            }
            let b = ProgressBar::new(1000);
            b.set_style(
                ProgressStyle::with_template(&format!(
                    "{stage:<10} {{bar:40}} {{percent:>3}}% eta {{eta}}"
                ))
                .expect("template"),
            );
            bars = Some((stage.to_owned(), b));
        }
        if let Some((_, b)) = &bars {
            b.set_position((f * 1000.0) as u64);
        }
    };
    let mut next = || reader.next_record();
    let out = aidnav_core::offline::estimate(
        aidnav_core::offline::Input {
            name: dataset.display().to_string(),
            sensors: &sensors,
            next: &mut next,
            progress: &mut progress,
            warn: &mut |w| tracing::warn!("{w}"),
        },
        &s,
        output,
        smooth,
    )?;
    if let Some((_, b)) = &bars {
        b.finish_and_clear();
    }
    super::warn_dataset(dataset, &reader);
    aidnav_core::offline::record_sensor_kinds(&mut run, &out.sensors);
    let mut written = vec!["filter.csv", "innovations.csv", "summary.txt"];
    if out.smoothed_rows > 0 {
        written.push("smoothed.csv");
    }
    let moved = run.finish(&written, &WRITES)?;
    super::moved_aside(&moved)?;
    outln!("{}", out.summary.trim_end());
    if out.smoothed_rows > 0 {
        outln!(
            "wrote {}, {} and {}",
            output.join("filter.csv").display(),
            output.join("smoothed.csv").display(),
            output.join("summary.txt").display()
        );
    } else {
        outln!(
            "wrote {} and {}",
            output.join("filter.csv").display(),
            output.join("summary.txt").display()
        );
    }
    Ok(())
}
