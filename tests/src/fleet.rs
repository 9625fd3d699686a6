//! The fleet's process tests: a zenoh router on loopback (`ground router`), several vehicles of
//! one search, each under its own `launch` with its own id, output folder and start, and what
//! their journals say afterwards.

use crate::{TestMission, bin_dir, binary, journal_records, wait_for, write_mission_with};
use planner::fleet::{Ledger, Observation};
use planner::online::{LookRecord, OnlineMission};
use std::collections::BTreeMap;
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use testkit::mission::{Fleet, Mission, Stage, Telemetry};

/// A zenoh router the test's vehicles connect to; stopped when dropped.
pub struct Router {
    child: Child,
    /// Its loopback TCP port.
    pub port: u16,
}

impl Router {
    /// Starts `ground router` on a free loopback port and waits until it accepts connections.
    pub fn start(dir: &std::path::Path) -> Router {
        let port = testkit::free_port();
        std::fs::create_dir_all(dir).expect("router folder");
        let log = std::fs::File::create(dir.join("router.log")).expect("router log");
        let child = Command::new(binary("ground"))
            .args(["router", "--listen", &format!("tcp/127.0.0.1:{port}")])
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .spawn()
            .expect("start the router");
        let router = Router { child, port };
        let up = wait_for(Duration::from_secs(15), || {
            TcpStream::connect(("127.0.0.1", port)).is_ok()
        });
        assert!(up, "the router never listened on port {port}");
        router
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What one vehicle of a test fleet is given: its start, and any change to its mission.
pub struct FleetVehicle<'a> {
    /// Where it starts, metres east and north.
    pub start: (f64, f64),
    /// A change to its mission (e.g. its telemetry's restart back-off).
    pub edit: &'a dyn Fn(&mut Mission),
}

/// The missions of a fleet of `vehicles.len()` vehicles for test `name`: the same area, prior,
/// world (`seed`) and search, each with its own id, output folder and start, and a telemetry
/// stage that is a client of `router` under its own key prefix.
pub fn fleet_missions(
    name: &str,
    seed: u64,
    router: &Router,
    vehicles: &[FleetVehicle<'_>],
) -> Vec<TestMission> {
    let prefix = format!("fleet{}{name}", std::process::id());
    vehicles
        .iter()
        .enumerate()
        .map(|(k, v)| {
            write_mission_with(&format!("{name}v{k}x"), seed, |m| {
                m.planner.start = Some(v.start);
                m.telemetry = Some(Telemetry {
                    connect: vec![format!("tcp/127.0.0.1:{}", router.port)],
                    prefix: Some(prefix.clone()),
                    listen: Vec::new(),
                    map_rate_hz: Some(20.0),
                    tls: None,
                });
                m.fleet = Some(Fleet {
                    search: format!("s{}{name}", std::process::id()),
                    claim_ttl_s: Some(30.0),
                });
                m.set_stage(Stage {
                    backoff_ms: Some(20),
                    ..Stage::new("telemetry", bin_dir().join("telemetry-stage"))
                });
                (v.edit)(m);
            })
        })
        .collect()
}

/// The mission rebuilt from its journal, as a restarted planner would rebuild it.
pub fn replayed(m: &TestMission) -> OnlineMission {
    let setup = planner::setup::vehicle_setup(&m.file).expect("set-up");
    let mut mission = OnlineMission::new(setup.spec).expect("mission");
    if let Some(fleet) = setup.fleet {
        mission = mission.with_fleet(fleet);
    }
    for record in journal_records(m) {
        mission.replay(&record).expect("the journal replays");
    }
    mission
}

/// The other vehicles' observations in a vehicle's journal, by vehicle, in journal order.
pub fn others_in_journal(m: &TestMission) -> BTreeMap<String, Vec<Observation>> {
    let mut out: BTreeMap<String, Vec<Observation>> = BTreeMap::new();
    for record in journal_records(m) {
        if let LookRecord::Fleet(obs) = record {
            out.entry(obs.vehicle.clone()).or_default().push(obs);
        }
    }
    out
}

/// Asserts that `seqs` are 1, 2, …, n in some order, each once: nothing lost, nothing twice.
pub fn assert_once_each(seqs: &[u64], what: &str) {
    let mut sorted = seqs.to_vec();
    sorted.sort_unstable();
    let expected: Vec<u64> = (1..=seqs.len() as u64).collect();
    assert_eq!(
        sorted, expected,
        "{what}: an observation lost or applied twice"
    );
}

/// The map of every observation `mission` applied, folded in process on a fresh belief of
/// its prior: what the flying map must equal whatever the order the observations came in.
pub fn fused_map(m: &TestMission, mission: &OnlineMission) -> Vec<f64> {
    let setup = planner::setup::vehicle_setup(&m.file).expect("set-up");
    let kind = &setup.spec.planner;
    let mut belief = kind
        .belief(&setup.spec.grid, &setup.spec.prior, setup.spec.sensor)
        .expect("belief");
    let mut ledger = Ledger::new();
    let applied = mission.fleet().expect("a fleet mission").applied();
    for obs in applied {
        ledger.apply(&mut belief, obs).expect("a valid observation");
    }
    belief.probabilities()
}
