//! `aidnav-smoother`: the archiver and after-mission smoother (also `aidnav service smoother`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav smoother process: archive every stream, smooth after the mission")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_smoother::Args,
}

fn main() -> anyhow::Result<()> {
    let stop = aidnav_service_common::install_signal_flag()?;
    let cli = Cli::parse();
    aidnav_service_smoother::run(&cli.args, stop)?;
    Ok(())
}
