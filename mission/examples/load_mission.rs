//! Loading a mission file: the shipped default (`missions/default.toml`, the one
//! `scripts/run.sh` flies) is read, checked section by section and turned into the search grid;
//! then two broken copies show the errors `launch` would print, naming the bad key.
//!
//! `cargo run -p mission --example load_mission [-- MISSION.toml]`

use mission::MissionFile;
use mission::grid::start_cell;
use std::path::{Path, PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .map_or_else(|| repo().join("missions/default.toml"), PathBuf::from);
    // `load` reads, parses, resolves relative paths against the file's folder and checks
    // every value (including that the model and frame folders exist).
    let mission = MissionFile::load(&path)?;
    let grid = mission.grid()?;
    let start = start_cell(&grid);
    let (x, y) = grid.centre(start);
    println!("mission {}: vehicle {:?}", path.display(), mission.vehicle);
    println!(
        "  area {} m x {} m at {} m: grid {} x {} = {} cells of {:.1} x {:.1} m",
        mission.area.width_m,
        mission.area.height_m,
        mission.area.altitude_m,
        grid.cols,
        grid.rows,
        grid.len(),
        grid.cell_w,
        grid.cell_h
    );
    println!("  start cell {start} at ({x:.1} m, {y:.1} m)");
    if let Some((lat, lon)) = grid.to_geo(x, y) {
        println!("  which is {lat:.6}°, {lon:.6}°");
    }
    println!(
        "  planner {}, stages {:?}",
        mission.planner.kind.name(),
        mission.stage_names()
    );

    // Broken copies, parsed as if they lay where the original does (same relative paths).
    let text = std::fs::read_to_string(&path)?;
    let broken = [
        (
            "a bad value",
            text.replace("hover_s = 3.0", "hover_s = -1.0"),
        ),
        (
            "an unknown key",
            text.replace("hover_s = 3.0", "hover_secs = 3.0"),
        ),
    ];
    for (what, copy) in broken {
        if copy == text {
            println!("(this mission has no `hover_s = 3.0` line to break)");
            continue;
        }
        match MissionFile::parse(&copy, &path) {
            Ok(_) => return Err(format!("a copy with {what} was accepted").into()),
            Err(e) => println!("with {what}: {e}"),
        }
    }
    Ok(())
}

/// The workspace root (the folder above this crate).
fn repo() -> &'static Path {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest)
}
