//! The windowing planner ends its missions for every window W from 1 to M, refuses a window
//! above M, and no longer livelocks on the cases a review found (W = M heading for the emptiest
//! cells; W = 20 on mission 3 of seed 1 of `paper-gmm`).

use mission::grid::Grid;
use planner::belief::SensorModel;
use planner::energy::{FlightEnergy, PowerModel};
use planner::online::MissionParams;
use planner::planners::{Kinematics, PlannerError, PlannerKind};
use planner::prior::{MixtureDraw, Prior};
use rand::{Rng, SeedableRng};
use study::scenario::{self, Scenario};
use study::sim::{MissionSetup, SimSensor, run_mission};

fn params() -> MissionParams {
    MissionParams {
        kinematics: Kinematics {
            speed_mps: 20.0,
            hover_s: 3.0,
        },
        false_alarm_delay_s: 60.0,
        time_limit_s: 200_000.0,
        energy_budget_j: f64::INFINITY,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), 20.0),
    }
}

/// Property: on random small grids (1 to 16 cells a side, random cell sizes), random priors
/// (Gaussian bumps, or rough maps with empty cells), random sensors, start and target, and a random W in 1..=M, every mission finds
/// the target well within the limit.
#[test]
fn every_window_from_one_to_m_ends_on_random_small_grids() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    for case in 0..3000 {
        let (cols, rows) = (rng.gen_range(1..=16), rng.gen_range(1..=16));
        let grid = Grid::new(
            cols,
            rows,
            rng.gen_range(10.0..40.0),
            rng.gen_range(10.0..40.0),
        );
        let m = grid.len();
        let w = rng.gen_range(1..=m);
        let prior = if case % 2 == 0 {
            // Bumps: one or two Gaussians a few cells wide, the rest nearly empty.
            let extent = (cols as f64 * grid.cell_w).min(rows as f64 * grid.cell_h);
            let draw = MixtureDraw {
                components: rng.gen_range(1..=2),
                sigma_min_m: 0.05 * extent,
                sigma_max_m: 0.2 * extent,
                uniform_weight: 0.0,
            };
            Prior::mixture(&grid, &draw.draw(&grid, &mut rng)).unwrap()
        } else {
            // Rough maps with empty cells.
            let weights: Vec<f64> = (0..m)
                .map(|_| {
                    if rng.gen_bool(0.3) {
                        0.0
                    } else {
                        rng.r#gen::<f64>().powi(4) + 1e-6
                    }
                })
                .collect();
            match Prior::from_weights(&grid, weights, "random") {
                Ok(prior) => prior,
                Err(_) => continue, // every cell empty
            }
        };
        let sensor = SensorModel::new(rng.gen_range(0.0..0.4), rng.gen_range(0.0..0.1)).unwrap();
        let kind = PlannerKind::Windowing { w };
        let mut belief = kind.belief(&grid, &prior, sensor).unwrap();
        let start = rng.gen_range(0..m);
        let mut planner = kind.build(&grid, &belief, start).unwrap();
        let setup = MissionSetup {
            start,
            target: prior.sample(&mut rng),
            sensor: SimSensor {
                truth: sensor,
                seed: case,
            },
        };
        let out = run_mission(&grid, &mut belief, planner.as_mut(), setup, &params(), None);
        assert!(
            out.found() && out.looks < 200 * m as u32,
            "case {case}: {cols}×{rows} cells, W = {w}, {sensor:?}: {out:?}"
        );
    }
}

#[test]
fn window_outside_one_to_m_is_refused() {
    let grid = Grid::new(4, 3, 30.0, 22.0);
    let prior = Prior::uniform(&grid);
    let sensor = SensorModel::new(0.1, 0.01).unwrap();
    for w in [0, 13, 1_000_000] {
        let kind = PlannerKind::Windowing { w };
        assert_eq!(
            kind.belief(&grid, &prior, sensor).err(),
            Some(PlannerError::Window { w, cells: 12 })
        );
    }
    let twelve = PlannerKind::Windowing { w: 12 };
    let belief = twelve.belief(&grid, &prior, sensor).unwrap();
    assert!(twelve.build(&grid, &belief, 0).is_ok());
    // A belief whose regions are of another size is refused too.
    assert_eq!(
        PlannerKind::Windowing { w: 3 }
            .build(&grid, &belief, 0)
            .err()
            .map(|e| e.to_string()),
        Some("windowing with W = 3 needs region sums of 3×3 cells; the belief keeps 12×12".into())
    );
}

/// The review's two missions of `paper-gmm` with W = M (5,292 cells): both ran into the
/// 200,000 s limit when the score's `(M − W)` term vanished.
#[test]
fn window_of_the_whole_grid_finds_the_target_on_the_paper_grid() {
    let s = Scenario::by_name("paper-gmm").unwrap();
    let grid = s.grid().unwrap();
    let kind = PlannerKind::Windowing { w: grid.len() };
    for i in 0..2 {
        let draw = scenario::draw_mission(&s, &grid, 1, i, None).unwrap();
        let out = scenario::fly(&s, &grid, &draw, &kind, None).unwrap();
        assert!(out.found(), "mission {i}: {out:?}");
    }
}

/// Mission 3 of seed 1 of `paper-gmm` with W = 20 ran 37,343 looks into the time limit, its
/// last 5,000 over 68 cells: each stay in a region spent its W looks on runs of searched cells
/// and never reached the region's best cell.
#[test]
fn window_twenty_ends_the_mission_that_livelocked() {
    let s = Scenario::by_name("paper-gmm").unwrap();
    let grid = s.grid().unwrap();
    let draw = scenario::draw_mission(&s, &grid, 1, 3, None).unwrap();
    let out = scenario::fly(&s, &grid, &draw, &PlannerKind::Windowing { w: 20 }, None).unwrap();
    assert!(out.found(), "{out:?}");
}
