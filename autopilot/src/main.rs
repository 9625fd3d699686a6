//! `autopilot-stage --mission FILE`: the autopilot stage of the vehicle (see `autopilot::node`):
//! the planner's waypoints to the flight controller over MAVLink 2, its state back over
//! iceoryx2, until SIGINT or SIGTERM.

use anyhow::Context;
use clap::Parser;
use mission::MissionFile;
use std::path::PathBuf;

/// Command line of the autopilot stage.
#[derive(Debug, Parser)]
#[command(about = "The autopilot stage: waypoints to the flight controller over MAVLink 2")]
struct Args {
    /// The mission file (TOML).
    #[arg(long)]
    mission: PathBuf,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    transport::init_logging();
    let _stage = tracing::info_span!("autopilot").entered();
    // A bad mission file or an address that cannot be opened stays bad: launch is told not to
    // restart.
    let mission = MissionFile::load(&args.mission)
        .context("cannot start the autopilot stage")
        .unwrap_or_else(|e| transport::exit_on_configuration_error(&e));
    let stop = transport::stop_flag().context("cannot install the stop handler")?;
    match autopilot::node::run(&mission, stop) {
        Err(e) if e.is_configuration() => transport::exit_on_configuration_error(
            &anyhow::Error::new(e).context("autopilot stage"),
        ),
        ran => {
            ran.context("autopilot stage failed")?;
        }
    }
    Ok(())
}
