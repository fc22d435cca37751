//! `aidnav-aiding`: the aiding process (also `aidnav service aiding`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav aiding process (see aidnav service aiding --help)")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_aiding::Args,
    /// Log filter (a tracing filter: info, debug, ...); default RUST_LOG, else info.
    #[arg(long)]
    log: Option<String>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    aidnav_service_common::service_main("aiding", &cli.args.common, cli.log.as_deref(), |stop| {
        aidnav_service_aiding::run(&cli.args, stop)
    })
}
