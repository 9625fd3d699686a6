//! Where the gain-rate planner loses time against the detection-time floor: flies both on the
//! same missions (common random numbers) and splits the ratio of mean times into looks, time
//! per look, the flight from the start corner and the kinds of move.
//!
//! `cargo run --release -p study --example gap -- --scenario paper-gmm --missions 2000`

use anyhow::{Context, Result, bail};
use clap::Parser;
use mission::grid::{CellId, Grid};
use planner::planners::PlannerKind;
use rayon::prelude::*;
use std::collections::HashSet;
use study::scenario::{self, Scenario};

/// Command-line options.
#[derive(Parser)]
struct Args {
    /// Built-in scenario.
    #[arg(long, default_value = "paper-gmm")]
    scenario: String,
    /// Missions to fly.
    #[arg(long, default_value_t = 1000)]
    missions: u64,
    /// Study seed (the same as `planner bench --seed`).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Mixture components per prior, instead of the scenario's (1 isolates the walk in a bump).
    #[arg(long)]
    components: Option<usize>,
}

/// Kinds of move between two photographed cells.
const KINDS: [&str; 4] = ["vertical", "horizontal", "diagonal", "jump"];

/// Where a jump (a flight longer than one cell) goes.
const JUMP_TO: [&str; 3] = [
    "a cell already seen",
    "an unseen cell next to a seen one",
    "fresh ground",
];

/// A jump over more king moves than this counts as long: it leaves the bump or crosses it.
const LONG_JUMP_CELLS: usize = 8;

/// One mission flown by the floor and by gain-rate.
#[derive(Default)]
struct Mission {
    floor_s: f64,
    floor_looks: f64,
    planner_s: f64,
    planner_looks: f64,
    first_flight_s: f64,
    moves: [f64; 4],
    flight_s: [f64; 4],
    jump_s: [f64; 3],
    /// The part of `jump_s` spent on jumps over more than `LONG_JUMP_CELLS` cells.
    long_jump_s: [f64; 3],
}

fn move_kind(grid: &Grid, a: CellId, b: CellId) -> usize {
    let ((ac, ar), (bc, br)) = (grid.col_row(a), grid.col_row(b));
    match (ac.abs_diff(bc), ar.abs_diff(br)) {
        (0, 1) => 0,
        (1, 0) => 1,
        (1, 1) => 2,
        _ => 3,
    }
}

fn fly(scenario: &Scenario, grid: &Grid, seed: u64, index: u64) -> Result<Mission> {
    let draw = scenario::draw_mission(scenario, grid, seed, index, None)?;
    let floor = scenario::fly_floor(scenario, grid, &draw)?;
    let mut path = vec![mission::grid::start_cell(grid)];
    let planned = scenario::fly(
        scenario,
        grid,
        &draw,
        &PlannerKind::gain_rate(),
        Some(&mut path),
    )?;
    let speed = scenario.kinematics.speed_mps;
    let mut m = Mission {
        floor_s: floor.time_s,
        floor_looks: floor.looks as f64,
        planner_s: planned.time_s,
        planner_looks: planned.looks as f64,
        first_flight_s: grid.distance(path[0], path[1]) / speed,
        ..Mission::default()
    };
    let mut seen = HashSet::from([path[0]]);
    for step in path.windows(2).skip(1) {
        let (from, to) = (step[0], step[1]);
        let kind = move_kind(grid, from, to);
        let flight = grid.distance(from, to) / speed;
        m.moves[kind] += 1.0;
        m.flight_s[kind] += flight;
        if kind == 3 {
            let next_to_seen = (-1..=1)
                .flat_map(|dc| (-1..=1).map(move |dr| (dc, dr)))
                .filter_map(|(dc, dr)| grid.offset(to, dc, dr))
                .any(|n| n != to && seen.contains(&n));
            let to_kind = if seen.contains(&to) {
                0
            } else if next_to_seen {
                1
            } else {
                2
            };
            m.jump_s[to_kind] += flight;
            if grid.king_moves(from, to) > LONG_JUMP_CELLS {
                m.long_jump_s[to_kind] += flight;
            }
        }
        seen.insert(to);
    }
    Ok(m)
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.missions == 0 {
        bail!("--missions must be at least 1");
    }
    if args.components == Some(0) {
        bail!("--components must be at least 1");
    }
    let mut scenario = Scenario::by_name(&args.scenario)?;
    if let Some(k) = args.components {
        scenario.mixture.components = k;
    }
    let grid = scenario.grid()?;
    let missions: Vec<Mission> = (0..args.missions)
        .into_par_iter()
        .map(|i| fly(&scenario, &grid, args.seed, i).with_context(|| format!("mission {i}")))
        .collect::<Result<_>>()?;
    let n = missions.len() as f64;
    let sum = |f: &dyn Fn(&Mission) -> f64| missions.iter().map(f).sum::<f64>();
    let (floor_s, planner_s) = (sum(&|m| m.floor_s), sum(&|m| m.planner_s));
    let (floor_looks, planner_looks) = (sum(&|m| m.floor_looks), sum(&|m| m.planner_looks));
    let ratio = planner_s / floor_s;
    // Standard error of a ratio of means, by the delta method on the paired differences.
    let spread = missions
        .iter()
        .map(|m| (m.planner_s - ratio * m.floor_s).powi(2))
        .sum::<f64>()
        / n;
    let se = spread.sqrt() / n.sqrt() / (floor_s / n);
    println!(
        "{} missions of {}{}: gain-rate / floor = {ratio:.4} (SE {se:.4})",
        missions.len(),
        scenario.name,
        args.components
            .map_or(String::new(), |k| format!(" with {k}-component priors")),
    );
    println!(
        "  looks {:.4} of the floor's; time per look {:.3} s against {:.3} s",
        planner_looks / floor_looks,
        planner_s / planner_looks,
        floor_s / floor_looks
    );
    let first = sum(&|m| m.first_flight_s);
    println!(
        "  flight from the start corner: {:.1} s per mission, {:.3} s per look; ratio without it {:.4}",
        first / n,
        first / planner_looks,
        (planner_s - first) / floor_s
    );
    let moves: f64 = (0..4).map(|k| sum(&|m| m.moves[k])).sum();
    for (k, name) in KINDS.iter().enumerate() {
        let count = sum(&|m| m.moves[k]);
        let flight = sum(&|m| m.flight_s[k]);
        println!(
            "  {name:>10} moves after the first flight: {:5.1} %, {:.2} s each, {:.3} s per look",
            100.0 * count / moves,
            flight / count.max(1.0),
            flight / planner_looks
        );
    }
    for (k, name) in JUMP_TO.iter().enumerate() {
        println!(
            "  jumps to {name}: {:.3} s per look, {:.3} s of it over more than {LONG_JUMP_CELLS} cells",
            sum(&|m| m.jump_s[k]) / planner_looks,
            sum(&|m| m.long_jump_s[k]) / planner_looks
        );
    }
    let mut by_floor: Vec<&Mission> = missions.iter().collect();
    by_floor.sort_by(|a, b| a.floor_s.total_cmp(&b.floor_s));
    let tenth = (by_floor.len() / 10).max(1);
    println!(
        "  by decile of the floor's time: ratio, share of the excess time, looks ratio, time per look"
    );
    let excess = planner_s - floor_s;
    for (d, chunk) in by_floor.chunks(tenth).take(10).enumerate() {
        let f: f64 = chunk.iter().map(|m| m.floor_s).sum();
        let g: f64 = chunk.iter().map(|m| m.planner_s).sum();
        let fl: f64 = chunk.iter().map(|m| m.floor_looks).sum();
        let gl: f64 = chunk.iter().map(|m| m.planner_looks).sum();
        println!(
            "    {:>2}: floor {:8.0} s  ratio {:.3}  excess {:5.1} %  looks {:.3}  {:.2} s/look against {:.2}",
            d + 1,
            f / chunk.len() as f64,
            g / f,
            100.0 * (g - f) / excess,
            gl / fl,
            g / gl,
            f / fl
        );
    }
    Ok(())
}
