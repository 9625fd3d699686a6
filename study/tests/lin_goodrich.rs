//! The Lin & Goodrich (2014) planner flown whole missions in the study's simulator: it finds
//! the target with king moves only, in fewer looks than the blind sweep.

use mission::grid::{CellId, Grid};
use planner::belief::SensorModel;
use planner::energy::{FlightEnergy, PowerModel};
use planner::online::MissionParams;
use planner::planners::{Kinematics, PlannerKind};
use planner::prior::{Gaussian2, MixtureSpec, Prior};
use rand::SeedableRng;
use study::sim::{MissionSetup, SimSensor, run_mission};

fn kin() -> Kinematics {
    Kinematics {
        speed_mps: 20.0,
        hover_s: 3.0,
    }
}

fn is_king_move(grid: &Grid, a: CellId, b: CellId) -> bool {
    grid.king_moves(a, b) <= 1
}

#[test]
fn lin_goodrich_missions_end() {
    let grid = Grid::new(20, 20, 30.0, 30.0);
    let spec = MixtureSpec {
        components: vec![
            Gaussian2 {
                mean_x: 150.0,
                mean_y: 420.0,
                sigma_x: 60.0,
                sigma_y: 45.0,
                rho: 0.3,
                weight: 0.5,
            },
            Gaussian2 {
                mean_x: 470.0,
                mean_y: 150.0,
                sigma_x: 40.0,
                sigma_y: 70.0,
                rho: -0.2,
                weight: 0.3,
            },
            Gaussian2 {
                mean_x: 480.0,
                mean_y: 500.0,
                sigma_x: 50.0,
                sigma_y: 50.0,
                rho: 0.0,
                weight: 0.2,
            },
        ],
        uniform_weight: 0.2,
    };
    let prior = Prior::mixture(&grid, &spec).expect("valid mixture");
    let truth = SensorModel::new(0.15, 0.02).expect("valid sensor");
    let params = MissionParams {
        kinematics: kin(),
        false_alarm_delay_s: 30.0,
        time_limit_s: 40_000.0,
        energy_budget_j: f64::INFINITY,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), 20.0),
    };
    let lin_goodrich = PlannerKind::lin_goodrich();
    assert_eq!(lin_goodrich.name(), "lin-goodrich");
    // Paired missions (same targets, same sensor outcomes) for L&G and the zigzag sweep.
    let mut mean_looks = Vec::new();
    for kind in [lin_goodrich, PlannerKind::Zigzag] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut looks = 0.0;
        for m in 0..30u64 {
            let target = prior.sample(&mut rng);
            let mut belief = kind.belief(&grid, &prior, truth).unwrap();
            let mut planner = kind.build(&grid, &belief, 0).unwrap();
            let mut path = Vec::new();
            let sensor = SimSensor {
                truth,
                seed: 1000 + m,
            };
            let out = run_mission(
                &grid,
                &mut belief,
                planner.as_mut(),
                MissionSetup {
                    start: 0,
                    target,
                    sensor,
                },
                &params,
                Some(&mut path),
            );
            assert!(out.found(), "{} mission {m}: {out:?}", kind.name());
            let mut prev = 0;
            for &c in &path {
                assert!(
                    is_king_move(&grid, prev, c),
                    "{} mission {m}: {prev} -> {c}",
                    kind.name()
                );
                prev = c;
            }
            looks += out.looks as f64 / 30.0;
        }
        mean_looks.push(looks);
    }
    // Using the prior pays: clearly fewer looks than the blind sweep (about 209 vs 294).
    assert!(
        mean_looks[0] < 0.85 * mean_looks[1],
        "mean looks L&G {} vs zigzag {}",
        mean_looks[0],
        mean_looks[1]
    );
}

/// Timing on the paper's 63×84 grid against the windowing planner (W = 3), paper-like
/// mixtures: `cargo test -p study --test lin_goodrich lin_goodrich_timing -- --ignored --nocapture`.
#[test]
#[ignore = "timing report, not a check"]
fn lin_goodrich_timing_on_the_paper_grid() {
    use rand::Rng;
    let grid = Grid::new(63, 84, 2000.0 / 63.0, 2000.0 / 84.0);
    let sensor = SensorModel::new(0.1, 0.01).expect("valid sensor");
    let params = MissionParams {
        kinematics: kin(),
        false_alarm_delay_s: 60.0,
        time_limit_s: 200_000.0,
        energy_budget_j: f64::INFINITY,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), 20.0),
    };
    for uniform_weight in [0.0, 0.5] {
        for kind in [PlannerKind::lin_goodrich(), PlannerKind::Windowing { w: 3 }] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let (mut looks, mut time_s, mut found, mut build_s) = (0u64, 0.0, 0, 0.0);
            let missions = 100;
            let clock = std::time::Instant::now();
            for m in 0..missions {
                let components = (0..3)
                    .map(|_| Gaussian2 {
                        mean_x: rng.gen_range(0.0..2000.0),
                        mean_y: rng.gen_range(0.0..2000.0),
                        sigma_x: rng.gen_range(100.0..300.0),
                        sigma_y: rng.gen_range(100.0..300.0),
                        rho: 0.0,
                        weight: rng.gen_range(0.2..1.0),
                    })
                    .collect();
                let prior = Prior::mixture(
                    &grid,
                    &MixtureSpec {
                        components,
                        uniform_weight,
                    },
                )
                .expect("valid mixture");
                let target = prior.sample(&mut rng);
                let mut belief = kind.belief(&grid, &prior, sensor).unwrap();
                let build = std::time::Instant::now();
                let mut planner = kind.build(&grid, &belief, 0).unwrap();
                build_s += build.elapsed().as_secs_f64();
                let s = SimSensor {
                    truth: sensor,
                    seed: m,
                };
                let out = run_mission(
                    &grid,
                    &mut belief,
                    planner.as_mut(),
                    MissionSetup {
                        start: 0,
                        target,
                        sensor: s,
                    },
                    &params,
                    None,
                );
                looks += out.looks as u64;
                time_s += out.time_s;
                found += out.found() as usize;
            }
            let ms = clock.elapsed().as_secs_f64() * 1000.0 / missions as f64;
            eprintln!(
                "u={uniform_weight} {}: {ms:.2} ms/mission ({:.2} ms to build), mean looks {:.0}, mean time {:.0} s, found {found}/{missions}",
                kind.name(),
                build_s * 1000.0 / missions as f64,
                looks as f64 / missions as f64,
                time_s / missions as f64
            );
        }
    }
}
