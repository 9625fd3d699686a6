//! The detection-time floor (`run_floor`) charges what the study says it charges and is a
//! floor. What it charges is pinned to figures worked out by hand and to the clock of a real
//! path that flies its looks; on small grids, exhaustive search over every flyable look
//! sequence that never photographs one cell twice in a row (e_f = 0, real flight times) and
//! over every adaptive look policy (e_f > 0, in the floor's cost model) finds nothing with a
//! lower expected time over a short horizon than the floor's looks as `run_floor` takes them.

use mission::grid::{CellId, Grid};
use planner::belief::{Belief, SensorModel};
use planner::energy::{FlightEnergy, PowerModel};
use planner::online::MissionParams;
use planner::planners::{Kinematics, PlannerError, PlannerKind};
use planner::prior::Prior;
use rand::{Rng, SeedableRng};
use study::floor::{FloorCost, floor_cell, run_floor};
use study::sim::{MissionOutcome, MissionSetup, SimSensor, run_mission};

const KIN: Kinematics = Kinematics {
    speed_mps: 20.0,
    hover_s: 3.0,
};

/// The paper's kinematics and Δ_f = 60 s, with limits far away unless a test sets them.
fn params() -> MissionParams {
    MissionParams {
        kinematics: KIN,
        false_alarm_delay_s: 60.0,
        time_limit_s: 1e7,
        energy_budget_j: 1e12,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), KIN.speed_mps),
    }
}

fn random_prior(grid: &Grid, seed: u64) -> Prior {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    Prior::from_weights(
        grid,
        (0..grid.len())
            .map(|_| rng.r#gen::<f64>().powi(2) + 0.05)
            .collect(),
        "floor test",
    )
    .unwrap()
}

/// Runs `run_floor` on a belief with a pyramid over `prior` under the planner's `model`.
fn floor(
    grid: &Grid,
    prior: &Prior,
    model: SensorModel,
    target: CellId,
    truth: SensorModel,
    params: &MissionParams,
    path: Option<&mut Vec<CellId>>,
) -> MissionOutcome {
    let mut belief = Belief::new(grid, prior, model, 1).with_pyramid(grid);
    let sensor = SimSensor { truth, seed: 3 };
    run_floor(grid, &mut belief, target, sensor, params, path).unwrap()
}

/// Cells of 30 m × 22 m: the shorter side is 22 m, 1.1 s at 20 m/s. So the floor charges
/// 3 s for the first look and 3 + 1.1 = 4.1 s for every later one. Zeng's Table I by hand gives
/// P(0) = 168.4842 W and P(20 m/s) = 178.2958 W: 505.453 J for the first look and
/// 1.1 s × 178.2958 W + 505.453 J = 701.578 J for every later one.
///
/// The mission: the prior's order is (0,0), (1,0), (0,1), (1,1); the detector never misses and
/// reports every other cell (true e_f = 1), so the floor rules out three cells, each at
/// Δ_f = 60 s, and finds the target at (1,1) on its fourth look:
/// 3 + 3 × 4.1 + 3 × 60 = 195.3 s and 505.453 + 3 × 701.578 + 180 s × 168.4842 W = 32,937.35 J.
#[test]
fn floor_charges_match_figures_worked_out_by_hand() {
    let grid = Grid::new(2, 2, 30.0, 22.0);
    let cost = FloorCost::new(&grid, &params());
    assert!((cost.first_look_s - 3.0).abs() < 1e-12, "{cost:?}");
    assert!((cost.look_s - 4.1).abs() < 1e-12, "{cost:?}");
    assert!((cost.first_look_j - 505.453).abs() < 1e-3, "{cost:?}");
    assert!((cost.look_j - 701.578).abs() < 1e-3, "{cost:?}");

    let prior = Prior::from_weights(&grid, vec![4.0, 3.0, 2.0, 1.0], "hand").unwrap();
    let model = SensorModel::new(0.1, 0.01).unwrap();
    let truth = SensorModel { e_d: 0.0, e_f: 1.0 };
    let mut path = Vec::new();
    let out = floor(&grid, &prior, model, 3, truth, &params(), Some(&mut path));
    assert_eq!(path, [0, 1, 2, 3]);
    assert!(out.found());
    assert_eq!((out.looks, out.false_alarms), (4, 3));
    assert!((out.time_s - 195.3).abs() < 1e-9, "clock {}", out.time_s);
    assert!(
        (out.energy_j - 32_937.35).abs() < 0.01,
        "energy {}",
        out.energy_j
    );
}

/// Where the floor's looks form a path along the shorter cell side, a real planner that flies
/// that path (Naive, on a prior that falls along one column) spends exactly the floor's time
/// and energy: the floor charges no less and no more than a real path must.
#[test]
fn floor_is_the_clock_of_a_real_path_that_flies_its_looks() {
    let grid = Grid::new(2, 5, 30.0, 22.0);
    let mut w = vec![0.1; grid.len()];
    for r in 0..5 {
        w[grid.id(0, r)] = 5.0 - r as f64;
    }
    let prior = Prior::from_weights(&grid, w, "column").unwrap();
    let model = SensorModel::new(0.1, 0.0).unwrap();
    let truth = SensorModel { e_d: 0.0, e_f: 0.0 };
    for r in 0..5 {
        let target = grid.id(0, r);
        let by_floor = floor(&grid, &prior, model, target, truth, &params(), None);
        let mut belief = PlannerKind::Naive.belief(&grid, &prior, model).unwrap();
        let mut naive = PlannerKind::Naive.build(&grid, &belief, 0).unwrap();
        let setup = MissionSetup {
            start: 0,
            target,
            sensor: SimSensor { truth, seed: 3 },
        };
        let by_path = run_mission(&grid, &mut belief, naive.as_mut(), setup, &params(), None);
        assert_eq!(by_floor.looks, r as u32 + 1);
        assert_eq!(by_floor.looks, by_path.looks);
        assert!(
            (by_floor.time_s - by_path.time_s).abs() < 1e-9,
            "row {r}: floor {} s, path {} s",
            by_floor.time_s,
            by_path.time_s
        );
        assert!((by_floor.energy_j - by_path.energy_j).abs() < 1e-6);
    }
}

#[test]
fn floor_refuses_a_belief_without_pyramid_or_of_another_grid() {
    let grid = Grid::new(3, 3, 30.0, 22.0);
    let prior = Prior::uniform(&grid);
    let model = SensorModel::new(0.1, 0.0).unwrap();
    let sensor = SimSensor {
        truth: model,
        seed: 1,
    };
    let mut bare = Belief::new(&grid, &prior, model, 1);
    assert_eq!(
        run_floor(&grid, &mut bare, 0, sensor, &params(), None),
        Err(PlannerError::NeedsPyramid { planner: "floor" })
    );
    let other = Grid::new(2, 2, 30.0, 22.0);
    let mut small = Belief::new(&other, &Prior::uniform(&other), model, 1).with_pyramid(&other);
    assert!(matches!(
        run_floor(&grid, &mut small, 0, sensor, &params(), None),
        Err(PlannerError::GridMismatch { .. })
    ));
    let mut good = Belief::new(&grid, &prior, model, 1).with_pyramid(&grid);
    assert!(matches!(
        run_floor(&grid, &mut good, 9, sensor, &params(), None),
        Err(PlannerError::CellOffGrid { .. })
    ));
}

/// The floor's first `h` looks while nothing is found, as `run_floor` takes them: a detector
/// that never sees the target (true e_d = 1) and a time limit that ends the mission on look h.
fn floor_looks(grid: &Grid, prior: &Prior, model: SensorModel, h: usize) -> Vec<CellId> {
    let cost = FloorCost::new(grid, &params());
    let mut p = params();
    p.time_limit_s = cost.first_look_s + (h - 1) as f64 * cost.look_s - 1e-9;
    let blind = SensorModel { e_d: 1.0, e_f: 0.0 };
    let mut path = Vec::new();
    let out = floor(grid, prior, model, 0, blind, &p, Some(&mut path));
    assert_eq!(out.looks as usize, h);
    path
}

/// Expected time over the first `looks.len()` looks of an open-loop sequence with e_f = 0:
/// `Σ_k c_k · P(not found before look k)`, where `costs[k]` is the time of look k.
fn expected_truncated_time(prior: &[f64], e_d: f64, looks: &[usize], costs: &[f64]) -> f64 {
    let mut misses = vec![0i32; prior.len()];
    let mut total = 0.0;
    for (&cell, &c) in looks.iter().zip(costs) {
        let not_found: f64 = prior
            .iter()
            .zip(&misses)
            .map(|(p, &n)| p * e_d.powi(n))
            .sum();
        total += c * not_found;
        misses[cell] += 1;
    }
    total
}

#[test]
fn no_flyable_sequence_beats_the_floor_without_false_alarms() {
    let grid = Grid::new(3, 2, 30.0, 22.0);
    let horizon = 6;
    let cost = FloorCost::new(&grid, &params());
    let mut floor_costs = vec![cost.look_s; horizon];
    floor_costs[0] = cost.first_look_s;
    for seed in 0..3 {
        let prior = random_prior(&grid, seed);
        let e_d = 0.3;
        let sensor = SensorModel::new(e_d, 0.0).unwrap();
        let p = prior.probabilities();
        let looks = floor_looks(&grid, &prior, sensor, horizon);
        let floor = expected_truncated_time(p, e_d, &looks, &floor_costs);

        // Every sequence of `horizon` looks from cell 0: flown with its real flight times when
        // it never repeats a cell back to back, and charged the floor's own costs in any case.
        let m = grid.len();
        let mut best = f64::INFINITY;
        let mut best_jumping = f64::INFINITY;
        let mut seq = vec![0usize; horizon];
        for code in 0..m.pow(horizon as u32) {
            let mut x = code;
            for s in seq.iter_mut() {
                *s = x % m;
                x /= m;
            }
            best_jumping = best_jumping.min(expected_truncated_time(p, e_d, &seq, &floor_costs));
            if seq.windows(2).any(|w| w[0] == w[1]) {
                continue;
            }
            let mut at = 0;
            let costs: Vec<f64> = seq
                .iter()
                .map(|&c| {
                    let t = KIN.travel_s(&grid, at, c) + KIN.hover_s;
                    at = c;
                    t
                })
                .collect();
            best = best.min(expected_truncated_time(p, e_d, &seq, &costs));
        }
        assert!(
            best >= floor - 1e-9,
            "seed {seed}: a path reaches {best} below the floor {floor}"
        );
        // The greedy choice is optimal in the model it charges: jumping at the floor's costs,
        // no sequence (repeats included) does better.
        assert!(
            (best_jumping - floor).abs() < 1e-9,
            "seed {seed}: floor {floor} vs optimum {best_jumping}"
        );
    }
}

/// Least expected cost over `h` more looks of any adaptive policy from `belief`, where each
/// look costs `c`, a false alarm adds `delta_f` and rules its cell out, and a detection at the
/// target ends the search. `greedy` restricts the policy to the floor's choice.
fn policy_value(belief: &Belief, h: usize, c: f64, delta_f: f64, greedy: bool) -> f64 {
    if h == 0 {
        return 0.0;
    }
    let s = belief.sensor();
    let cells: Vec<usize> = if greedy {
        vec![floor_cell(belief).unwrap()]
    } else {
        (0..belief.len()).collect()
    };
    cells
        .into_iter()
        .map(|a| {
            let pa = belief.p(a);
            let p_false_alarm = (1.0 - pa) * s.e_f;
            let p_miss = pa * s.e_d + (1.0 - pa) * (1.0 - s.e_f);
            let mut miss = belief.clone();
            miss.observe_nothing(a);
            let mut alarm = belief.clone();
            alarm.reject_false_alarm(a);
            c + p_false_alarm * (delta_f + policy_value(&alarm, h - 1, c, delta_f, greedy))
                + p_miss * policy_value(&miss, h - 1, c, delta_f, greedy)
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn no_adaptive_policy_beats_the_floor_with_false_alarms() {
    let grid = Grid::new(2, 2, 30.0, 22.0);
    let c = FloorCost::new(&grid, &params()).look_s;
    for (seed, e_d, e_f, delta_f) in [
        (0, 0.2, 0.1, 60.0),
        (1, 0.1, 0.3, 20.0),
        (2, 0.4, 0.05, 200.0),
    ] {
        let prior = random_prior(&grid, seed);
        let belief =
            Belief::new(&grid, &prior, SensorModel::new(e_d, e_f).unwrap(), 1).with_pyramid(&grid);
        let floor = policy_value(&belief, 5, c, delta_f, true);
        let optimum = policy_value(&belief, 5, c, delta_f, false);
        assert!(
            optimum >= floor - 1e-9,
            "seed {seed}: a policy reaches {optimum} below the floor {floor}"
        );
    }
}
