//! `aidnav pipeline`: simulate, estimate, report.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file or ready-made scenario name (the chain: simulate, estimate with the
    /// smoother, report).
    #[arg(default_value = "auv-survey")]
    scenario: String,
    /// Output directory.
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let loaded = super::simulate::load(&args.scenario)?;
    // One hold on the directory for the three steps: a run that got in between would have
    // left the directory holding its dataset under this pipeline's estimate and report.
    let lock = aidnav_core::manifest::lock_dir(&args.output)?;
    let summary = super::simulate::write_dataset(
        &loaded,
        &args.scenario,
        &[],
        &args.output,
        lock.clone(),
        true,
    )?;
    outln!(
        "simulated {}: {:.1} s, {} IMU samples, {} measurements",
        loaded.scenario.name,
        loaded.scenario.trajectory.duration,
        summary.imu_samples,
        summary.measurements.iter().sum::<u64>()
    );
    // The estimator reads the dataset just written, with the scenario's own [estimator] table
    // (from the file, when `load` took one: its sensor files are found beside it).
    let config = std::path::Path::new(&args.scenario);
    let config = (config.is_file()).then_some(config);
    super::estimate::estimate(
        &args.output.join("dataset.mcap"),
        config,
        &args.output,
        lock.clone(),
        true,
    )?;
    // The report, with the `report` command's default limits (it had been left out).
    let v =
        crate::report::write_report(&args.output, &crate::report::Options::default(), Some(lock))?;
    super::report::show(&args.output, &v)?;
    Ok(ExitCode::SUCCESS)
}
