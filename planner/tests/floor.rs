//! The detection-time floor is a floor: on small grids, exhaustive search over every flyable
//! look sequence that never photographs one cell twice in a row (e_f = 0, real flight times)
//! and over every adaptive look policy (e_f > 0, free jumps at the floor's cost per look)
//! finds nothing with a lower expected time over a short horizon than the floor.

use planner::belief::{Belief, SensorModel};
use planner::grid::Grid;
use planner::planners::Kinematics;
use planner::prior::Prior;
use rand::{Rng, SeedableRng};

const KIN: Kinematics = Kinematics {
    speed_mps: 20.0,
    hover_s: 3.0,
};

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

/// The floor's cell: the belief's most likely cell, as `run_floor` picks it.
fn floor_cell(belief: &Belief) -> usize {
    belief.pyramid().expect("pyramid").argmax()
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
    for seed in 0..3 {
        let prior = random_prior(&grid, seed);
        let e_d = 0.3;
        let sensor = SensorModel::new(e_d, 0.0).unwrap();
        // The floor's sequence while nothing is detected, each look charged the least time.
        let mut belief = Belief::new(&grid, &prior, sensor, 1).with_pyramid(&grid);
        let floor_looks: Vec<usize> = (0..horizon)
            .map(|_| {
                let c = floor_cell(&belief);
                belief.observe_nothing(c);
                c
            })
            .collect();
        let c_min = KIN.min_look_s(&grid);
        // As `run_floor` charges: the first look only its hover, every later one c_min.
        let mut floor_costs = vec![c_min; horizon];
        floor_costs[0] = KIN.hover_s;
        let floor = expected_truncated_time(prior.probabilities(), e_d, &floor_looks, &floor_costs);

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
            let p = prior.probabilities();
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
            "seed {seed}: greedy {floor} vs optimum {best_jumping}"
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
        vec![floor_cell(belief)]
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
    let c = KIN.min_look_s(&grid);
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
