//! `launch [MISSION.toml]`: flies a mission with the vehicle's stages (see the `launch` crate).

use anyhow::{Context, Result};
use clap::Parser;
use launch::report::report;
use launch::supervise::{Options, prepare, run};
use std::path::PathBuf;
use std::time::Duration;

/// The mission shipped with the project: SAR on the thermal model with real validation frames.
const DEFAULT_MISSION: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../missions/default.toml");

/// Starts the camera, detector and planner stages from one mission file, restarts a stage that
/// dies or hangs, and stops them all when the mission ends or on Ctrl-C. Exit code: 0 target
/// found, 1 mission ended without finding it, 2 bad mission or set-up (or a stage's
/// configuration error), 3 interrupted, 4 a required stage failed.
#[derive(Parser)]
#[command(version, about)]
struct Args {
    /// The mission file (default: the shipped missions/default.toml).
    mission: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
    /// Seconds a stage gets to stop after SIGTERM before it is killed.
    #[arg(long, default_value_t = 3.0)]
    grace_s: f64,
    /// Fly nothing: remove what killed stages left of the mission's vehicle in iceoryx2's
    /// files (half-made services, dead nodes), then list what is left (exit 0 when nothing).
    #[arg(long)]
    clean: bool,
}

fn main() {
    transport::init_logging();
    let _launch = tracing::info_span!("launch").entered();
    let code = match fly() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("[launch] error: {e:#}");
            2
        }
    };
    std::process::exit(code);
}

fn fly() -> Result<i32> {
    let args = Args::parse();
    if !(args.grace_s.is_finite() && args.grace_s > 0.0) {
        anyhow::bail!(
            "--grace-s must be a positive number of seconds, got {}",
            args.grace_s
        );
    }
    let path = args
        .mission
        .unwrap_or_else(|| PathBuf::from(DEFAULT_MISSION));
    if args.clean {
        return clean(&path);
    }
    let prepared = prepare(&path).with_context(|| format!("mission {}", path.display()))?;
    let simulated = prepared.mission.camera.source == mission::CameraSource::Sim
        && prepared.mission.autopilot.is_none();
    let started = std::time::Instant::now();
    let outcome = run(
        prepared,
        &Options {
            progress: !args.no_progress,
            grace: Duration::from_secs_f64(args.grace_s),
        },
    )?;
    let wall = started.elapsed().as_secs_f64();
    print!("{}", report(&outcome, wall, simulated));
    Ok(outcome.exit_code())
}

/// `launch --clean MISSION`: under the vehicle's lock (refused while a launch flies it), removes
/// its half-made services and dead nodes and prints what iceoryx2 still keeps of it.
fn clean(path: &std::path::Path) -> Result<i32> {
    let mission = mission::MissionFile::load(path)?;
    let vehicle = &mission.vehicle;
    let holder = format!("launch --clean, pid {}", std::process::id());
    let _lock = transport::lock::take(
        &launch::lock::vehicle_lock_path(vehicle),
        &format!("vehicle {vehicle}"),
        &holder,
        transport::lock::Wait::No,
    )?;
    let live = transport::live_nodes(vehicle)?;
    if !live.is_empty() {
        anyhow::bail!(
            "vehicle {vehicle} has live stages ({}): stop them first",
            live.join(", ")
        );
    }
    launch::supervise::clean_vehicle(vehicle)?;
    let left = transport::repair::leftovers(vehicle)?;
    if left.is_empty() {
        println!("vehicle {vehicle}: nothing left in iceoryx2's files");
        return Ok(0);
    }
    for (service, state) in &left.services {
        println!("vehicle {vehicle}: service {service} {}", state.describe());
    }
    for (node, state) in &left.nodes {
        println!("vehicle {vehicle}: node {node} {state}");
    }
    Ok(1)
}
