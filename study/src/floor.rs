//! The detection-time floor (DESIGN.md §7): a reference search that may jump to any cell,
//! always looks at the cell of largest detection probability p_i(1−e_d), applies the same
//! Bayesian update and false-alarm handling as the planners, and is charged for each look the
//! least time any real path can spend on one: hover plus the shorter cell side at cruise speed.
//!
//! For a stationary target, equal look costs and e_f = 0, looking at the most likely cell is
//! optimal (Blackwell; Matula 1967; Stone 1975); with equal e_d it even maximises the chance of
//! detection within every number of looks. A real path spends at least hover plus the shorter
//! cell side at cruise speed on every look at a cell other than the one it just photographed,
//! and at least the hover on the first look (the drone starts over the start cell), which is
//! what the floor charges. So no planner that never photographs one cell twice in a row has a
//! lower mean time to find. (A planner that does look twice in a row saves the flight on that
//! look; the gain-rate planner never does, the windowing planner only in a 1×1 region.)
//!
//! With e_f > 0 each false alarm also costs Δ_f and rules its cell out. The reference still
//! looks at the most likely cell, which is also the look that risks the least false-alarm
//! delay (that risk is e_f·(1−p_i)). We have no proof that this stays optimal; `tests/floor.rs`
//! checks by exhaustive search over every adaptive look policy on small grids, in the floor's
//! own cost model ([`FloorCost`]), that none does better, and the floor is reported as the
//! yardstick. The same tests pin what [`run_floor`] charges to figures worked out by hand and
//! to the clock of a real path that flies the floor's own looks.

use crate::sim::{Looks, MissionOutcome, SimSensor};
use mission::grid::{CellId, Grid};
use planner::belief::Belief;
use planner::online::MissionParams;
use planner::planners::PlannerError;

/// What the floor charges per look: the least time and energy a real path can spend on one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorCost {
    /// The first look, at the start cell with no flight before it: the hover, seconds.
    pub first_look_s: f64,
    /// Every later look: hover plus the shorter cell side at cruise speed, seconds.
    pub look_s: f64,
    /// Energy of the first look (hover power over the hover), joules.
    pub first_look_j: f64,
    /// Energy of every later look (cruise over the shorter side, then the hover), joules.
    pub look_j: f64,
}

impl FloorCost {
    /// The floor's charges on `grid` for a mission of `params`.
    pub fn new(grid: &Grid, params: &MissionParams) -> FloorCost {
        let kin = params.kinematics;
        let hover_j = params.energy.hover_j(kin.hover_s);
        FloorCost {
            first_look_s: kin.hover_s,
            look_s: kin.min_look_s(grid),
            first_look_j: hover_j,
            look_j: params.energy.cruise_j(grid.min_step_m()) + hover_j,
        }
    }
}

/// The floor's choice: the cell of largest probability (ties to the lower-left), read from the
/// belief's pyramid in O(log M).
pub fn floor_cell(belief: &Belief) -> Result<CellId, PlannerError> {
    belief
        .pyramid()
        .map(|p| p.argmax())
        .ok_or(PlannerError::NeedsPyramid { planner: "floor" })
}

/// Flies the floor's reference search on a mission: same target, same sensor draws (common
/// random numbers) as [`crate::sim::run_mission`], looks at [`floor_cell`] and is charged
/// [`FloorCost`]. `belief` must carry a pyramid (made by [`Belief::with_pyramid`]); a belief
/// without one, of another grid, or a target off the grid is refused. `path`, when given,
/// receives every cell photographed, in order.
pub fn run_floor(
    grid: &Grid,
    belief: &mut Belief,
    target: CellId,
    sensor: SimSensor,
    params: &MissionParams,
    mut path: Option<&mut Vec<CellId>>,
) -> Result<MissionOutcome, PlannerError> {
    if belief.len() != grid.len() {
        return Err(PlannerError::GridMismatch {
            what: "belief",
            len: belief.len(),
            cells: grid.len(),
        });
    }
    if target >= grid.len() {
        return Err(PlannerError::CellOffGrid {
            what: "target",
            cell: target,
            cells: grid.len(),
        });
    }
    let cost = FloorCost::new(grid, params);
    let mut looks = Looks::new(grid, target, sensor, params);
    let (mut time_s, mut energy_j) = (cost.first_look_s, cost.first_look_j);
    loop {
        let cell = floor_cell(belief)?;
        if let Some(p) = path.as_deref_mut() {
            p.push(cell);
        }
        if let Some(outcome) = looks.look(belief, cell, time_s, energy_j) {
            return Ok(outcome);
        }
        (time_s, energy_j) = (cost.look_s, cost.look_j);
    }
}
