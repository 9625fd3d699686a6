//! The zenoh key expressions of a vehicle, all under `<prefix>/<vehicle>/`, so that one
//! ground station can follow several vehicles (`<prefix>/*/…`) and an access-control rule can
//! name a vehicle's whole tree (`<prefix>/<vehicle>/**`).

/// Default key prefix.
pub const DEFAULT_PREFIX: &str = "sar";

/// One topic of a vehicle's tree.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    /// [`crate::wire::PoseMsg`], one per photo.
    Pose,
    /// [`crate::wire::StatusMsg`], one per look.
    Status,
    /// [`crate::wire::DetectionMsg`], one per frame classified.
    Detection,
    /// [`crate::wire::AlertMsg`], on opening and on closing.
    Alert,
    /// [`crate::wire::MapDelta`], at a bounded rate.
    Map,
    /// [`crate::wire::WaypointMsg`], one per waypoint sent.
    Waypoint,
    /// [`crate::wire::CommandMsg`], ground → vehicle.
    Command,
    /// [`crate::wire::ReplyMsg`], vehicle → ground.
    Reply,
    /// The queryable answering with a [`crate::wire::CatchUp`].
    State,
    /// [`crate::wire::FleetMsg`] observations of the vehicle, for the others of its search.
    FleetObs,
    /// [`crate::wire::FleetMsg`] claims of the vehicle.
    FleetClaim,
    /// The queryable answering with the vehicle's own observations after a sequence
    /// (`?after=<seq>`): how a vehicle that rejoins catches up.
    FleetHistory,
}

impl Topic {
    /// Every topic the vehicle publishes (the ground subscribes to these).
    pub const FROM_VEHICLE: [Topic; 7] = [
        Topic::Pose,
        Topic::Status,
        Topic::Detection,
        Topic::Alert,
        Topic::Map,
        Topic::Waypoint,
        Topic::Reply,
    ];

    /// What the vehicles of one search say to each other (every vehicle subscribes to these
    /// under `<prefix>/*/`; a ground station may follow them too).
    pub const FLEET: [Topic; 2] = [Topic::FleetObs, Topic::FleetClaim];

    /// The key's last component.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Pose => "pose",
            Topic::Status => "status",
            Topic::Detection => "detection",
            Topic::Alert => "alert",
            Topic::Map => "map",
            Topic::Waypoint => "waypoint",
            Topic::Command => "cmd",
            Topic::Reply => "reply",
            Topic::State => "state",
            Topic::FleetObs => "fleet-obs",
            Topic::FleetClaim => "fleet-claim",
            Topic::FleetHistory => "fleet-history",
        }
    }

    /// What zenoh does when the link cannot take a message of this topic now. Poses,
    /// detections and fleet claims are superseded by the next one and may be dropped (zenoh's default, after
    /// 1 ms); a lost status, alert, map delta, waypoint, command or reply changes what the
    /// ground knows or does, so those wait for the link (up to zenoh's `wait_before_close`).
    /// On a starved 2-core vehicle the 1 ms drop lost the final status and command replies.
    pub fn congestion_control(self) -> zenoh::qos::CongestionControl {
        match self {
            Topic::Pose | Topic::Detection | Topic::FleetClaim => {
                zenoh::qos::CongestionControl::Drop
            }
            _ => zenoh::qos::CongestionControl::Block,
        }
    }

    /// The topic named `name`, if any.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::FROM_VEHICLE
            .into_iter()
            .chain([Topic::Command, Topic::State])
            .chain(Topic::FLEET)
            .chain([Topic::FleetHistory])
            .find(|t| t.name() == name)
    }
}

/// `<prefix>/<vehicle>/<topic>`.
pub fn key(prefix: &str, vehicle: &str, topic: Topic) -> String {
    format!("{prefix}/{vehicle}/{}", topic.name())
}

/// `<prefix>/<vehicle>/alive/<stage>`: the liveliness token of a stage.
pub fn alive_key(prefix: &str, vehicle: &str, stage: &str) -> String {
    format!("{prefix}/{vehicle}/alive/{stage}")
}

/// What a key of a vehicle's tree names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Parsed {
    /// A topic of `vehicle`.
    Topic {
        /// The vehicle.
        vehicle: String,
        /// The topic.
        topic: Topic,
    },
    /// The liveliness token of `stage` on `vehicle`.
    Alive {
        /// The vehicle.
        vehicle: String,
        /// The stage.
        stage: String,
    },
}

/// Reads a key under `prefix`; `None` for a key outside the vehicles' trees.
pub fn parse(prefix: &str, key: &str) -> Option<Parsed> {
    let rest = key.strip_prefix(prefix)?.strip_prefix('/')?;
    let mut parts = rest.split('/');
    let vehicle = parts.next().filter(|v| !v.is_empty())?.to_owned();
    match (parts.next()?, parts.next(), parts.next()) {
        ("alive", Some(stage), None) if !stage.is_empty() => Some(Parsed::Alive {
            vehicle,
            stage: stage.to_owned(),
        }),
        (name, None, None) => Topic::from_name(name).map(|topic| Parsed::Topic { vehicle, topic }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use zenoh::qos::CongestionControl;

    #[test]
    fn only_superseded_topics_may_be_dropped_on_a_congested_link() {
        for topic in [
            Topic::Status,
            Topic::Alert,
            Topic::Map,
            Topic::Waypoint,
            Topic::Command,
            Topic::Reply,
        ] {
            assert_eq!(
                topic.congestion_control(),
                CongestionControl::Block,
                "{topic:?}"
            );
        }
        for topic in [Topic::Pose, Topic::Detection] {
            assert_eq!(
                topic.congestion_control(),
                CongestionControl::Drop,
                "{topic:?}"
            );
        }
    }

    #[test]
    fn keys_round_trip_and_foreign_keys_are_refused() {
        for topic in Topic::FROM_VEHICLE {
            assert_eq!(
                parse("sar", &key("sar", "uav1", topic)),
                Some(Parsed::Topic {
                    vehicle: "uav1".into(),
                    topic
                })
            );
        }
        assert_eq!(
            parse("sar", &alive_key("sar", "uav1", "camera")),
            Some(Parsed::Alive {
                vehicle: "uav1".into(),
                stage: "camera".into()
            })
        );
        assert_eq!(parse("sar", "other/uav1/pose"), None);
        assert_eq!(parse("sar", "sar/uav1/unknown"), None);
        assert_eq!(parse("sar", "sar/uav1/alive/camera/extra"), None);
        assert_eq!(parse("sar", "sar//pose"), None);
    }
}
