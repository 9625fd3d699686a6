//! The flying planner of the search drone: the probability map over the mission's grid
//! (`mission::grid`), the paper's Bayesian update ([`belief`]), the evidence of a detector's
//! score and the policy that calls the ground team ([`evidence`]), the search planners (Naive,
//! Zigzag, Lin & Goodrich 2014, the paper's windowing planner and our gain-rate planner), the
//! rotary-wing energy model, and what the vehicle's planner stage flies: the online mission
//! ([`online`]), its journal ([`journal`]), the set-up from a mission file ([`setup`]) and the
//! stage's loop ([`node`]); for a fleet, the observations the vehicles share and the cells they
//! claim ([`fleet`]). The Monte Carlo study that flies these planners in simulation is
//! the `study` crate.
//!
//! Paper: Khosravi, Arora, Enayati, Pishro-Nik, "A Search and Detection Autonomous Drone
//! System: from Design to Implementation". Equation names in doc comments are the paper's
//! LaTeX labels.

pub mod belief;
pub mod energy;
pub mod evidence;
pub mod fleet;
pub mod ground_check;
pub mod journal;
pub mod node;
pub mod online;
pub mod planners;
pub mod prior;
pub mod pyramid;
pub mod setup;
