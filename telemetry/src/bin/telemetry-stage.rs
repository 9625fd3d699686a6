//! `telemetry-stage --mission FILE`: the vehicle's bridge to the ground over zenoh (see the
//! `telemetry` crate's `node` module). Started by `launch` when the mission has
//! `[stages.telemetry]`.

use anyhow::Context;
use clap::Parser;
use std::path::PathBuf;

/// Bridges the vehicle's topics to zenoh and the ground's commands to the planner.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// The mission file.
    #[arg(long)]
    mission: PathBuf,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    transport::init_logging();
    let _stage = tracing::info_span!("telemetry").entered();
    let context = || format!("telemetry stage for {}", args.mission.display());
    match telemetry::node::run(&args.mission) {
        // A restart would meet the same error: launch is told not to restart.
        Err(e) if e.is_configuration() => {
            transport::exit_on_configuration_error(&anyhow::Error::new(e).context(context()))
        }
        ran => ran.with_context(context),
    }
}
