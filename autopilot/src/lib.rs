//! The autopilot stage: the companion computer's link to the flight controller over MAVLink 2
//! (PX4, ArduPilot, anything that speaks MAVLink's mission protocol).
//!
//! - [`link`]: the connection (UDP, TCP or serial, through the `mavlink` crate), read by a
//!   thread that stamps every message with the companion's clock.
//! - [`protocol`]: the mission upload and the acknowledged command, as state machines with
//!   bounded retries, and the flight-mode commands of PX4 and ArduPilot.
//! - [`vehicle`]: the vehicle's heartbeat, position, attitude and battery.
//! - [`guard`]: the search area and the geofence; no waypoint outside them is sent.
//! - [`node`]: the stage's loop: the planner's waypoints in, each flown as a two-item mission
//!   (speed, waypoint) uploaded and started with acknowledgements checked; the vehicle's
//!   [`messages::AutopilotState`] out over iceoryx2 for the camera, which takes its photo when
//!   the autopilot reports the waypoint reached.
//!
//! Why a mission upload per waypoint rather than guided-mode repositioning: the mission
//! protocol is the one that PX4 and ArduPilot implement alike (guided repositioning is
//! MAV_CMD_DO_REPOSITION on PX4 and SET_POSITION_TARGET_GLOBAL_INT in GUIDED on ArduPilot);
//! every item is acknowledged; arrival is reported by the autopilot itself
//! (MISSION_ITEM_REACHED, after the hover time it holds there); and the autopilot keeps flying
//! its item if the link drops, instead of stopping when a stream of setpoints does.
//!
//! Safety: the stage never arms, takes off or lands; it refuses any waypoint outside the
//! search area or the geofence; when the planner goes quiet, or the link comes back after a
//! loss, it has the vehicle hold, and only the planner's next waypoint moves it again.

pub mod guard;
pub mod link;
pub mod node;
pub mod protocol;
pub mod vehicle;

/// Why the stage cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum AutopilotError {
    /// The mission file has no `[autopilot]` section or no geographic origin.
    #[error("the mission cannot fly with an autopilot: {0}")]
    Config(String),
    /// The link could not be opened (address in use, no such serial port).
    #[error("cannot open the MAVLink link {url}: {source}")]
    Open {
        /// The address.
        url: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A message could not be sent.
    #[error("cannot send to the autopilot: {0}")]
    Send(String),
    /// Shared memory could not be opened or used.
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
}

impl AutopilotError {
    /// Whether a restart would meet the same error (launch does not restart the stage).
    pub fn is_configuration(&self) -> bool {
        match self {
            Self::Config(_) | Self::Open { .. } => true,
            Self::Transport(e) => e.is_incurable(),
            _ => false,
        }
    }
}
