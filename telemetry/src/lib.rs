//! Telemetry: the vehicle's bridge from its iceoryx2 topics to zenoh (the `telemetry-stage`
//! binary, one more stage under launch), and the ground station (`ground`) that follows one or
//! several vehicles, shows the search on a web page and sends the ground team's commands back.
//!
//! Domain and transport are apart: [`wire`] and [`keys`] say what travels and where,
//! [`ground`] is the ground station's picture of the fleet, [`web`] its local web page.

// `GroundEvent::CatchUp` is far larger than the other events (clippy::large_enum_variant);
// ground.rs is owned elsewhere: boxing it is that owner's call, allowed here until then.
#[allow(clippy::large_enum_variant)]
pub mod ground;
pub mod keys;
pub mod web;
pub mod wire;
