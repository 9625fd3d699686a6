//! The paper's Monte Carlo study, apart from the flying planner: the simulator that flies a
//! planner against a simulated sensor ([`sim`]), the detection-time floor every planner is
//! measured against ([`floor`]), and the scenarios with their seeded mission draws,
//! rayon-parallel runs and paired summaries ([`scenario`]), and the same missions flown by a fleet
//! of several vehicles ([`fleet`]). The `planner` binary (`planner
//! bench`, `planner operating-point`) prints its tables and draws its figures.
//!
//! It flies the planner crate's own planners, belief and energy model, so what it measures is
//! what the vehicle flies; the vehicle links none of this crate.

pub mod fleet;
pub mod floor;
pub mod scenario;
pub mod sim;
