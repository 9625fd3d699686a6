//! One simulated mission, in one process: a target placed in a cell, a sensor that misses with
//! e_d and false-alarms with e_f, a delay Δ_f per false alarm, and the mission ends when the
//! target is found or the energy budget or the time limit runs out.
//!
//! Sensor outcomes are common random numbers: the outcome of the k-th look at cell i is a fixed
//! function of (mission seed, i, k), so two planners that look at the same cell the same number
//! of times see the same result, and comparisons between planners are paired.

use crate::belief::{Belief, SensorModel};
use crate::energy::FlightEnergy;
use crate::grid::{CellId, Grid};
use crate::planners::{Kinematics, Planner, SearchState};
use serde::{Deserialize, Serialize};

/// The parameters of a mission that are the same for every planner.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MissionParams {
    /// Cruise speed and hover time per photo.
    pub kinematics: Kinematics,
    /// Extra time per false alarm while the ground team checks the cell, seconds. The drone
    /// hovers meanwhile (charged at hover power).
    pub false_alarm_delay_s: f64,
    /// The mission is abandoned when its clock passes this, seconds.
    pub time_limit_s: f64,
    /// The mission is abandoned when the propulsion energy passes this, joules.
    pub energy_budget_j: f64,
    /// Power at cruise and in hover.
    pub energy: FlightEnergy,
}

/// Why a mission ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MissionEnd {
    /// The target was detected (and confirmed by the ground team).
    Found,
    /// The time limit ran out first.
    TimeLimit,
    /// The energy budget ran out first.
    EnergyBudget,
}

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

/// SplitMix64 finaliser: a well-mixed 64-bit hash, used to derive common random numbers.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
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

/// Flies one mission: asks `planner` for cells from `start` until the target is found or a
/// limit is hit, updating `belief` after every look. `path`, when given, receives every cell
/// photographed, in order.
pub fn run_mission(
    grid: &Grid,
    belief: &mut Belief,
    planner: &mut dyn Planner,
    start: CellId,
    target: CellId,
    sensor: SimSensor,
    params: &MissionParams,
    mut path: Option<&mut Vec<CellId>>,
) -> MissionOutcome {
    let kin = params.kinematics;
    let mut visits = vec![0u32; grid.len()];
    let mut current = start;
    let mut outcome = MissionOutcome {
        end: MissionEnd::TimeLimit,
        time_s: 0.0,
        energy_j: 0.0,
        looks: 0,
        false_alarms: 0,
    };
    loop {
        let next = planner.next_cell(&SearchState {
            grid,
            belief,
            current,
            kinematics: kin,
        });
        let distance = grid.distance(current, next);
        outcome.time_s += distance / kin.speed_mps + kin.hover_s;
        outcome.energy_j += params.energy.cruise_j(distance) + params.energy.hover_j(kin.hover_s);
        outcome.looks += 1;
        current = next;
        if let Some(p) = path.as_deref_mut() {
            p.push(next);
        }
        let visit = visits[next];
        visits[next] += 1;
        if sensor.detects(next, visit, target) {
            if next == target {
                outcome.end = MissionEnd::Found;
                return outcome;
            }
            outcome.false_alarms += 1;
            outcome.time_s += params.false_alarm_delay_s;
            outcome.energy_j += params.energy.hover_j(params.false_alarm_delay_s);
            belief.reject_false_alarm(next);
        } else {
            belief.observe_nothing(next);
        }
        if outcome.energy_j > params.energy_budget_j {
            outcome.end = MissionEnd::EnergyBudget;
            return outcome;
        }
        if outcome.time_s > params.time_limit_s {
            outcome.end = MissionEnd::TimeLimit;
            return outcome;
        }
    }
}
