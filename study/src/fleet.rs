//! Several vehicles on one simulated mission: the fleet study behind `planner bench
//! --vehicles`.
//!
//! **Time.** Every vehicle starts at the scenario's launch cell at t = 0 and keeps its own
//! clock and energy ([`MissionClock`]); the simulation always advances the vehicle whose look
//! under way completes first. When a look completes it enters the map of the vehicle that made
//! it (in the coordinated fleet, the one map they all share) and that vehicle decides its next
//! cell on the map as it is then: the looks the others have under way are not in it yet, and
//! are instead their claims. A vehicle that passes its time limit or energy budget leaves the
//! search and its claim with it. The search ends for all when any vehicle finds the target.
//!
//! **The world is one.** The k-th look at a cell gives the same reading whichever vehicle
//! takes it ([`crate::sim`]'s common random numbers, counted over the fleet), so fleets of any
//! size and mode fly the same missions, paired.
//!
//! **Modes** ([`FleetMode`]): `coordinated` shares every look and rejected false alarm on one
//! map, and each vehicle's gain-rate planner leaves the cells the others have claimed (their
//! next look and the rest of their plan, [`planner::fleet::Claims`]) to them; `independent`
//! vehicles share nothing but the world; `split` gives each vehicle one of N equal strips of
//! columns, its own map being the prior restricted to its strip.
//!
//! **Fleet floor** ([`fly_fleet_floor`]): the floor of [`crate::floor`] taking N looks at a time,
//! the N best cells one after the other (each after the update of the one before), every batch
//! charged one floor look; a false alarm holds one of the N vehicles for Δ_f, which charges the
//! batch clock Δ_f/N.

use crate::floor::{FloorCost, floor_cell};
use crate::scenario::{MissionDraw, Scenario, StudyError};
use crate::sim::{MissionOutcome, Sensing, SimSensor, World};
use mission::grid::{CellId, Grid, start_cell};
use planner::belief::Belief;
use planner::fleet::Claims;
use planner::online::{MissionClock, MissionEnd, MissionParams};
use planner::planners::{Planner, PlannerKind, SearchState};
use planner::prior::Prior;
use serde::{Deserialize, Serialize};

/// How the vehicles of a simulated fleet work together.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FleetMode {
    /// One shared map and claims: the fleet form of the planner.
    Coordinated,
    /// Each vehicle on its own map; nothing shared.
    Independent,
    /// Each vehicle searches its own strip of columns.
    Split,
}

impl FleetMode {
    /// Every mode, in table order.
    pub const ALL: [FleetMode; 3] = [
        FleetMode::Coordinated,
        FleetMode::Independent,
        FleetMode::Split,
    ];

    /// Name in tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            FleetMode::Coordinated => "coordinated",
            FleetMode::Independent => "independent",
            FleetMode::Split => "split",
        }
    }
}

/// One vehicle of a simulated fleet.
struct Vehicle {
    id: String,
    planner: Box<dyn Planner>,
    /// Index of its map in the fleet's maps.
    map: usize,
    /// The cell it photographed last, or the launch cell.
    at: CellId,
    /// The cell of the look under way, and that leg's time and energy.
    next: CellId,
    leg_s: f64,
    leg_j: f64,
    clock: MissionClock,
    /// Left the search at a limit.
    out: Option<MissionEnd>,
}

impl Vehicle {
    /// When the look under way completes.
    fn due_s(&self) -> f64 {
        self.clock.time_s + self.leg_s
    }

    /// Energy used by `time_s`: its clock's, plus the share of the leg under way flown by then.
    fn energy_at(&self, time_s: f64) -> f64 {
        if self.out.is_some() || self.leg_s <= 0.0 {
            return self.clock.energy_j;
        }
        let share = ((time_s - self.clock.time_s) / self.leg_s).clamp(0.0, 1.0);
        self.clock.energy_j + share * self.leg_j
    }
}

/// The prior restricted to strip `k` of `n` equal strips of columns (uniform over the strip
/// when the prior gives it no mass).
fn strip_prior(grid: &Grid, prior: &Prior, k: usize, n: usize) -> Result<Prior, StudyError> {
    if n <= 1 {
        return Ok(prior.clone());
    }
    let (lo, hi) = (k * grid.cols / n, (k + 1) * grid.cols / n);
    let inside = |cell: CellId| (lo..hi).contains(&grid.col_row(cell).0);
    let mass: f64 = (0..grid.len())
        .filter(|&c| inside(c))
        .map(|c| prior.probabilities()[c])
        .sum();
    let weights = (0..grid.len())
        .map(|c| match (inside(c), mass > 0.0) {
            (false, _) => 0.0,
            (true, true) => prior.probabilities()[c],
            (true, false) => 1.0,
        })
        .collect();
    Ok(Prior::from_weights(grid, weights, "strip prior")?)
}

/// The fleet's maps: one shared, or one per vehicle.
fn fleet_maps(
    scenario: &Scenario,
    grid: &Grid,
    prior: &Prior,
    kind: &PlannerKind,
    vehicles: usize,
    mode: FleetMode,
) -> Result<Vec<Belief>, StudyError> {
    let sensor = scenario.planner_sensor;
    Ok(match mode {
        FleetMode::Coordinated => vec![kind.belief(grid, prior, sensor)?],
        FleetMode::Independent => vec![kind.belief(grid, prior, sensor)?; vehicles],
        FleetMode::Split => (0..vehicles)
            .map(|k| Ok(kind.belief(grid, &strip_prior(grid, prior, k, vehicles)?, sensor)?))
            .collect::<Result<_, StudyError>>()?,
    })
}

/// A simulated fleet in flight.
struct Fleet<'a> {
    grid: &'a Grid,
    params: MissionParams,
    mode: FleetMode,
    maps: Vec<Belief>,
    vehicles: Vec<Vehicle>,
    claims: Claims,
}

impl Fleet<'_> {
    /// Vehicle `v` decides its next cell at `now_s` and claims its plan.
    fn decide(&mut self, v: usize, now_s: f64) {
        let claimed = match self.mode {
            FleetMode::Coordinated => self.claims.active(&self.vehicles[v].id, now_s),
            _ => Vec::new(),
        };
        let vehicle = &mut self.vehicles[v];
        let next = vehicle.planner.next_cell(&SearchState {
            grid: self.grid,
            belief: &self.maps[vehicle.map],
            current: vehicle.at,
            kinematics: self.params.kinematics,
            claimed: &claimed,
        });
        let distance = self.grid.distance(vehicle.at, next);
        (vehicle.leg_s, vehicle.leg_j) = MissionClock::look_cost(distance, &self.params);
        vehicle.next = next;
        if self.mode == FleetMode::Coordinated {
            let plan = vehicle.planner.plan();
            let cells = if plan.is_empty() { &[next][..] } else { plan };
            self.claims.update(&vehicle.id, cells, now_s);
        }
    }

    /// The vehicle still searching whose look completes first.
    fn next_due(&self) -> Option<usize> {
        (0..self.vehicles.len())
            .filter(|&v| self.vehicles[v].out.is_none())
            .min_by(|&a, &b| {
                self.vehicles[a]
                    .due_s()
                    .total_cmp(&self.vehicles[b].due_s())
            })
    }

    /// The outcome at `time_s`: energy is the mean per vehicle, used by then.
    fn outcome(
        &self,
        end: MissionEnd,
        time_s: f64,
        looks: u32,
        false_alarms: u32,
    ) -> MissionOutcome {
        let energy: f64 = self.vehicles.iter().map(|v| v.energy_at(time_s)).sum();
        MissionOutcome {
            end,
            time_s,
            energy_j: energy / self.vehicles.len() as f64,
            looks,
            false_alarms,
        }
    }
}

/// Flies `vehicles` vehicles of planner `kind` in `mode` on one drawn mission (same prior,
/// target and world as [`crate::scenario::fly`]): time to find, mean energy per vehicle, the
/// fleet's looks and false alarms. One coordinated vehicle flies exactly the mission of
/// `scenario::fly`.
pub fn fly_fleet(
    scenario: &Scenario,
    grid: &Grid,
    draw: &MissionDraw,
    kind: &PlannerKind,
    vehicles: usize,
    mode: FleetMode,
) -> Result<MissionOutcome, StudyError> {
    let vehicles = vehicles.max(1);
    let params = scenario.mission_params();
    let maps = fleet_maps(scenario, grid, &draw.prior, kind, vehicles, mode)?;
    let start = start_cell(grid);
    let mut fleet_vehicles = Vec::with_capacity(vehicles);
    for v in 0..vehicles {
        let map = if maps.len() == 1 { 0 } else { v };
        fleet_vehicles.push(Vehicle {
            id: format!("uav{}", v + 1),
            planner: kind.build(grid, &maps[map], start)?,
            map,
            at: start,
            next: start,
            leg_s: 0.0,
            leg_j: 0.0,
            clock: MissionClock::default(),
            out: None,
        });
    }
    let mut fleet = Fleet {
        grid,
        params,
        mode,
        maps,
        vehicles: fleet_vehicles,
        claims: Claims::new(f64::INFINITY),
    };
    let mut world = World::new(grid, draw.target, scenario.sensing(draw.sensor_seed)?);
    for v in 0..vehicles {
        fleet.decide(v, 0.0);
    }
    let (mut looks, mut false_alarms) = (0u32, 0u32);
    let mut last_end = MissionEnd::TimeLimit;
    while let Some(v) = fleet.next_due() {
        let vehicle = &mut fleet.vehicles[v];
        vehicle.clock.charge(vehicle.leg_s, vehicle.leg_j);
        (vehicle.leg_s, vehicle.leg_j) = (0.0, 0.0);
        vehicle.at = vehicle.next;
        let (cell, map, now_s) = (vehicle.at, vehicle.map, vehicle.clock.time_s);
        looks += 1;
        if world.look(&mut fleet.maps[map], cell) {
            if cell == world.target() {
                return Ok(fleet.outcome(MissionEnd::Found, now_s, looks, false_alarms));
            }
            false_alarms += 1;
            fleet.vehicles[v].clock.ground_check(&params);
            fleet.maps[map].reject_false_alarm(cell);
        }
        let vehicle = &mut fleet.vehicles[v];
        if let Some(end) = vehicle.clock.limit_passed(&params) {
            vehicle.out = Some(end);
            last_end = end;
            fleet.claims.release(&vehicle.id);
            continue;
        }
        let now_s = vehicle.clock.time_s;
        fleet.decide(v, now_s);
    }
    let end_s = fleet
        .vehicles
        .iter()
        .map(|v| v.clock.time_s)
        .fold(0.0, f64::max);
    Ok(fleet.outcome(last_end, end_s, looks, false_alarms))
}

/// The fleet floor for `vehicles` vehicles on a drawn mission (see the module documentation):
/// it updates with the sensor's true rates, as [`crate::scenario::fly_floor`]; with one vehicle
/// it is that floor.
pub fn fly_fleet_floor(
    scenario: &Scenario,
    grid: &Grid,
    draw: &MissionDraw,
    vehicles: usize,
) -> Result<MissionOutcome, StudyError> {
    let n = vehicles.max(1);
    let params = scenario.mission_params();
    let cost = FloorCost::new(grid, &params);
    let mut belief = Belief::new(grid, &draw.prior, scenario.sensor, 1).with_pyramid(grid);
    let sensor = SimSensor {
        truth: scenario.sensor,
        seed: draw.sensor_seed,
    };
    let mut world = World::new(grid, draw.target, Sensing::rates(sensor));
    let mut clock = MissionClock::default();
    let (mut looks, mut false_alarms) = (0u32, 0u32);
    let (mut look_s, mut look_j) = (cost.first_look_s, cost.first_look_j);
    loop {
        // The batch's clock is one look; its energy is n looks, per vehicle one.
        clock.charge(look_s, look_j);
        for _ in 0..n {
            let cell = floor_cell(&belief)?;
            looks += 1;
            if world.look(&mut belief, cell) {
                if cell == world.target() {
                    return Ok(MissionOutcome {
                        end: MissionEnd::Found,
                        time_s: clock.time_s,
                        energy_j: clock.energy_j,
                        looks,
                        false_alarms,
                    });
                }
                false_alarms += 1;
                let hold_s = params.false_alarm_delay_s;
                clock.charge(hold_s / n as f64, params.energy.hover_j(hold_s) / n as f64);
                belief.reject_false_alarm(cell);
            }
        }
        if let Some(end) = clock.limit_passed(&params) {
            return Ok(MissionOutcome {
                end,
                time_s: clock.time_s,
                energy_j: clock.energy_j,
                looks,
                false_alarms,
            });
        }
        (look_s, look_j) = (cost.look_s, cost.look_j);
    }
}

/// Every fleet size and mode of a study on the same missions: `outcomes[k][i]` is series
/// `series[k]` on mission `i`.
pub struct FleetRun {
    /// (vehicles, mode) of each series; one vehicle appears once, as `coordinated`.
    pub series: Vec<(usize, FleetMode)>,
    /// Outcomes per series, per mission.
    pub outcomes: Vec<Vec<MissionOutcome>>,
    /// Fleet sizes of the study, ascending, and the fleet floor's outcomes for each.
    pub floors: Vec<(usize, Vec<MissionOutcome>)>,
}

impl FleetRun {
    /// The outcomes of `vehicles` vehicles in `mode` (one vehicle: any mode).
    pub fn outcomes_of(&self, vehicles: usize, mode: FleetMode) -> Option<&[MissionOutcome]> {
        let mode = if vehicles == 1 {
            FleetMode::Coordinated
        } else {
            mode
        };
        let k = self.series.iter().position(|&s| s == (vehicles, mode))?;
        Some(&self.outcomes[k])
    }
}

/// Flies `missions` missions of `scenario` with every fleet size in `sizes` (1 always
/// included) and every mode, and the fleet floor of each size, in parallel across cores.
pub fn run_fleet_scenario(
    scenario: &Scenario,
    kind: &PlannerKind,
    sizes: &[usize],
    missions: usize,
    seed: u64,
    on_mission: &(dyn Fn() + Sync),
) -> Result<FleetRun, StudyError> {
    use rayon::prelude::*;
    scenario.validate()?;
    let grid = scenario.grid()?;
    kind.validate(&grid)?;
    let raster = scenario.load_raster(&grid)?;
    let mut sizes: Vec<usize> = sizes
        .iter()
        .copied()
        .chain([1])
        .filter(|&n| n > 0)
        .collect();
    sizes.sort_unstable();
    sizes.dedup();
    let series: Vec<(usize, FleetMode)> = sizes
        .iter()
        .flat_map(|&n| {
            let modes: &[FleetMode] = if n == 1 {
                &FleetMode::ALL[..1]
            } else {
                &FleetMode::ALL
            };
            modes.iter().map(move |&m| (n, m))
        })
        .collect();
    // Each row: every series, then every fleet floor.
    let rows: Vec<Vec<MissionOutcome>> = (0..missions as u64)
        .into_par_iter()
        .map(|i| {
            let draw = crate::scenario::draw_mission(scenario, &grid, seed, i, raster.as_ref())?;
            let mut row = Vec::with_capacity(series.len() + sizes.len());
            for &(n, mode) in &series {
                row.push(fly_fleet(scenario, &grid, &draw, kind, n, mode)?);
            }
            for &n in &sizes {
                row.push(fly_fleet_floor(scenario, &grid, &draw, n)?);
            }
            on_mission();
            Ok(row)
        })
        .collect::<Result<_, StudyError>>()?;
    let column = |k: usize| rows.iter().map(|row| row[k]).collect::<Vec<_>>();
    Ok(FleetRun {
        outcomes: (0..series.len()).map(column).collect(),
        floors: sizes
            .iter()
            .enumerate()
            .map(|(j, &n)| (n, column(series.len() + j)))
            .collect(),
        series,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{self, draw_mission};

    #[test]
    fn one_coordinated_vehicle_flies_the_single_vehicle_mission() {
        let s = Scenario::by_name("paper-gmm").expect("scenario");
        let grid = s.grid().expect("grid");
        let kind = PlannerKind::gain_rate();
        for i in 0..4 {
            let draw = draw_mission(&s, &grid, 3, i, None).expect("draw");
            let alone = scenario::fly(&s, &grid, &draw, &kind, None).expect("fly");
            for mode in FleetMode::ALL {
                let fleet = fly_fleet(&s, &grid, &draw, &kind, 1, mode).expect("fleet");
                assert_eq!(fleet, alone, "mission {i}, {}", mode.name());
            }
            let floor = scenario::fly_floor(&s, &grid, &draw).expect("floor");
            let fleet_floor = fly_fleet_floor(&s, &grid, &draw, 1).expect("fleet floor");
            assert_eq!(fleet_floor, floor, "mission {i}: the floor");
        }
    }

    #[test]
    fn a_coordinated_fleet_finds_sooner_than_independent_vehicles() {
        let s = Scenario::by_name("paper-gmm").expect("scenario");
        let grid = s.grid().expect("grid");
        let kind = PlannerKind::gain_rate();
        let (mut coordinated, mut independent, mut alone) = (0.0, 0.0, 0.0);
        for i in 0..12 {
            let draw = draw_mission(&s, &grid, 1, i, None).expect("draw");
            let time = |n, mode| {
                let o = fly_fleet(&s, &grid, &draw, &kind, n, mode).expect("fleet");
                assert!(o.found(), "mission {i}, {n} {}", mode.name());
                o.time_s
            };
            alone += time(1, FleetMode::Coordinated);
            coordinated += time(4, FleetMode::Coordinated);
            independent += time(4, FleetMode::Independent);
        }
        assert!(
            coordinated < 0.5 * alone,
            "4 coordinated {coordinated} s against one vehicle's {alone} s"
        );
        assert!(
            coordinated < independent,
            "coordinated {coordinated} s, independent {independent} s"
        );
    }

    #[test]
    fn strips_cover_the_grid_once_and_keep_the_prior_inside() {
        let s = Scenario::by_name("paper-gu").expect("scenario");
        let grid = s.grid().expect("grid");
        let draw = draw_mission(&s, &grid, 1, 0, None).expect("draw");
        let strips: Vec<Prior> = (0..3)
            .map(|k| strip_prior(&grid, &draw.prior, k, 3).expect("strip"))
            .collect();
        for cell in 0..grid.len() {
            let owners: Vec<usize> = (0..3)
                .filter(|&k| strips[k].probabilities()[cell] > 0.0)
                .collect();
            assert_eq!(owners.len(), 1, "cell {cell} in strips {owners:?}");
        }
        // Within a strip the prior keeps its shape.
        let k = 1;
        let cells: Vec<CellId> = (0..grid.len())
            .filter(|&c| strips[k].probabilities()[c] > 0.0)
            .collect();
        let (a, b) = (cells[0], cells[cells.len() / 2]);
        let ratio = |p: &[f64]| p[a] / p[b];
        assert!(
            (ratio(strips[k].probabilities()) - ratio(draw.prior.probabilities())).abs() < 1e-9
        );
    }

    #[test]
    fn the_fleet_floor_is_faster_with_more_vehicles() {
        let s = Scenario::by_name("paper-gmm").expect("scenario");
        let grid = s.grid().expect("grid");
        let mut sums = [0.0; 3];
        for i in 0..8 {
            let draw = draw_mission(&s, &grid, 1, i, None).expect("draw");
            for (k, n) in [1, 2, 4].into_iter().enumerate() {
                sums[k] += fly_fleet_floor(&s, &grid, &draw, n).expect("floor").time_s;
            }
        }
        assert!(sums[1] < sums[0] && sums[2] < sums[1], "{sums:?}");
    }
}
