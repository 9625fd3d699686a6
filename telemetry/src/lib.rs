//! Telemetry: the vehicle's bridge from its iceoryx2 topics to zenoh (the `telemetry-stage`
//! binary, one more stage under launch), and the ground station (`ground`) that follows one or
//! several vehicles, shows the search on a web page and sends the ground team's commands back.
//!
//! Domain and transport are apart: [`wire`] and [`keys`] say what travels and where,
//! [`ground`] is the ground station's picture of the fleet.

pub mod ground;
pub mod keys;
pub mod security;
pub mod wire;
