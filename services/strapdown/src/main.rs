//! `aidnav-strapdown`: the strapdown process (also `aidnav service strapdown`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav strapdown process: IMU -> navigation state at IMU rate")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_strapdown::Args,
}

fn main() -> anyhow::Result<()> {
    let stop = aidnav_service_common::install_signal_flag()?;
    let cli = Cli::parse();
    aidnav_service_strapdown::run(&cli.args, stop)?;
    Ok(())
}
