//! The gain-rate planner's first decisions on the shipped default mission: the grid and the
//! prior come from the mission file (`mission` crate, `planner::setup`), the sensor model from
//! the model card's rates, and after each look the belief is updated as if nothing was seen
//! (the paper's update, eq. `updateprob`), so every decision sees the map the one before left.
//!
//! `cargo run -p planner --example first_waypoints [-- MISSION.toml]`

use mission::MissionFile;
use mission::grid::start_cell;
use planner::belief::SensorModel;
use planner::planners::{PlannerKind, SearchState};
use planner::setup;
use std::path::{Path, PathBuf};

const LOOKS: usize = 8;

fn main() -> anyhow::Result<()> {
    let path = std::env::args()
        .nth(1)
        .map_or_else(|| repo().join("missions/default.toml"), PathBuf::from);
    let mission = MissionFile::load(&path)?;
    let grid = mission.grid()?;
    let prior = setup::prior(&mission, &grid)?;
    let card = setup::card_rates(&mission.detector.model)?;
    let sensor = SensorModel::new(card.e_d, card.e_f)?;
    let kinematics = setup::params(&mission).kinematics;

    let kind = PlannerKind::gain_rate();
    let mut belief = kind.belief(&grid, &prior, sensor)?;
    let mut current = start_cell(&grid);
    let mut planner = kind.build(&grid, &belief, current)?;
    println!(
        "{} on {} x {} cells, e_d {:.3}, e_f {:.3}, {} m/s, {} s hover; start at cell {current}",
        planner.name(),
        grid.cols,
        grid.rows,
        sensor.e_d,
        sensor.e_f,
        kinematics.speed_mps,
        kinematics.hover_s
    );

    let mut clock_s = 0.0;
    for look in 1..=LOOKS {
        let state = SearchState {
            claimed: &[],
            grid: &grid,
            belief: &belief,
            current,
            kinematics,
        };
        let next = planner.next_cell(&state);
        let p = belief.p(next);
        clock_s += kinematics.travel_s(&grid, current, next) + kinematics.hover_s;
        let (col, row) = grid.col_row(next);
        let (x, y) = grid.centre(next);
        println!(
            "look {look}: cell {next} (column {col}, row {row}) at ({x:.0} m, {y:.0} m), p {p:.2e}, t {clock_s:.0} s"
        );
        belief.observe_nothing(next);
        current = next;
    }
    Ok(())
}

/// The workspace root (the folder above this crate).
fn repo() -> &'static Path {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest)
}
