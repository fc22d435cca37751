//! `aidnav service <name>`: run one real-time process in this process (the same as its own
//! binary, `aidnav-<name>`).

use std::process::ExitCode;

use aidnav_service_common::service_main;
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
    /// Run the Kalman filter on the IMU and aiding streams; publish corrections and the filter
    /// status.
    Aiding(aidnav_service_aiding::Args),
    /// Archive every stream to MCAP segments; after the mission run the filter and the RTS
    /// smoother over the archive.
    Smoother(aidnav_service_smoother::Args),
    /// Serve the navigation state, sigmas, innovations and status to Foxglove over its
    /// WebSocket protocol (the live view).
    Foxglove(aidnav_service_foxglove::Args),
    /// Benchmark peer: answer every IMU sample with a navigation state at once, without any
    /// navigation math (the raw iceoryx2 hop the strapdown's latency is compared with).
    #[command(hide = true)]
    Echo(aidnav_service_common::CommonArgs),
}

pub fn run(args: &Args, log: Option<&str>) -> ExitCode {
    match &args.which {
        Which::Simulator(a) => service_main("simulator", &a.common, log, |stop| {
            aidnav_service_simulator::run(a, stop)
        }),
        Which::Strapdown(a) => service_main("strapdown", &a.common, log, |stop| {
            aidnav_service_strapdown::run(a, stop)
        }),
        Which::Aiding(a) => service_main("aiding", &a.mission.common, log, |stop| {
            aidnav_service_aiding::run(a, stop)
        }),
        Which::Smoother(a) => service_main("smoother", &a.mission.common, log, |stop| {
            aidnav_service_smoother::run(a, stop)
        }),
        Which::Foxglove(a) => service_main("foxglove", &a.common, log, |stop| {
            aidnav_service_foxglove::run(a, stop)
        }),
        Which::Echo(a) => service_main("echo", a, log, |stop| echo(a, stop)),
    }
}

fn echo(
    args: &aidnav_service_common::CommonArgs,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<u64> {
    use aidnav_ipc as m;
    let ctx = aidnav_service_common::Ctx::new("echo", args, stop)?;
    let mut imu = ctx.subscriber::<m::ImuSample>()?;
    let mut nav = ctx.publisher::<m::NavigationState>()?;
    let mut waiter = ctx.waiter(m::Wake::Strapdown)?;
    let mut cadence = aidnav_service_common::Cadence::default();
    let mut n = 0;
    while !ctx.stopping() {
        waiter.wait(std::time::Duration::from_millis(20));
        nav.update_connections();
        while let Some(r) = imu.receive()? {
            cadence.arrived(std::time::Instant::now());
            let (seq, sent) = (r.header.seq, r.sent_ns);
            drop(r);
            nav.send_with(|n| {
                n.imu_seq = seq;
                n.imu_sent_ns = sent;
                n.imu_received_ns = aidnav_service_common::monotonic_ns();
                n.published_ns = n.imu_received_ns;
            })?;
            n += 1;
        }
        waiter.expect(cadence.next());
    }
    Ok(n)
}
