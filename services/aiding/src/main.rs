//! `aidnav-aiding`: the aiding process (also `aidnav service aiding`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav aiding process: Kalman filter on the aiding streams")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_aiding::Args,
}

fn main() -> anyhow::Result<()> {
    let stop = aidnav_service_common::install_signal_flag()?;
    let cli = Cli::parse();
    aidnav_service_aiding::run(&cli.args, stop)?;
    Ok(())
}
