//! The ground station: it follows one or several vehicles over zenoh, shows each search on a
//! live web page, and sends the ground team's commands back (the `ground` binary).
//!
//! [`fleet`] is the station's picture of its vehicles (map, path, alerts, stages, replies),
//! kept apart from how it is fed: [`link`] is its zenoh side (subscriptions, catch-ups, commands
//! resent until answered), [`web`] its local web page and JSON API, [`record`] writes the
//! picture to MCAP for Foxglove, and [`plan`] exports a vehicle's search as a QGroundControl
//! plan; [`health`] says whether the station has a link, to whom, and what was refused;
//! [`geo`] places a vehicle's cells on the Earth; [`basemap`] serves the map's tiles. What travels, and how sessions are secured, is the `groundlink` crate's.

pub mod basemap;
pub mod fleet;
pub mod geo;
pub mod health;
pub mod link;
pub mod plan;
pub mod record;
pub mod web;
