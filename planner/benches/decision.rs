//! One Bayesian update plus one planning decision, per planner, on the paper's grid
//! (63 × 84 = 5,292 cells) and on a 1,000 × 1,000 grid.

use criterion::{Criterion, criterion_group, criterion_main};
use mission::grid::Grid;
use planner::belief::SensorModel;
use planner::planners::{Kinematics, PlannerKind, SearchState};
use planner::prior::{MixtureDraw, Prior};
use rand::SeedableRng;
use std::hint::black_box;

fn grids() -> Vec<(&'static str, Grid)> {
    vec![
        ("paper-5292", Grid::new(63, 84, 31.8, 23.9)),
        ("1M", Grid::new(1000, 1000, 31.8, 23.9)),
    ]
}

fn update_and_decide(c: &mut Criterion) {
    let kinematics = Kinematics {
        speed_mps: 20.0,
        hover_s: 3.0,
    };
    let sensor = SensorModel::new(0.1, 0.01).expect("valid rates");
    for (label, grid) in grids() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let spec = MixtureDraw {
            components: 3,
            sigma_min_m: 100.0,
            sigma_max_m: 300.0,
            uniform_weight: 0.0,
        }
        .draw(&grid, &mut rng);
        let prior = Prior::mixture(&grid, &spec).expect("valid mixture");
        let mut kinds = vec![
            PlannerKind::Windowing { w: 3 },
            PlannerKind::gain_rate(),
            PlannerKind::Zigzag,
        ];
        if grid.len() < 100_000 {
            // Lin & Goodrich fits a mixture and plans whole horizons: paper grid only.
            kinds.push(PlannerKind::lin_goodrich());
        }
        for kind in kinds {
            let mut belief = kind.belief(&grid, &prior, sensor).expect("valid set-up");
            let mut planner = kind.build(&grid, &belief, 0).expect("valid set-up");
            let mut current = 0;
            c.bench_function(&format!("update+decide/{}/{label}", kind.name()), |b| {
                b.iter(|| {
                    belief.observe_nothing(current);
                    let state = SearchState {
                        claimed: &[],
                        grid: &grid,
                        belief: &belief,
                        current,
                        kinematics,
                    };
                    current = black_box(planner.next_cell(&state));
                })
            });
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(3));
    targets = update_and_decide
}
criterion_main!(benches);
