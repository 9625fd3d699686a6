//! Telemetry: the vehicle's bridge from its iceoryx2 topics to the ground over zenoh (the
//! `telemetry-stage` binary, one more stage under launch), and the ground's commands checked
//! and handed to the planner.
//!
//! Domain and transport are apart: [`bridge`] keeps the map mirror and its bounded-rate
//! deltas, the alerts and their photos, and checks commands; [`fleet`] and [`own_log`] keep
//! what a vehicle of a fleet shares with the others of its search (their records for the
//! planner, its own observations on disk); [`node`] is the stage's loop.
//! What travels and how the session is secured is the `groundlink` crate's; the station at
//! the other end is the `ground` crate.

pub mod bridge;
pub mod fleet;
pub mod node;
pub mod own_log;
