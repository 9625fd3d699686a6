//! `detector-stage --mission FILE`: the detector stage process. Receives the camera's frames over
//! iceoryx2 shared memory, classifies each whole frame in tiles and publishes one detection per
//! frame; stops on SIGINT or SIGTERM.

use anyhow::{Context, Result};
use clap::Parser;
use detector::node::{NodeConfig, Stage};
use mission::MissionFile;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    version,
    about = "The detector stage: frames in, one detection per frame out"
)]
struct Cli {
    /// The mission file (TOML); the stage reads `vehicle`, `camera` and `detector` from it.
    #[arg(long)]
    mission: PathBuf,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    transport::init_logging();
    let _stage = tracing::info_span!("detector").entered();
    // A bad mission file or detector section stays bad: launch is told not to restart.
    let mission = MissionFile::load(&cli.mission)
        .with_context(|| format!("loading mission {}", cli.mission.display()))
        .unwrap_or_else(|e| transport::exit_on_configuration_error(&e));
    let config = NodeConfig::from_mission(&mission)
        .context("reading the detector settings")
        .unwrap_or_else(|e| transport::exit_on_configuration_error(&e));
    let stop = transport::stop_flag().context("installing the stop handler")?;
    let mut stage = match Stage::open(&config) {
        Err(e) if e.is_configuration() => transport::exit_on_configuration_error(
            &anyhow::Error::new(e).context("opening the detector's services"),
        ),
        opened => {
            opened.with_context(|| format!("starting with model {}", config.model.display()))?
        }
    };
    tracing::info!("ready: {}", stage.describe());
    let stats = match stage.run(&stop) {
        Err(e) if e.is_configuration() => {
            transport::exit_on_configuration_error(&anyhow::Error::new(e).context("serving frames"))
        }
        ran => ran.context("serving frames")?,
    };
    tracing::info!(
        "stopped: {} frames received, {} refused, {} detections ({} positive)",
        stats.received,
        stats.refused,
        stats.published,
        stats.positive
    );
    Ok(())
}
