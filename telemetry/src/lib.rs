//! Telemetry: the vehicle's bridge from its iceoryx2 topics to zenoh (the `telemetry-stage`
//! binary, one more stage under launch), and the ground station (`ground`) that follows one or
//! several vehicles, shows the search on a web page and sends the ground team's commands back.
//!
//! Domain and transport are apart. [`wire`] and [`keys`] say what travels and where. On the
//! vehicle, [`bridge`] keeps the map, the alerts and the frames between messages and checks
//! commands; [`node`] is the stage's loop. On the ground, [`ground`] is the station's picture
//! of the fleet, [`link`] its zenoh side and [`web`] its local web page; [`record`] writes the picture to MCAP for
//! Foxglove, [`plan`] exports a vehicle's search as a QGroundControl plan. [`session`] opens
//! zenoh sessions for both sides, with [`security`]'s mutual TLS and access control.

pub mod bridge;
pub mod ground;
pub mod keys;
pub mod link;
pub mod node;
pub mod plan;
pub mod record;
pub mod security;
pub mod session;
pub mod web;
pub mod wire;
