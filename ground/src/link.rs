//! The ground station's zenoh side: subscribes to every vehicle's topics under a prefix
//! (with the fleet messages the vehicles of one search share, `fleet-obs` and `fleet-claim`),
//! watches the stages' liveliness, asks a vehicle for a catch-up, and sends commands.
//! Decoded messages come out as [`GroundEvent`]s for [`crate::fleet::Fleet`]; a message that
//! cannot be read or is refused comes out as a [`LinkError`] naming its key and the reason.

use crate::fleet::GroundEvent;
use groundlink::keys::{Parsed, Topic, key, parse};
use groundlink::session::{SessionError, open_session};
use groundlink::wire::{
    AlertMsg, CatchUp, CommandMsg, DetectionMsg, FleetMsg, FleetMsgError, FleetMsgKind, MapDelta,
    PoseMsg, ReplyMsg, StatusMsg, WaypointMsg,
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
    /// A fleet message was refused: the picture never sees it.
    #[error("fleet message on {key} refused: {reason}")]
    Fleet {
        /// Its key.
        key: String,
        /// Why.
        reason: FleetRefusal,
    },
}

/// Why a fleet message (`fleet-obs`, `fleet-claim`) is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FleetRefusal {
    /// Not the JSON of a [`FleetMsg`].
    #[error("not a fleet message: {0}")]
    Json(String),
    /// Its fields are not valid ([`FleetMsg::record`]'s checks: vehicle id, search
    /// fingerprint, sequence, likelihood ratio, claim length).
    #[error(transparent)]
    Invalid(#[from] FleetMsgError),
    /// It names another vehicle than the key's: a vehicle speaks only in its own tree.
    #[error("it names vehicle {named:?}, but the key is {key_vehicle:?}'s")]
    OtherVehicle {
        /// The vehicle the message names.
        named: String,
        /// The vehicle of the key.
        key_vehicle: String,
    },
    /// A claim on `fleet-obs` or an observation on `fleet-claim`.
    #[error("a {kind} message does not belong on {topic}")]
    WrongTopic {
        /// The message's kind, as the wire spells it.
        kind: &'static str,
        /// The topic it came on.
        topic: &'static str,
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

/// Reads a fleet message that came on `topic` under `vehicle`'s key: valid, from that
/// vehicle, and of a kind that belongs on that topic (a claim on `fleet-claim`, an
/// observation on `fleet-obs`).
fn decode_fleet(
    key: &str,
    vehicle: &str,
    topic: Topic,
    payload: &[u8],
) -> Result<FleetMsg, LinkError> {
    let refuse = |reason: FleetRefusal| LinkError::Fleet {
        key: key.to_owned(),
        reason,
    };
    let m: FleetMsg =
        serde_json::from_slice(payload).map_err(|e| refuse(FleetRefusal::Json(e.to_string())))?;
    m.record().map_err(|e| refuse(e.into()))?;
    if m.vehicle != vehicle {
        return Err(refuse(FleetRefusal::OtherVehicle {
            named: m.vehicle,
            key_vehicle: vehicle.to_owned(),
        }));
    }
    let is_claim = m.kind == FleetMsgKind::Claim;
    if is_claim != (topic == Topic::FleetClaim) {
        let kind = match m.kind {
            FleetMsgKind::Look => "look",
            FleetMsgKind::Rejected => "rejected",
            FleetMsgKind::Confirmed => "confirmed",
            FleetMsgKind::Claim => "claim",
        };
        return Err(refuse(FleetRefusal::WrongTopic {
            kind,
            topic: topic.name(),
        }));
    }
    Ok(m)
}

impl GroundLink {
    /// Opens the session and subscribes to every vehicle under the prefix: the topics a
    /// vehicle publishes for the ground and the fleet messages it shares with its search.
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
        for topic in Topic::FROM_VEHICLE.into_iter().chain(Topic::FLEET) {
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
            Parsed::Topic { topic, vehicle } => match topic {
                Topic::Pose => decode::<PoseMsg>(k, p).map(GroundEvent::Pose),
                Topic::Status => decode::<StatusMsg>(k, p).map(GroundEvent::Status),
                Topic::Detection => decode::<DetectionMsg>(k, p).map(GroundEvent::Detection),
                Topic::Alert => decode::<AlertMsg>(k, p).map(GroundEvent::Alert),
                Topic::Map => decode::<MapDelta>(k, p).map(GroundEvent::Map),
                Topic::Waypoint => decode::<WaypointMsg>(k, p).map(GroundEvent::Waypoint),
                Topic::Reply => decode::<ReplyMsg>(k, p).map(GroundEvent::Reply),
                Topic::FleetObs | Topic::FleetClaim => {
                    decode_fleet(k, &vehicle, topic, p).map(GroundEvent::Fleet)
                }
                Topic::Command | Topic::State | Topic::FleetHistory => return None,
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

#[cfg(test)]
mod tests {
    use super::*;

    const SEARCH: &str = "00000000deadbeef";

    fn claim(vehicle: &str, cells: &[u32]) -> FleetMsg {
        FleetMsg {
            vehicle: vehicle.into(),
            search: SEARCH.into(),
            kind: FleetMsgKind::Claim,
            seq: 0,
            cell: 0,
            ratio: None,
            time_s: 3.0,
            cells: cells.to_vec(),
        }
    }

    fn refusal(key: &str, vehicle: &str, topic: Topic, payload: &[u8]) -> FleetRefusal {
        match decode_fleet(key, vehicle, topic, payload) {
            Err(LinkError::Fleet { key: k, reason }) if k == key => reason,
            other => panic!("{key}: not refused with its key: {other:?}"),
        }
    }

    #[test]
    fn fleet_messages_are_read_only_from_their_own_vehicle_and_topic() {
        let json = |m: &FleetMsg| serde_json::to_vec(m).expect("json");
        let good = claim("uav2", &[4, 5]);
        let read = decode_fleet(
            "sar/uav2/fleet-claim",
            "uav2",
            Topic::FleetClaim,
            &json(&good),
        );
        assert_eq!(read.expect("a good claim"), good);
        let key = "sar/uav1/fleet-claim";
        assert_eq!(
            refusal(key, "uav1", Topic::FleetClaim, &json(&good)),
            FleetRefusal::OtherVehicle {
                named: "uav2".into(),
                key_vehicle: "uav1".into()
            }
        );
        let obs_key = "sar/uav2/fleet-obs";
        let r = refusal(obs_key, "uav2", Topic::FleetObs, &json(&good));
        assert_eq!(
            r.to_string(),
            "a claim message does not belong on fleet-obs"
        );
        let look = FleetMsg {
            kind: FleetMsgKind::Look,
            seq: 1,
            ratio: Some(0.5),
            cells: vec![],
            ..good.clone()
        };
        let r = refusal(
            "sar/uav2/fleet-claim",
            "uav2",
            Topic::FleetClaim,
            &json(&look),
        );
        assert_eq!(
            r.to_string(),
            "a look message does not belong on fleet-claim"
        );
        let r = refusal(obs_key, "uav2", Topic::FleetObs, b"{\"vehicle\":");
        assert!(matches!(r, FleetRefusal::Json(_)), "{r:?}");
        let long = claim("uav2", &[1; 17]);
        let r = refusal(
            "sar/uav2/fleet-claim",
            "uav2",
            Topic::FleetClaim,
            &json(&long),
        );
        assert!(r.to_string().contains("17 cells, at most 16"), "{r}");
    }
}
