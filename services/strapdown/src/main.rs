//! `aidnav-strapdown`: the strapdown process (also `aidnav service strapdown`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "aidnav strapdown process (see aidnav service strapdown --help)")]
struct Cli {
    #[command(flatten)]
    args: aidnav_service_strapdown::Args,
    /// Log filter (a tracing filter: info, debug, ...); default RUST_LOG, else info.
    #[arg(long)]
    log: Option<String>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    aidnav_service_common::service_main("strapdown", &cli.args.common, cli.log.as_deref(), |stop| {
        aidnav_service_strapdown::run(&cli.args, stop)
    })
}
