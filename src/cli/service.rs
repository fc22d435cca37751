//! `aidnav service <name>`: run one real-time process in this process (the same as its own
//! binary, `aidnav-<name>`).

use std::process::ExitCode;

use anyhow::Result;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Debug, clap::Subcommand)]
enum Which {
    /// Publish a scenario's IMU, aiding and truth streams (real time, N times faster, or in
    /// lock-step with the pipeline).
    Simulator(aidnav_service_simulator::Args),
    /// Integrate the IMU stream with the navigation equations; publish the navigation state at
    /// IMU rate; apply the filter's corrections (also late ones).
    Strapdown(aidnav_service_strapdown::Args),
    /// Run the Kalman filter on the aiding streams against the navigation states; publish
    /// corrections and the filter status.
    Aiding(aidnav_service_aiding::Args),
    /// Archive every stream to MCAP segments; after the mission run the filter and the RTS
    /// smoother over the archive.
    Smoother(aidnav_service_smoother::Args),
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let stop = aidnav_service_common::install_signal_flag()?;
    match &args.which {
        Which::Simulator(a) => drop(aidnav_service_simulator::run(a, stop)?),
        Which::Strapdown(a) => drop(aidnav_service_strapdown::run(a, stop)?),
        Which::Aiding(a) => drop(aidnav_service_aiding::run(a, stop)?),
        Which::Smoother(a) => drop(aidnav_service_smoother::run(a, stop)?),
    }
    Ok(ExitCode::SUCCESS)
}
