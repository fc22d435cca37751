//! `aidnav report`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};

use crate::report::{Options, write_report};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// An estimate output directory (filter.csv, and smoothed.csv, truth.csv,
    /// innovations.csv, dataset.mcap where present).
    dir: PathBuf,
    /// Red when the horizontal sigma (smoothed, else filtered) exceeds this anywhere [m].
    #[arg(long)]
    max_horizontal_sigma_m: Option<f64>,
    /// Red when the gate rejects more than this percentage of a sensor's measurements, or the
    /// estimator refuses more (late, future-stamped, unusable where they are; not those
    /// before the estimate's start). A sensor with none used is red whatever the limit.
    #[arg(long, default_value_t = 100.0 * crate::report::DEFAULT_MAX_REJECTION_RATE)]
    max_rejection_percent: f64,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if args
        .max_horizontal_sigma_m
        .is_some_and(|m| m.is_nan() || m <= 0.0)
    {
        bail!("--max-horizontal-sigma-m must be positive");
    }
    if !(0.0..=100.0).contains(&args.max_rejection_percent) {
        bail!("--max-rejection-percent must be within 0..=100");
    }
    let o = Options {
        max_horizontal_sigma_m: args.max_horizontal_sigma_m,
        max_rejection_rate: args.max_rejection_percent / 100.0,
    };
    let v = write_report(&args.dir, &o, None)?;
    show(&args.dir, &v)?;
    Ok(ExitCode::SUCCESS)
}

/// Print what the report of `dir` found: its notes, what it moved aside, its verdict.
pub fn show(dir: &std::path::Path, v: &crate::report::Verdict) -> Result<()> {
    for n in &v.notes {
        tracing::warn!("{n}");
    }
    super::moved_aside(&v.moved)?;
    outln!(
        "wrote {} ({} plots)",
        dir.join("report.html").display(),
        v.plots
    );
    if v.ok {
        outln!("verdict: GREEN");
    } else {
        outln!("verdict: RED");
        for r in &v.reasons {
            outln!("  {r}");
        }
    }
    Ok(())
}
