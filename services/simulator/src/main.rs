//! `aidnav-simulator`: the simulator process (also `aidnav service simulator`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav simulator process: synthetic IMU, aiding and truth streams")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_simulator::Args,
}

fn main() -> anyhow::Result<()> {
    let stop = aidnav_service_common::install_signal_flag()?;
    let cli = Cli::parse();
    aidnav_service_simulator::run(&cli.args, stop)?;
    Ok(())
}
