//! `planner-stage --mission FILE`: the planner stage of the vehicle (see `planner::node`).

use anyhow::{Context, Result};
use clap::Parser;
use planner::node::{StageExit, run};
use std::path::PathBuf;

/// Runs the planner on live detections over iceoryx2 until the mission ends.
#[derive(Parser)]
#[command(version, about)]
struct Args {
    /// The mission file.
    #[arg(long)]
    mission: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    transport::init_logging();
    let _stage = tracing::info_span!("planner").entered();
    let ran = match run(&args.mission) {
        // A bad mission, a foreign or corrupt journal, an output folder it may not write:
        // a restart would meet the same error, so launch is told not to restart.
        Err(e) if e.is_configuration() => {
            transport::exit_on_configuration_error(&anyhow::Error::new(e).context(format!(
                "planner stage for mission {}",
                args.mission.display()
            )))
        }
        ran => ran,
    };
    match ran.with_context(|| format!("planner stage for mission {}", args.mission.display()))? {
        StageExit::MissionOver => tracing::info!("mission over, result written"),
        StageExit::Stopped => tracing::info!("stopped before the mission ended"),
    }
    Ok(())
}
