//! `planner bench --vehicles N,…`: the fleet study's table, JSON and figure.

use crate::{fmt_ratio, plot, progress, write_json};
use anyhow::{Context, Result, bail};
use planner::planners::PlannerKind;
use serde_json::{Value, json};
use std::time::Instant;
use study::fleet::{FleetMode, FleetRun, run_fleet_scenario};
use study::scenario::{PairedRatio, PlannerSummary, Scenario};
use study::sim::MissionOutcome;

/// Runs the fleet study on every scenario: prints its table, writes the JSON and the figures
/// when asked.
pub fn run(
    args: &crate::BenchArgs,
    scenarios: &[Scenario],
    planners: &[PlannerKind],
    json_file: Option<std::fs::File>,
) -> Result<()> {
    let kind = match planners {
        [one @ PlannerKind::GainRate { .. }] => one.clone(),
        _ if args.planners.is_empty() => PlannerKind::gain_rate(),
        _ => bail!(
            "--vehicles flies the gain-rate planner (its fleet form plans around the others' claims); \
             leave out --planner or give --planner gain-rate"
        ),
    };
    if args.vehicles.contains(&0) {
        bail!("--vehicles: a fleet has at least 1 vehicle");
    }
    let mut json_scenarios = serde_json::Map::new();
    for scenario in scenarios {
        let bar = progress(args.missions, &scenario.name);
        let started = Instant::now();
        let run = run_fleet_scenario(
            scenario,
            &kind,
            &args.vehicles,
            args.missions,
            args.seed,
            &|| bar.inc(1),
        )
        .with_context(|| format!("fleet study on scenario {}", scenario.name))?;
        let secs = started.elapsed().as_secs_f64();
        bar.finish_and_clear();
        let rows = rows(&run, scenario.time_limit_s)?;
        print_table(scenario, &rows, args.missions, secs);
        if let Some(dir) = &args.plot {
            let file = dir.join(format!("{}-fleet.png", scenario.name));
            plot::fleet(
                &file,
                &format!("{}: fleet of N, {} missions", scenario.name, args.missions),
                &plot_lines(&rows),
            )?;
            eprintln!("wrote {}", file.display());
        }
        let entries: Vec<Value> = rows
            .iter()
            .map(|r| {
                json!({
                    "vehicles": r.vehicles,
                    "mode": r.mode,
                    "summary": r.summary,
                    "ratio_to_one_vehicle": r.to_one,
                    "ratio_to_fleet_floor": r.to_floor,
                })
            })
            .collect();
        json_scenarios.insert(
            scenario.name.clone(),
            json!({ "parameters": scenario, "planner": kind.name(), "rows": entries, "wall_s": secs }),
        );
    }
    if let (Some(path), Some(mut file)) = (&args.json, json_file) {
        let doc = json!({
            "seed": args.seed,
            "missions": args.missions,
            "vehicles": args.vehicles,
            "scenarios": json_scenarios,
        });
        write_json(path, &mut file, &doc)?;
    }
    Ok(())
}

/// One row of the fleet table.
struct Row {
    vehicles: usize,
    /// A fleet mode, or "floor".
    mode: &'static str,
    summary: PlannerSummary,
    /// Paired with one vehicle on the same missions.
    to_one: Option<PairedRatio>,
    /// Paired with the fleet floor of the same size.
    to_floor: Option<PairedRatio>,
}

fn rows(run: &FleetRun, time_limit_s: f64) -> Result<Vec<Row>> {
    let one = run
        .outcomes_of(1, FleetMode::Coordinated)
        .context("the fleet study always flies one vehicle")?;
    let mut out = Vec::new();
    for (n, floor) in &run.floors {
        let row = |mode, outcomes: &[MissionOutcome]| Row {
            vehicles: *n,
            mode,
            summary: PlannerSummary::from_outcomes(outcomes, time_limit_s),
            to_one: PairedRatio::new(outcomes, one),
            to_floor: PairedRatio::new(outcomes, floor),
        };
        for mode in FleetMode::ALL {
            if *n == 1 && mode != FleetMode::Coordinated {
                continue;
            }
            if let Some(outcomes) = run.outcomes_of(*n, mode) {
                out.push(row(
                    if *n == 1 { "one vehicle" } else { mode.name() },
                    outcomes,
                ));
            }
        }
        out.push(row("floor", floor));
    }
    Ok(out)
}

fn print_table(scenario: &Scenario, rows: &[Row], missions: usize, secs: f64) {
    println!(
        "\n== {} : fleet study, gain-rate planner, {missions} missions, {secs:.1} s",
        scenario.name
    );
    println!(
        "   every vehicle starts at the launch cell; mean: over found missions; energy: mean per vehicle by the find"
    );
    println!(
        "   /one, /floor: ratio of mean times to one vehicle's and to the fleet floor of that size, over the missions both found (± standard error, [n] when not all)"
    );
    println!(
        "   {:>3} {:<12} {:>8} {:>9} {:>7} {:>20} {:>20} {:>10} {:>8} {:>7}",
        "N",
        "mode",
        "mean s",
        "censored",
        "found",
        "/one",
        "/floor",
        "kJ/vehicle",
        "looks",
        "checks"
    );
    for r in rows {
        let s = &r.summary;
        println!(
            "   {:>3} {:<12} {:>8.0} {:>9.0} {:>6.1}% {:>20} {:>20} {:>10.0} {:>8.0} {:>7.1}",
            r.vehicles,
            r.mode,
            s.mean_time_s,
            s.censored_mean_time_s,
            100.0 * s.found_rate,
            fmt_ratio(r.to_one, missions),
            fmt_ratio(r.to_floor, missions),
            s.mean_energy_kj,
            s.mean_looks,
            s.mean_false_alarms + s.found_rate,
        );
    }
}

/// The figure's lines: each mode's and the floor's ratio to one vehicle against N, and 1/N.
fn plot_lines(rows: &[Row]) -> Vec<(String, Vec<(usize, f64)>)> {
    let mut sizes: Vec<usize> = rows.iter().map(|r| r.vehicles).collect();
    sizes.dedup();
    let mut lines: Vec<(String, Vec<(usize, f64)>)> =
        ["coordinated", "independent", "split", "floor"]
            .iter()
            .map(|&mode| {
                let pts = rows
                    .iter()
                    .filter(|r| {
                        r.mode == mode
                            || (r.vehicles == 1 && mode != "floor" && r.mode == "one vehicle")
                    })
                    .filter_map(|r| r.to_one.map(|x| (r.vehicles, x.ratio)))
                    .collect();
                (mode.to_owned(), pts)
            })
            .collect();
    lines.push((
        "ideal 1/N".to_owned(),
        sizes.iter().map(|&n| (n, 1.0 / n as f64)).collect(),
    ));
    lines
}
