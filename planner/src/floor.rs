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
//! own cost model, that none does better, and the floor is reported as the yardstick.

use crate::belief::Belief;
use crate::grid::Grid;
use crate::sim::{Looks, MissionOutcome, MissionParams, SimSensor};

/// Flies the floor's reference search on a mission: same target, same sensor draws (common
/// random numbers) as [`crate::sim::run_mission`]. `belief` must carry a pyramid
/// ([`Belief::with_pyramid`]) so that the most likely cell is found in O(log M).
pub fn run_floor(
    grid: &Grid,
    belief: &mut Belief,
    target: usize,
    sensor: SimSensor,
    params: &MissionParams,
) -> MissionOutcome {
    assert!(
        belief.pyramid().is_some(),
        "the floor needs a belief with a pyramid"
    );
    let kin = params.kinematics;
    let look_s = kin.min_look_s(grid);
    let look_j = params.energy.cruise_j(grid.min_step_m()) + params.energy.hover_j(kin.hover_s);
    let mut looks = Looks::new(grid, target, sensor, params);
    // The first look can be at the start cell, with no flight before it.
    let (mut time_s, mut energy_j) = (kin.hover_s, params.energy.hover_j(kin.hover_s));
    loop {
        let cell = belief.pyramid().map_or(0, |p| p.argmax());
        if let Some(outcome) = looks.look(belief, cell, time_s, energy_j) {
            return outcome;
        }
        (time_s, energy_j) = (look_s, look_j);
    }
}
