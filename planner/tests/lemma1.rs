//! Lemma 1 of the paper (§III-A), both forms: the simplified scenario (unit time per visit,
//! cells in probability order, repeated rounds, no update) simulated with the crate's own
//! Naive planner, mission loop and sensor must match the closed forms within sampling error.

use planner::belief::{Belief, SensorModel};
use planner::energy::{FlightEnergy, PowerModel};
use planner::grid::Grid;
use planner::planners::{Kinematics, PlannerKind};
use planner::prior::Prior;
use planner::sim::{MissionParams, MissionSetup, SimSensor, mix64, run_mission};
use rand::{Rng, SeedableRng};

const MISSIONS: u64 = 20_000;

/// Simulates the simplified scenario; returns the sample mean and standard error of
/// T = visits + Δ_f · false alarms, and E[I] (the mean probability rank of the target cell).
fn simulate(e_d: f64, e_f: f64, delta_f: f64) -> (f64, f64, f64, usize) {
    let grid = Grid::new(8, 5, 30.0, 30.0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let prior = Prior::from_weights(
        &grid,
        (0..grid.len())
            .map(|_| rng.r#gen::<f64>().powi(3) + 0.01)
            .collect(),
        "lemma",
    )
    .unwrap();
    let sensor = SensorModel::new(e_d, e_f).unwrap();
    // The time of the simulator is not used: Lemma 1 counts visits, read from the outcome.
    let params = MissionParams {
        kinematics: Kinematics {
            speed_mps: 20.0,
            hover_s: 1.0,
        },
        false_alarm_delay_s: 0.0,
        time_limit_s: f64::INFINITY,
        energy_budget_j: f64::INFINITY,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), 20.0),
    };
    let mut order: Vec<usize> = (0..grid.len()).collect();
    let p = prior.probabilities();
    order.sort_by(|&a, &b| p[b].total_cmp(&p[a]).then(a.cmp(&b)));
    let expected_rank: f64 = order
        .iter()
        .enumerate()
        .map(|(k, &cell)| (k + 1) as f64 * p[cell])
        .sum();

    let mut sum = 0.0;
    let mut sum_sq = 0.0;
    for i in 0..MISSIONS {
        let mut target_rng = rand_chacha::ChaCha8Rng::seed_from_u64(mix64(i));
        let target = prior.sample(&mut target_rng);
        let mut belief = Belief::new(&grid, &prior, sensor, 1);
        let mut naive = PlannerKind::Naive.build(&grid, &belief, 0);
        let sim_sensor = SimSensor {
            truth: sensor,
            seed: mix64(i ^ 0xabcdef),
        };
        let setup = MissionSetup {
            start: 0,
            target,
            sensor: sim_sensor,
        };
        let out = run_mission(&grid, &mut belief, naive.as_mut(), setup, &params, None);
        assert!(out.found());
        let t = out.looks as f64 + delta_f * out.false_alarms as f64;
        sum += t;
        sum_sq += t * t;
    }
    let n = MISSIONS as f64;
    let mean = sum / n;
    let var = (sum_sq / n - mean * mean) * n / (n - 1.0);
    (mean, (var / n).sqrt(), expected_rank, grid.len())
}

#[test]
fn lemma1_without_false_alarms_matches_closed_form() {
    let e_d = 0.3;
    let (mean, se, e_i, m) = simulate(e_d, 0.0, 0.0);
    let m = m as f64;
    let closed = m * (1.0 / (1.0 - e_d) - 1.0) + e_i;
    assert!(
        se < 0.01 * closed,
        "the test must be sharp enough to notice an error: se {se}"
    );
    assert!(
        (mean - closed).abs() < 4.0 * se,
        "simulated {mean:.3} ± {se:.3}, closed form {closed:.3}"
    );
}

#[test]
fn lemma1_with_false_alarms_matches_closed_form() {
    let (e_d, e_f, delta_f) = (0.2, 0.05, 7.0);
    let (mean, se, e_i, m) = simulate(e_d, e_f, delta_f);
    let m = m as f64;
    let rounds = 1.0 / (1.0 - e_d) - 1.0;
    let closed = (rounds * (m - 1.0) + e_i - 1.0) * delta_f * e_f + rounds * m + e_i;
    let without = rounds * m + e_i;
    assert!(
        4.0 * se < closed - without,
        "false alarms must be resolvable: se {se}"
    );
    assert!(
        (mean - closed).abs() < 4.0 * se,
        "simulated {mean:.3} ± {se:.3}, closed form {closed:.3}"
    );
}
