//! What a killed stage can leave half-made in iceoryx2's files, how to tell, and how it is
//! removed so that the vehicle flies again.
//!
//! iceoryx2 creates a service in steps: a tag in the creating node's folder, the static config
//! (a file in `<root>/services/`, read-write while it is written, read-only once finished), the
//! dynamic config (shared memory in `/dev/shm`, where every user registers), and it removes one
//! in the reverse order when its last user leaves. A process killed between two steps leaves a
//! service that no one can open and no one cleans up: an opener waits out iceoryx2's creation
//! timeout and fails with `HangsInCreation`, and a creator finds that it already exists. The
//! states are told apart by [`inspect`]; [`repair`] removes the half-made ones of a vehicle.
//!
//! A half-made service is removed only when it is sure that no process uses it or is still
//! making it: no process is registered in it (a process that opened a service stays registered
//! in its dynamic config until it closes it, and one that is not finished cannot be opened), it
//! has stayed half-made for longer than iceoryx2's creation timeout (so its creator or remover
//! is dead, or hung, and launch kills a hung stage), and only one repair of a vehicle runs at a
//! time (the vehicle's repair lock). Services are named `drone/<vehicle>/…`, and only that
//! vehicle's stages open them.

use crate::lock::{self, Wait};
use crate::{Ipc, TransportError, all_events, all_topics, service_name};
use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use iceoryx2::service::service_hash::ServiceHash;
use std::path::PathBuf;
use std::time::Duration;

/// One iceoryx2 service of a vehicle: its name and messaging pattern (a topic has a
/// publish-subscribe service and an event service of its own name plus `/event`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VehicleService {
    /// The service name, `drone/<vehicle>/…`.
    pub name: String,
    /// Publish-subscribe or event.
    pub pattern: MessagingPattern,
}

/// Every service the stages of vehicle `vehicle` open: each topic's publish-subscribe service
/// and each wake-up event.
pub fn vehicle_services(vehicle: &str) -> Vec<VehicleService> {
    let topics = all_topics().into_iter().map(|t| VehicleService {
        name: service_name(vehicle, t),
        pattern: MessagingPattern::PublishSubscribe,
    });
    let events = all_events().into_iter().map(|e| VehicleService {
        name: event_service_name(vehicle, e),
        pattern: MessagingPattern::Event,
    });
    topics.chain(events).collect()
}

/// The name of event `event` of vehicle `vehicle`: `drone/<vehicle>/<event>/event`.
pub fn event_service_name(vehicle: &str, event: &str) -> String {
    format!("{}/event", service_name(vehicle, event))
}

/// What iceoryx2's files say of one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServiceState {
    /// Nothing of it exists.
    Absent,
    /// A live process is registered in it.
    InUse,
    /// Only dead processes are registered: iceoryx2's dead-node clean-up removes it.
    DeadUsers,
    /// Its static config was never finished: its creator died while writing it (or is writing
    /// it at this instant).
    Unfinished,
    /// Its static config is finished but its dynamic config is gone: its creator died before
    /// making it, or its last user died while removing the service.
    NoDynamicConfig,
    /// Its dynamic config has no one registered: its last user died while removing it.
    Abandoned,
    /// Its static config cannot be read (damaged).
    Corrupted,
}

impl ServiceState {
    /// Whether the service is in a state no one can open and no one cleans up.
    pub fn is_half_made(self) -> bool {
        matches!(
            self,
            ServiceState::Unfinished
                | ServiceState::NoDynamicConfig
                | ServiceState::Abandoned
                | ServiceState::Corrupted
        )
    }

    /// A few words for logs and reports.
    pub fn describe(self) -> &'static str {
        match self {
            ServiceState::Absent => "absent",
            ServiceState::InUse => "in use",
            ServiceState::DeadUsers => "used only by dead processes",
            ServiceState::Unfinished => {
                "left unfinished in creation (static config never finalised)"
            }
            ServiceState::NoDynamicConfig => {
                "left without its dynamic config (creation or removal cut short)"
            }
            ServiceState::Abandoned => "left with no one registered (removal cut short)",
            ServiceState::Corrupted => "corrupted (static config unreadable)",
        }
    }
}

/// The file of a service's static config: `<root>/<services>/<prefix><hash><suffix>` as
/// iceoryx2's global config lays it out (`/tmp/iceoryx2/services/iox2_<hash>.service`).
pub fn static_config_path(service: &VehicleService) -> Result<PathBuf, TransportError> {
    let global = &Config::global_config().global;
    let name = ServiceName::new(&service.name).map_err(|e| TransportError::Iceoryx {
        action: "name the service",
        service: service.name.clone(),
        message: format!("{e:?}"),
    })?;
    let hash = ServiceHash::new::<<Ipc as Service>::ServiceNameHasher>(&name, service.pattern);
    Ok(PathBuf::from(global.root_path().to_string())
        .join(global.service.directory.to_string())
        .join(format!(
            "{}{}{}",
            global.prefix,
            hash.as_str(),
            global.service.static_config_storage_suffix
        )))
}

/// Reads the state of `service` from iceoryx2's files.
pub fn inspect(service: &VehicleService) -> Result<ServiceState, TransportError> {
    set_log_level(LogLevel::Error);
    let path = static_config_path(service)?;
    let meta = match std::fs::metadata(&path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(ServiceState::Absent),
        Err(e) => return Err(TransportError::ServiceFiles { path, source: e }),
    };
    // iceoryx2 writes the static config owner-read-write and makes it read-only when finished.
    if std::os::unix::fs::PermissionsExt::mode(&meta.permissions()) & 0o200 != 0 {
        return Ok(ServiceState::Unfinished);
    }
    let name = ServiceName::new(&service.name).map_err(|e| TransportError::Iceoryx {
        action: "name the service",
        service: service.name.clone(),
        message: format!("{e:?}"),
    })?;
    let details = match Ipc::details(&name, Config::global_config(), service.pattern) {
        Ok(Some(d)) => d,
        // Removed between the two looks.
        Ok(None) => return Ok(ServiceState::Absent),
        Err(iceoryx2::service::ServiceDetailsError::InsufficientPermissions) => {
            return Err(TransportError::Iceoryx {
                action: "read the details of",
                service: service.name.clone(),
                message: "insufficient permissions".into(),
            });
        }
        Err(_) => return Ok(ServiceState::Corrupted),
    };
    Ok(match details.dynamic_details {
        None => ServiceState::NoDynamicConfig,
        Some(d) if d.nodes.is_empty() => ServiceState::Abandoned,
        Some(d) if d.nodes.iter().any(|n| matches!(n, NodeState::Alive(_))) => ServiceState::InUse,
        Some(_) => ServiceState::DeadUsers,
    })
}

/// A half-made service that [`repair`] removed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Repaired {
    /// The service name.
    pub service: String,
    /// What it was.
    pub state: ServiceState,
}

/// How long a service must stay half-made before it is taken for abandoned: iceoryx2's creation
/// timeout (the longest it lets an opener wait for a creator), and a margin.
pub fn settle_time() -> Duration {
    Config::global_config().global.creation_timeout + Duration::from_millis(200)
}

/// Removes every service of `services` (all of vehicle `vehicle`) that is half-made and stays
/// so for [`settle_time`], under the vehicle's repair lock, logging each. Fast when nothing is
/// half-made: it only reads the files then.
pub fn repair(vehicle: &str, services: &[VehicleService]) -> Result<Vec<Repaired>, TransportError> {
    let mut suspects = Vec::new();
    for s in services {
        if inspect(s)?.is_half_made() {
            suspects.push(s);
        }
    }
    if suspects.is_empty() {
        return Ok(Vec::new());
    }
    let holder = format!(
        "pid {} repairing vehicle {vehicle}'s services",
        std::process::id()
    );
    let _lock = lock::take(
        &lock::repair_lock_path(vehicle),
        &format!("vehicle {vehicle}'s services"),
        &holder,
        Wait::Yes,
    )?;
    std::thread::sleep(settle_time());
    let mut repaired = Vec::new();
    for s in suspects {
        let state = inspect(s)?;
        if !state.is_half_made() {
            continue;
        }
        remove(s, state)?;
        tracing::warn!(
            "removed iceoryx2 service {} of vehicle {vehicle}: it was {} (a process killed at that instant leaves it so); it is created anew",
            s.name,
            state.describe()
        );
        repaired.push(Repaired {
            service: s.name.clone(),
            state,
        });
    }
    Ok(repaired)
}

/// [`repair`] over every service of vehicle `vehicle`.
pub fn repair_vehicle(vehicle: &str) -> Result<Vec<Repaired>, TransportError> {
    repair(vehicle, &vehicle_services(vehicle))
}

/// Removes a half-made service's files.
fn remove(service: &VehicleService, state: ServiceState) -> Result<(), TransportError> {
    let fail = |message: String| TransportError::Iceoryx {
        action: "remove the half-made service",
        service: service.name.clone(),
        message,
    };
    if state == ServiceState::Unfinished {
        // iceoryx2 reads an unfinished static config as "no service" and so cannot remove it:
        // its file is all there is of the service (nothing was made after it).
        let path = static_config_path(service)?;
        return match std::fs::remove_file(&path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(TransportError::ServiceFiles { path, source: e }),
        };
    }
    let name = ServiceName::new(&service.name).map_err(|e| fail(format!("{e:?}")))?;
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| fail(format!("no node to remove it with: {e:?}")))?;
    // SAFETY: `force_remove_service` requires that no other process uses the service. The
    // caller, `repair`, only gets here for a service that (1) is half-made: no process is
    // registered in its dynamic config, or it has none (an opener registers before it can use
    // a service and stays registered until it closes it), or its static config cannot be
    // read, so no one could open it; (2) stayed so for longer than iceoryx2's creation timeout
    // with this vehicle's repair lock held, so it is not being created or removed by a live
    // process now (a creator finishes within that timeout, or is dead or hung, and launch
    // kills a hung stage), and no other repair of the vehicle runs; (3) is named
    // `drone/<vehicle>/…`, which only this vehicle's stages open, and launch's vehicle lock
    // admits one launch of the vehicle on this machine.
    unsafe { node.force_remove_service(&name, service.pattern) }
        .map_err(|e| fail(format!("{e:?}")))?;
    Ok(())
}

/// What iceoryx2 keeps of one vehicle: its services that exist in any state, and its nodes.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Leftovers {
    /// Services of the vehicle that exist, with their state.
    pub services: Vec<(String, ServiceState)>,
    /// Nodes of the vehicle (`<vehicle>-<stage>`), alive or dead, with their state.
    pub nodes: Vec<(String, &'static str)>,
}

impl Leftovers {
    /// Whether nothing of the vehicle is left.
    pub fn is_empty(&self) -> bool {
        self.services.is_empty() && self.nodes.is_empty()
    }
}

/// Everything iceoryx2 keeps of vehicle `vehicle` now.
pub fn leftovers(vehicle: &str) -> Result<Leftovers, TransportError> {
    set_log_level(LogLevel::Error);
    let mut out = Leftovers::default();
    for s in vehicle_services(vehicle) {
        let state = inspect(&s)?;
        if state != ServiceState::Absent {
            out.services.push((s.name, state));
        }
    }
    iceoryx2::node::Node::<Ipc>::list(Config::global_config(), |state| {
        let (view_name, what) = match &state {
            NodeState::Alive(v) => (v.details().as_ref().map(|d| d.name().to_string()), "alive"),
            NodeState::Dead(v) => (v.details().as_ref().map(|d| d.name().to_string()), "dead"),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => (None, "unreadable"),
        };
        if let Some(name) = view_name.filter(|n| crate::node_of_vehicle(n, vehicle)) {
            out.nodes.push((name, what));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Iceoryx {
        action: "list the nodes",
        service: "all services".into(),
        message: format!("{e:?}"),
    })?;
    Ok(out)
}
