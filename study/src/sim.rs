//! One simulated mission, in one process: a target placed in a cell, a sensor that misses with
//! e_d and false-alarms with e_f, a delay Δ_f per false alarm, and the mission ends when the
//! target is found or the energy budget or the time limit runs out.
//!
//! Sensor outcomes are common random numbers: the outcome of the k-th look at cell i is a fixed
//! function of (mission seed, i, k), so two planners that look at the same cell the same number
//! of times see the same result, and comparisons between planners are paired.

use mission::grid::{CellId, Grid};
use mission::mix64;
use planner::belief::{Belief, SensorModel};
use planner::online::{MissionClock, MissionEnd, MissionParams};
use planner::planners::{Planner, SearchState};
use serde::{Deserialize, Serialize};

/// The result of one mission.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MissionOutcome {
    /// How it ended.
    pub end: MissionEnd,
    /// Mission clock at the end, seconds (time to find when found).
    pub time_s: f64,
    /// Propulsion energy used, joules.
    pub energy_j: f64,
    /// Photos taken.
    pub looks: u32,
    /// False alarms raised (each cost Δ_f).
    pub false_alarms: u32,
}

impl MissionOutcome {
    /// True when the target was found.
    pub fn found(&self) -> bool {
        self.end == MissionEnd::Found
    }
}

/// The sensor of a simulated mission: true error rates and the seed of its common random numbers.
#[derive(Clone, Copy, Debug)]
pub struct SimSensor {
    /// The rates the detector really has (may differ from the planner's model).
    pub truth: SensorModel,
    /// Seed of this mission's sensor outcomes.
    pub seed: u64,
}

impl SimSensor {
    /// Uniform in [0, 1) for the `visit`-th look at `cell`.
    #[inline]
    fn uniform(&self, cell: CellId, visit: u32) -> f64 {
        let h = mix64(self.seed ^ mix64((cell as u64) << 32 | visit as u64));
        (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Whether the `visit`-th look at `cell` reports a detection.
    #[inline]
    pub fn detects(&self, cell: CellId, visit: u32, target: CellId) -> bool {
        let u = self.uniform(cell, visit);
        if cell == target {
            u >= self.truth.e_d
        } else {
            u < self.truth.e_f
        }
    }
}

/// The bookkeeping of one mission that the planners' missions and the floor share: the clock,
/// the energy, the sensor's answer to each look, the update and the limits.
pub(crate) struct Looks {
    visits: Vec<u32>,
    clock: MissionClock,
    outcome: MissionOutcome,
    sensor: SimSensor,
    target: CellId,
    params: MissionParams,
}

impl Looks {
    pub(crate) fn new(
        grid: &Grid,
        target: CellId,
        sensor: SimSensor,
        params: &MissionParams,
    ) -> Looks {
        Looks {
            visits: vec![0u32; grid.len()],
            clock: MissionClock::default(),
            outcome: MissionOutcome {
                end: MissionEnd::TimeLimit,
                time_s: 0.0,
                energy_j: 0.0,
                looks: 0,
                false_alarms: 0,
            },
            sensor,
            target,
            params: *params,
        }
    }

    /// One photo at `cell` after a flight of `time_s` and `energy_j` (hover included): asks the
    /// sensor, updates `belief`, charges a false alarm, and returns the outcome once the
    /// mission is over.
    pub(crate) fn look(
        &mut self,
        belief: &mut Belief,
        cell: CellId,
        time_s: f64,
        energy_j: f64,
    ) -> Option<MissionOutcome> {
        self.clock.charge(time_s, energy_j);
        let o = &mut self.outcome;
        o.looks += 1;
        let visit = self.visits[cell];
        self.visits[cell] += 1;
        let mut end = None;
        if self.sensor.detects(cell, visit, self.target) {
            if cell == self.target {
                end = Some(MissionEnd::Found);
            } else {
                o.false_alarms += 1;
                self.clock.ground_check(&self.params);
                belief.reject_false_alarm(cell);
            }
        } else {
            belief.observe_nothing(cell);
        }
        let end = end.or_else(|| self.clock.limit_passed(&self.params))?;
        o.end = end;
        o.time_s = self.clock.time_s;
        o.energy_j = self.clock.energy_j;
        Some(*o)
    }
}

/// Where a simulated mission starts and what it searches for.
#[derive(Clone, Copy, Debug)]
pub struct MissionSetup {
    /// The cell the drone starts over.
    pub start: CellId,
    /// The cell that holds the target.
    pub target: CellId,
    /// The simulated detector.
    pub sensor: SimSensor,
}

/// Flies one mission: asks `planner` for cells from `setup.start` until the target is found
/// or a limit is hit, updating `belief` after every look. `path`, when given, receives every
/// cell photographed, in order.
pub fn run_mission(
    grid: &Grid,
    belief: &mut Belief,
    planner: &mut dyn Planner,
    setup: MissionSetup,
    params: &MissionParams,
    mut path: Option<&mut Vec<CellId>>,
) -> MissionOutcome {
    let kin = params.kinematics;
    let mut looks = Looks::new(grid, setup.target, setup.sensor, params);
    let mut current = setup.start;
    loop {
        let next = planner.next_cell(&SearchState {
            grid,
            belief,
            current,
            kinematics: kin,
        });
        let distance = grid.distance(current, next);
        let (time_s, energy_j) = MissionClock::look_cost(distance, params);
        current = next;
        if let Some(p) = path.as_deref_mut() {
            p.push(next);
        }
        if let Some(outcome) = looks.look(belief, next, time_s, energy_j) {
            return outcome;
        }
    }
}
