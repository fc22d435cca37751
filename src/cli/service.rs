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
    /// Benchmark peer: answer every IMU sample with a navigation state at once, without any
    /// navigation math (the raw iceoryx2 hop the strapdown's latency is compared with).
    #[command(hide = true)]
    Echo(aidnav_service_common::CommonArgs),
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let stop = aidnav_service_common::install_signal_flag()?;
    match &args.which {
        Which::Simulator(a) => {
            aidnav_service_simulator::run(a, stop)?;
        }
        Which::Strapdown(a) => {
            aidnav_service_strapdown::run(a, stop)?;
        }
        Which::Aiding(a) => {
            aidnav_service_aiding::run(a, stop)?;
        }
        Which::Smoother(a) => {
            aidnav_service_smoother::run(a, stop)?;
        }
        Which::Echo(a) => echo(a, stop)?,
    }
    Ok(ExitCode::SUCCESS)
}

fn echo(
    args: &aidnav_service_common::CommonArgs,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<()> {
    use aidnav_ipc as m;
    let ctx = aidnav_service_common::Ctx::new("echo", args, stop)?;
    let mut imu = ctx.subscriber::<m::ImuSample>()?;
    let mut nav = ctx.publisher::<m::NavigationState>()?;
    let waiter = ctx.waiter(m::Wake::Strapdown)?;
    while !ctx.stopping() {
        waiter.wait(std::time::Duration::from_millis(20));
        nav.update_connections();
        while let Some(r) = imu.receive()? {
            let n = m::NavigationState {
                imu_seq: r.msg.header.seq,
                imu_received_ns: aidnav_service_common::monotonic_ns(),
                ..Default::default()
            };
            nav.send(n)?;
        }
    }
    Ok(())
}
