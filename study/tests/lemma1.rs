//! Lemma 1 of the paper (§III-A), both forms: the simplified scenario (unit time per visit,
//! cells in probability order, repeated rounds, no update) flown by the crate's own Naive
//! planner through `run_mission`, whose clock and false-alarm delay Δ_f give the time, must
//! match the closed forms within sampling error. A second test flies one mission with real
//! flight legs and false alarms and checks the clock and the energy against figures derived by
//! hand.

use mission::grid::Grid;
use mission::mix64;
use planner::belief::SensorModel;
use planner::energy::{FlightEnergy, PowerModel};
use planner::online::{MissionEnd, MissionParams};
use planner::planners::{Kinematics, PlannerKind};
use planner::prior::Prior;
use rand::{Rng, SeedableRng};
use study::sim::{MissionSetup, SimSensor, run_mission};

const MISSIONS: u64 = 20_000;

/// Simulates the simplified scenario; returns the sample mean and standard error of the
/// mission clock, E[I] (the mean probability rank of the target cell) and M.
///
/// Lemma 1 charges one unit of time per visit and Δ_f per false alarm. The simulator is set up
/// so that its own clock does exactly that: cells of zero size (no flight between waypoints)
/// and a hover of 1 s per photo, with `false_alarm_delay_s` = Δ_f.
fn simulate(e_d: f64, e_f: f64, delta_f: f64) -> (f64, f64, f64, usize) {
    let grid = Grid::new(8, 5, 0.0, 0.0);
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
    let params = MissionParams {
        kinematics: Kinematics {
            speed_mps: 20.0,
            hover_s: 1.0,
        },
        false_alarm_delay_s: delta_f,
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
        let mut belief = PlannerKind::Naive.belief(&grid, &prior, sensor).unwrap();
        let mut naive = PlannerKind::Naive.build(&grid, &belief, 0).unwrap();
        let setup = MissionSetup {
            start: 0,
            target,
            sensor: SimSensor {
                truth: sensor,
                seed: mix64(i ^ 0xabcdef),
            },
        };
        let out = run_mission(&grid, &mut belief, naive.as_mut(), setup, &params, None);
        assert!(out.found());
        let t = out.time_s;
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

/// One mission worked out by hand. Cells of 40 m × 30 m on a 3 × 2 grid; the prior's order is
/// (0,0), (1,1), (2,1), (2,0); the target is at (2,0). The detector never misses and reports
/// every other cell (true e_f = 1), so Naive's first three looks are false alarms and the
/// fourth finds the target.
///
/// Clock: look 1 at the start cell, hover 3 s; look 2 a diagonal of 50 m at 20 m/s (2.5 s) and
/// 3 s; look 3 40 m (2 s) and 3 s; look 4 30 m (1.5 s) and 3 s: 18 s of flight and hover, plus
/// 3 false alarms × Δ_f = 60 s: 198 s.
///
/// Energy (Zeng Table I by hand: P(0) = 168.4842 W, P(20 m/s) = 178.2958 W): 120 m of cruise
/// is 6 s × 178.2958 W = 1,069.775 J; 12 s of hover for the photos and 180 s for the ground
/// checks, 192 s × 168.4842 W = 32,348.97 J; in all 33,418.75 J.
#[test]
fn hand_derived_mission_clock_and_energy_with_false_alarms() {
    let grid = Grid::new(3, 2, 40.0, 30.0);
    let mut w = vec![0.5; grid.len()];
    w[grid.id(0, 0)] = 4.0;
    w[grid.id(1, 1)] = 3.0;
    w[grid.id(2, 1)] = 2.0;
    w[grid.id(2, 0)] = 1.0;
    let prior = Prior::from_weights(&grid, w, "hand").unwrap();
    let model = SensorModel::new(0.1, 0.01).unwrap();
    let params = MissionParams {
        kinematics: Kinematics {
            speed_mps: 20.0,
            hover_s: 3.0,
        },
        false_alarm_delay_s: 60.0,
        time_limit_s: 1e6,
        energy_budget_j: 1e9,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), 20.0),
    };
    let mut belief = PlannerKind::Naive.belief(&grid, &prior, model).unwrap();
    let mut naive = PlannerKind::Naive.build(&grid, &belief, 0).unwrap();
    let setup = MissionSetup {
        start: grid.id(0, 0),
        target: grid.id(2, 0),
        sensor: SimSensor {
            truth: SensorModel { e_d: 0.0, e_f: 1.0 },
            seed: 1,
        },
    };
    let mut path = Vec::new();
    let out = run_mission(
        &grid,
        &mut belief,
        naive.as_mut(),
        setup,
        &params,
        Some(&mut path),
    );
    assert_eq!(
        path,
        [grid.id(0, 0), grid.id(1, 1), grid.id(2, 1), grid.id(2, 0)]
    );
    assert_eq!(out.end, MissionEnd::Found);
    assert_eq!((out.looks, out.false_alarms), (4, 3));
    assert!((out.time_s - 198.0).abs() < 1e-9, "clock {}", out.time_s);
    assert!(
        (out.energy_j - 33_418.75).abs() < 0.05,
        "energy {}",
        out.energy_j
    );
}
