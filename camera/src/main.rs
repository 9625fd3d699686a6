//! `camera-stage --mission FILE`: the camera stage of the search drone. Reads the mission
//! file's camera, area and world, then publishes a frame for every waypoint until SIGINT or
//! SIGTERM.

use anyhow::Context;
use camera::{Camera, node};
use clap::Parser;
use mission::MissionFile;
use std::path::PathBuf;

/// Command line of the camera stage.
#[derive(Debug, Parser)]
#[command(about = "The camera stage: a frame per waypoint over iceoryx2 shared memory")]
struct Args {
    /// The mission file (TOML).
    #[arg(long)]
    mission: PathBuf,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    transport::init_logging();
    let _stage = tracing::info_span!("camera").entered();
    // A bad mission file or frames folder stays bad: launch is told not to restart.
    let mission = MissionFile::load(&args.mission)
        .context("cannot start the camera stage")
        .unwrap_or_else(|e| transport::exit_on_configuration_error(&e));
    let camera = Camera::from_mission(&mission)
        .context("cannot set up the camera")
        .unwrap_or_else(|e| transport::exit_on_configuration_error(&e));
    let flight = match mission.autopilot {
        Some(_) => node::Flight::Autopilot,
        None => node::Flight::Simulated,
    };
    let stop = transport::stop_flag().context("cannot install the stop handler")?;
    match node::run(&mission.vehicle, camera, flight, stop) {
        Err(e) if e.is_configuration() => {
            transport::exit_on_configuration_error(&anyhow::Error::new(e).context("camera stage"))
        }
        ran => ran.context("camera stage failed")?,
    };
    Ok(())
}
