//! What a vehicle and its ground station say to each other over zenoh, and how they connect.
//! The vehicle's side is the `telemetry` crate, the station's the `ground` crate; both speak
//! through this one.
//!
//! [`wire`] holds the JSON messages and [`keys`] the key expressions they travel under
//! (`<prefix>/<vehicle>/…`); [`session`] opens a zenoh session for either side with
//! [`security`]'s mutual TLS and access control (`config/access_control.json5` is the shipped
//! example).

pub mod keys;
pub mod security;
pub mod session;
pub mod wire;

use std::time::{SystemTime, UNIX_EPOCH};

/// zenoh refused an operation: what was being done, with zenoh's error as the source.
#[derive(Debug, thiserror::Error)]
#[error("zenoh could not {action}: {source}")]
pub struct ZenohError {
    /// What was being done.
    pub action: String,
    /// zenoh's error.
    #[source]
    pub source: zenoh::Error,
}

/// A `map_err` adapter: the [`ZenohError`] of `action`.
pub fn zenoh_error(action: impl Into<String>) -> impl FnOnce(zenoh::Error) -> ZenohError {
    let action = action.into();
    move |source| ZenohError { action, source }
}

/// Milliseconds since the Unix epoch now: the clock commands are issued and aged by.
pub fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Nanoseconds since the Unix epoch now.
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
