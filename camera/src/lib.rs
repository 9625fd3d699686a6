//! The camera stage of the search drone.
//!
//! The domain part ([`source`], [`Camera`]) knows what a camera does: it flies the simulated
//! vehicle to a waypoint and shows the frame seen there, replays a folder, or takes a live
//! camera's frame through a GStreamer pipeline ([`source::GstSource`], with its capture time on
//! the wall clock), writing each frame in place into a buffer it is given (an iceoryx2 loan in
//! flight, a `Vec` in a test). The
//! process part ([`node`]) subscribes to waypoints, publishes frames, sleeps on events and stops
//! on request; the binary `camera-stage` only reads the mission file and calls [`node::run`].

#![warn(missing_docs)]

mod camera;
mod error;
pub mod node;
pub mod pose;
pub mod source;

pub use camera::{Camera, check_frames};
pub use error::CameraError;
