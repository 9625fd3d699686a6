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
    match run(&args.mission)
        .with_context(|| format!("planner stage for mission {}", args.mission.display()))?
    {
        StageExit::MissionOver => tracing::info!("mission over, result written"),
        StageExit::Stopped => tracing::info!("stopped before the mission ended"),
    }
    Ok(())
}
