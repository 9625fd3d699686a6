//! Telemetry: the vehicle's bridge from its iceoryx2 topics to zenoh (the `telemetry-stage`
//! binary, one more stage under launch), and the ground station (`ground`) that follows one or
//! several vehicles, shows the search on a web page and sends the ground team's commands back.
//!
//! Domain and transport are apart: [`wire`] and [`keys`] say what travels and where,
//! [`ground`] is the ground station's picture of the fleet; [`record`] writes it to MCAP for
//! Foxglove, [`plan`] exports a vehicle's search as a QGroundControl plan.

pub mod ground;
pub mod keys;
pub mod plan;
pub mod record;
pub mod wire;
