//! Half-made services, as a process killed at the wrong instant leaves them, are recognised,
//! removed and created anew by the next opener; a service in use is never touched; every
//! service a vehicle opens is one that the repair knows; a service no restart can open is
//! refused as such.
//!
//! The half-made states are laid down exactly as iceoryx2 leaves them: a service's static config
//! file written back after the service was removed (read-only: finished, no dynamic config, as
//! a kill during removal leaves it; read-write: never finished, as a kill during creation).

use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use std::os::unix::fs::PermissionsExt;
use std::path::PathBuf;
use transport::repair::{self, ServiceState, VehicleService};
use transport::{Link, TransportError, service_name};

fn vehicle(test: &str) -> String {
    format!("rp{test}{}", std::process::id())
}

fn map_service(vehicle: &str) -> VehicleService {
    VehicleService {
        name: service_name(vehicle, "map"),
        pattern: MessagingPattern::PublishSubscribe,
    }
}

/// Removes the file of a half-made service when the test ends, also when it fails (when the
/// repair works, it is gone already).
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Creates vehicle `vehicle`'s `map` service, keeps its static config, removes the service,
/// and writes the file back with `mode`: the state a kill between two steps leaves.
fn half_made_map(vehicle: &str, mode: u32) -> RemoveOnDrop {
    let service = map_service(vehicle);
    let path = repair::static_config_path(&service).expect("path");
    let bytes = {
        let link = Link::open(vehicle, "maker").expect("node");
        let _outbox = link.outbox::<messages::MapChange>().expect("map service");
        std::fs::read(&path).expect("the static config is where the repair looks for it")
    };
    assert_eq!(
        repair::inspect(&service).expect("inspect"),
        ServiceState::Absent,
        "the service went with its last user"
    );
    std::fs::write(&path, bytes).expect("write back");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("mode");
    RemoveOnDrop(path)
}

fn assert_nothing_left(vehicle: &str) {
    let left = repair::leftovers(vehicle).expect("leftovers");
    assert!(left.is_empty(), "left of {vehicle}: {left:?}");
}

#[test]
fn a_service_cut_short_in_its_removal_is_removed_and_created_anew() {
    let v = vehicle("rm");
    let _cleanup = half_made_map(&v, 0o444);
    assert_eq!(
        repair::inspect(&map_service(&v)).expect("inspect"),
        ServiceState::NoDynamicConfig
    );
    {
        let link = Link::open(&v, "planner").expect("node");
        let outbox = link
            .outbox::<messages::MapChange>()
            .expect("the half-made service is repaired and opened");
        let inbox = link.inbox::<messages::MapChange>().expect("a receiver too");
        outbox.send(messages::MapChange::default()).expect("send");
        assert_eq!(
            inbox.drain().expect("drain").len(),
            1,
            "the new service works"
        );
        assert_eq!(
            repair::inspect(&map_service(&v)).expect("inspect"),
            ServiceState::InUse
        );
    }
    assert_nothing_left(&v);
}

#[test]
fn a_service_never_finished_in_its_creation_is_removed_and_created_anew() {
    let v = vehicle("cr");
    let _cleanup = half_made_map(&v, 0o600);
    assert_eq!(
        repair::inspect(&map_service(&v)).expect("inspect"),
        ServiceState::Unfinished
    );
    {
        let link = Link::open(&v, "telemetry").expect("node");
        link.inbox::<messages::MapChange>()
            .expect("the unfinished service is repaired and opened");
    }
    assert_nothing_left(&v);
}

#[test]
fn launch_s_repair_removes_every_half_made_service_of_a_vehicle_and_nothing_in_use() {
    let v = vehicle("all");
    let _cleanup = half_made_map(&v, 0o444);
    let link = Link::open(&v, "camera").expect("node");
    let _waypoints = link
        .inbox::<messages::Waypoint>()
        .expect("a service in use");
    let repaired = repair::repair_vehicle(&v).expect("repair");
    assert_eq!(
        repaired,
        vec![repair::Repaired {
            service: service_name(&v, "map"),
            state: ServiceState::NoDynamicConfig
        }]
    );
    let waypoints = VehicleService {
        name: service_name(&v, "waypoints"),
        pattern: MessagingPattern::PublishSubscribe,
    };
    assert_eq!(
        repair::inspect(&waypoints).expect("inspect"),
        ServiceState::InUse
    );
    assert!(
        repair::repair_vehicle(&v).expect("again").is_empty(),
        "nothing half-made is left"
    );
    drop(_waypoints);
    drop(link);
    assert_nothing_left(&v);
}

#[test]
fn every_service_a_vehicle_opens_is_one_the_repair_knows() {
    let v = vehicle("known");
    let link = Link::open(&v, "all").expect("node");
    let _ports = (
        link.outbox::<messages::Waypoint>().expect("waypoints"),
        link.inbox::<messages::Detection>().expect("detections"),
        link.inbox::<messages::Command>().expect("commands"),
        link.inbox::<messages::CommandReply>().expect("replies"),
        link.inbox::<messages::AlertEvent>().expect("alerts"),
        link.inbox::<messages::MapChange>().expect("map"),
        link.inbox::<messages::MissionStatus>().expect("status"),
        link.inbox::<messages::AutopilotState>().expect("autopilot"),
        link.inbox::<messages::FleetOut>().expect("fleet out"),
        link.inbox::<messages::FleetIn>().expect("fleet in"),
        link.outbox::<messages::Heartbeat>().expect("heartbeat"),
        link.frame_inbox().expect("frames"),
        link.snapshot_inbox().expect("snapshots"),
    );
    let known = repair::vehicle_services(&v);
    let prefix = format!("drone/{v}/");
    let mut opened = Vec::new();
    transport::Ipc::list(iceoryx2::config::Config::global_config(), |s| {
        let name = s.static_details.name().to_string();
        if name.starts_with(&prefix) {
            opened.push((name, *s.static_details.messaging_pattern()));
        }
        CallbackProgression::Continue
    })
    .expect("list");
    assert!(
        opened.len() >= 15,
        "the ports above open their services: {:?}",
        opened.iter().map(|(n, _)| n).collect::<Vec<_>>()
    );
    for (name, pattern) in &opened {
        let p = match pattern {
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::Event(_) => {
                MessagingPattern::Event
            }
            _ => MessagingPattern::PublishSubscribe,
        };
        assert!(
            known.iter().any(|k| &k.name == name && k.pattern == p),
            "{name} ({p:?}) is opened but unknown to the repair"
        );
    }
    drop(_ports);
    drop(link);
    assert_nothing_left(&v);
}

#[test]
fn a_service_held_with_another_type_is_refused_as_no_restart_can_open_it() {
    let v = vehicle("type");
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<transport::Ipc>()
        .expect("node");
    let name = ServiceName::new(&service_name(&v, "map")).expect("name");
    let _other = node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .open_or_create()
        .expect("a map service of another type");
    let link = Link::open(&v, "planner").expect("node");
    let e = link.outbox::<messages::MapChange>().err().expect("refused");
    assert!(
        matches!(e, TransportError::Unopenable { .. }) && e.is_incurable(),
        "{e}"
    );
    assert!(e.to_string().contains(&service_name(&v, "map")), "{e}");
}
