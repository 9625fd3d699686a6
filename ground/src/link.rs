//! The ground station's zenoh side: subscribes to every vehicle's topics under a prefix,
//! watches the stages' liveliness, asks a vehicle for a catch-up, and sends commands.
//! Decoded messages come out as [`GroundEvent`]s for [`crate::fleet::Fleet`].

use crate::fleet::GroundEvent;
use groundlink::keys::{Parsed, Topic, key, parse};
use groundlink::session::{SessionError, open_session};
use groundlink::wire::{
    AlertMsg, CatchUp, CommandMsg, DetectionMsg, MapDelta, PoseMsg, ReplyMsg, StatusMsg,
    WaypointMsg,
};
use groundlink::{ZenohError, zenoh_error};
use mission::TlsConfig;
use serde::de::DeserializeOwned;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;
use zenoh::Wait;
use zenoh::sample::SampleKind;

/// Why the ground link failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The session could not be set up.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// zenoh refused an operation.
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
    /// A message could not be read.
    #[error("message on {key}: {reason}")]
    Decode {
        /// Its key.
        key: String,
        /// Why.
        reason: String,
    },
    /// A catch-up query got no usable answer.
    #[error("catch-up of {vehicle}: {reason}")]
    CatchUp {
        /// The vehicle.
        vehicle: String,
        /// Why.
        reason: String,
    },
}

/// How a ground station connects.
#[derive(Clone, Debug, Default)]
pub struct GroundSettings {
    /// zenoh mode: `peer` (LAN, straight to the vehicles) or `client` (through a router).
    pub mode: String,
    /// Endpoints to listen on (a vehicle may connect to the ground station).
    pub listen: Vec<String>,
    /// Endpoints to connect to (vehicles or a router).
    pub connect: Vec<String>,
    /// Key prefix.
    pub prefix: String,
    /// TLS files, for `tls/` endpoints.
    pub tls: Option<TlsConfig>,
    /// Access-control file.
    pub access_control: Option<PathBuf>,
}

/// What one sample was, before decoding.
struct Raw {
    key: String,
    payload: Vec<u8>,
    deleted: bool,
}

/// The ground station's zenoh session and its subscriptions.
pub struct GroundLink {
    session: zenoh::Session,
    prefix: String,
    rx: mpsc::Receiver<Raw>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _liveliness: zenoh::pubsub::Subscriber<()>,
}

fn decode<T: DeserializeOwned>(key: &str, payload: &[u8]) -> Result<T, LinkError> {
    serde_json::from_slice(payload).map_err(|e| LinkError::Decode {
        key: key.to_owned(),
        reason: e.to_string(),
    })
}

impl GroundLink {
    /// Opens the session and subscribes to every vehicle under the prefix.
    pub fn open(settings: &GroundSettings) -> Result<GroundLink, LinkError> {
        let session = open_session(
            &settings.mode,
            &settings.listen,
            &settings.connect,
            settings.tls.as_ref(),
            settings.access_control.as_deref(),
        )?;
        let (tx, rx) = mpsc::channel();
        let mut subscribers = Vec::new();
        for topic in Topic::FROM_VEHICLE {
            let tx = tx.clone();
            let sub = session
                .declare_subscriber(format!("{}/*/{}", settings.prefix, topic.name()))
                .callback(move |sample| {
                    let _ = tx.send(Raw {
                        key: sample.key_expr().as_str().to_owned(),
                        payload: sample.payload().to_bytes().into_owned(),
                        deleted: false,
                    });
                })
                .wait()
                .map_err(zenoh_error(format!("subscribe to {}", topic.name())))?;
            subscribers.push(sub);
        }
        let liveliness = session
            .liveliness()
            .declare_subscriber(format!("{}/*/alive/*", settings.prefix))
            .history(true)
            .callback(move |sample| {
                let _ = tx.send(Raw {
                    key: sample.key_expr().as_str().to_owned(),
                    payload: Vec::new(),
                    deleted: sample.kind() == SampleKind::Delete,
                });
            })
            .wait()
            .map_err(zenoh_error("watch the stages' liveliness"))?;
        Ok(GroundLink {
            session,
            prefix: settings.prefix.clone(),
            rx,
            _subscribers: subscribers,
            _liveliness: liveliness,
        })
    }

    /// The events received within `timeout` (at least one wait, then whatever is queued).
    /// A message that cannot be read comes back as an error beside the others.
    pub fn events(&self, timeout: Duration) -> Vec<Result<GroundEvent, LinkError>> {
        let mut out = Vec::new();
        let first = match self.rx.recv_timeout(timeout) {
            Ok(raw) => raw,
            Err(_) => return out,
        };
        for raw in std::iter::once(first).chain(self.rx.try_iter()) {
            if let Some(e) = self.decode(&raw) {
                out.push(e);
            }
        }
        out
    }

    fn decode(&self, raw: &Raw) -> Option<Result<GroundEvent, LinkError>> {
        let k = &raw.key;
        let p = &raw.payload;
        Some(match parse(&self.prefix, k)? {
            Parsed::Alive { vehicle, stage } => Ok(GroundEvent::Stage {
                vehicle,
                stage,
                alive: !raw.deleted,
            }),
            Parsed::Topic { topic, .. } => match topic {
                Topic::Pose => decode::<PoseMsg>(k, p).map(GroundEvent::Pose),
                Topic::Status => decode::<StatusMsg>(k, p).map(GroundEvent::Status),
                Topic::Detection => decode::<DetectionMsg>(k, p).map(GroundEvent::Detection),
                Topic::Alert => decode::<AlertMsg>(k, p).map(GroundEvent::Alert),
                Topic::Map => decode::<MapDelta>(k, p).map(GroundEvent::Map),
                Topic::Waypoint => decode::<WaypointMsg>(k, p).map(GroundEvent::Waypoint),
                Topic::Reply => decode::<ReplyMsg>(k, p).map(GroundEvent::Reply),
                Topic::Command | Topic::State => return None,
            },
        })
    }

    /// The zenoh ids of the routers and peers the session is connected to now.
    pub fn peers(&self) -> Vec<String> {
        let info = self.session.info();
        let mut out: Vec<String> = info.routers_zid().wait().map(|z| z.to_string()).collect();
        out.extend(info.peers_zid().wait().map(|z| z.to_string()));
        out
    }

    /// Asks `vehicle` for its whole state; waits at most `timeout`.
    pub fn catch_up(&self, vehicle: &str, timeout: Duration) -> Result<CatchUp, LinkError> {
        let bad = |reason: String| LinkError::CatchUp {
            vehicle: vehicle.to_owned(),
            reason,
        };
        let replies = self
            .session
            .get(key(&self.prefix, vehicle, Topic::State))
            .timeout(timeout)
            .wait()
            .map_err(zenoh_error("query a catch-up"))?;
        let mut last_error = "no answer".to_owned();
        while let Ok(reply) = replies.recv() {
            match reply.result() {
                Ok(sample) => {
                    let bytes = sample.payload().to_bytes();
                    return serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()));
                }
                Err(e) => {
                    last_error = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                }
            }
        }
        Err(bad(last_error))
    }

    /// Sends a command to `vehicle`.
    pub fn send(&self, vehicle: &str, command: &CommandMsg) -> Result<(), LinkError> {
        self.sender().send(vehicle, command)
    }

    /// Sends raw bytes on `vehicle`'s command key (for tests of malformed commands).
    pub fn send_raw(&self, vehicle: &str, bytes: Vec<u8>) -> Result<(), LinkError> {
        self.sender().send_raw(vehicle, bytes)
    }

    /// A handle that sends commands from any thread (the web page's).
    pub fn sender(&self) -> CommandSender {
        CommandSender {
            session: self.session.clone(),
            prefix: self.prefix.clone(),
        }
    }
}

/// Sends commands over the ground station's session; cheap to clone, usable from any thread.
#[derive(Clone)]
pub struct CommandSender {
    session: zenoh::Session,
    prefix: String,
}

impl CommandSender {
    /// Sends a command to `vehicle`.
    pub fn send(&self, vehicle: &str, command: &CommandMsg) -> Result<(), LinkError> {
        let bytes = serde_json::to_vec(command).map_err(|e| LinkError::Decode {
            key: key(&self.prefix, vehicle, Topic::Command),
            reason: e.to_string(),
        })?;
        self.send_raw(vehicle, bytes)
    }

    /// Sends raw bytes on `vehicle`'s command key.
    pub fn send_raw(&self, vehicle: &str, bytes: Vec<u8>) -> Result<(), LinkError> {
        self.session
            .put(key(&self.prefix, vehicle, Topic::Command), bytes)
            .congestion_control(Topic::Command.congestion_control())
            .wait()
            .map_err(zenoh_error("send a command"))?;
        Ok(())
    }
}
