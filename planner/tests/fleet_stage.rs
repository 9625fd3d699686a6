//! The planner stage of a fleet through the real iceoryx2 transport: a running `planner-stage`
//! shares its look on `fleet-out`, takes another vehicle's look and confirmation on
//! `fleet-in` (journaled once, the confirmation ends its mission found by that vehicle),
//! answers a resend request, and logs and survives a record of another search. The test plays
//! the camera, the detector and telemetry; it has its own vehicle id and folder, bounded
//! waits, and kills the stage if it fails.

use messages::{Detection, FleetIn, FleetKind, FleetOut, FleetRecord, WIRE_VERSION, Waypoint};
use mission::MissionFile;
use mission::result::MissionResult;
use planner::journal::Journal;
use planner::online::LookRecord;
use planner::setup::vehicle_setup;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use testkit::TempDir;
use testkit::mission::{Fleet, Mission, Stage, Telemetry};
use transport::{Inbox, Link, Outbox};

const CARD: &str = r#"{"name": "b", "planner": {"e_d": 0.2, "e_f": 0.05, "threshold": 0.5}}"#;

/// The planner stage's process, killed on drop if it is still running.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// A fleet mission for vehicle `vehicle` in `dir` (the camera, detector and telemetry never
/// run: the test speaks for them).
fn fleet_mission(dir: &TempDir, vehicle: &str) -> MissionFile {
    std::fs::write(dir.join("m.json"), CARD).expect("card");
    std::fs::write(dir.join("m.onnx"), b"").expect("model file");
    let mut m = Mission::new(vehicle);
    m.camera = testkit::mission::Camera::sim(dir.sub("target"), dir.sub("empty"));
    m.detector.model = dir.join("m.onnx");
    m.output_dir = dir.join("out");
    m.fleet = Some(Fleet {
        search: "valley".into(),
        claim_ttl_s: None,
    });
    m.telemetry = Some(Telemetry {
        prefix: None,
        listen: vec!["tcp/127.0.0.1:7447".into()],
        connect: Vec::new(),
        map_rate_hz: None,
        tls: None,
    });
    m.set_stage(Stage::new("telemetry", "telemetry-stage"));
    let path = dir.join("mission.toml");
    m.write(&path).expect("mission file");
    MissionFile::load(&path).expect("a valid mission")
}

/// The test's side of the vehicle's services.
struct Peer {
    waypoints: Inbox<Waypoint>,
    fleet_out: Inbox<FleetOut>,
    detections: Outbox<Detection>,
    fleet_in: Outbox<FleetIn>,
    _link: Link,
}

impl Peer {
    fn open(vehicle: &str) -> Peer {
        let link = Link::open(vehicle, "fleettest").expect("link");
        Peer {
            waypoints: link.inbox::<Waypoint>().expect("waypoints"),
            fleet_out: link.inbox::<FleetOut>().expect("fleet-out"),
            detections: link.outbox::<Detection>().expect("detections"),
            fleet_in: link.outbox::<FleetIn>().expect("fleet-in"),
            _link: link,
        }
    }

    /// Waits (at most 20 s) until `done` holds for what came on `fleet-out` and `waypoints`.
    fn until(
        &self,
        out: &mut Vec<FleetRecord>,
        wps: &mut Vec<Waypoint>,
        mut done: impl FnMut(&[FleetRecord], &[Waypoint]) -> bool,
    ) -> bool {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20) {
            out.extend(
                self.fleet_out
                    .drain()
                    .expect("drain")
                    .into_iter()
                    .map(|r| r.0),
            );
            wps.extend(self.waypoints.drain().expect("drain"));
            if done(out, wps) {
                return true;
            }
            self.fleet_out
                .wait(Duration::from_millis(20))
                .expect("wait");
        }
        false
    }
}

fn record(kind: FleetKind, vehicle: &str, search: u64, seq: u64, cell: u32) -> FleetIn {
    let mut r = FleetRecord::new(kind, vehicle, search);
    r.sequence = seq;
    r.cell = cell;
    if kind == FleetKind::Look {
        r.ratio = 0.5;
    }
    FleetIn(r)
}

fn log(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("planner.log")).unwrap_or_default()
}

#[test]
fn a_planner_stage_shares_its_looks_and_ends_on_another_vehicles_confirmation() {
    let dir = TempDir::new("planner-fleet-stage");
    let vehicle = format!("pf{}", std::process::id());
    let other = format!("{vehicle}-b");
    let file = fleet_mission(&dir, &vehicle);
    let search = file.search_fingerprint().expect("readable").expect("fleet");
    let peer = Peer::open(&vehicle);
    let logfile = std::fs::File::create(dir.join("planner.log")).expect("log file");
    let mut stage = Running(
        Command::new(env!("CARGO_BIN_EXE_planner-stage"))
            .arg("--mission")
            .arg(dir.join("mission.toml"))
            .stdout(Stdio::null())
            .stderr(logfile)
            .spawn()
            .expect("planner-stage starts"),
    );
    let (mut out, mut wps) = (Vec::new(), Vec::new());
    let first = |_: &[FleetRecord], w: &[Waypoint]| w.iter().any(|w| w.sequence == 1);
    assert!(peer.until(&mut out, &mut wps, first), "{}", log(dir.path()));
    let claim = out.iter().find(|r| r.kind == FleetKind::Claim as u32);
    assert!(
        claim.is_some_and(|c| c.claim().first() == Some(&wps[0].cell)),
        "{out:?}"
    );
    // The camera and detector: look 1 saw nothing. Its observation goes out at e_d/(1 − e_f).
    peer.detections
        .send(Detection {
            waypoint_sequence: 1,
            cell: wps[0].cell,
            score: 0.1,
            version: WIRE_VERSION,
            ..Detection::default()
        })
        .expect("send");
    let shared = |o: &[FleetRecord], _: &[Waypoint]| o.iter().any(|r| r.sequence == 1);
    assert!(
        peer.until(&mut out, &mut wps, shared),
        "{}",
        log(dir.path())
    );
    let look = *out.iter().find(|r| r.sequence == 1).expect("look 1");
    assert_eq!(FleetKind::from_raw(look.kind), Some(FleetKind::Look));
    assert_eq!(
        (look.cell, look.search, look.vehicle()),
        (wps[0].cell, search, vehicle.clone())
    );
    assert!((look.ratio - 0.2 / 0.95).abs() < 1e-12, "{}", look.ratio);
    // Telemetry: another search's record (refused, logged), another vehicle's look (twice),
    // a resend request, then the other vehicle's confirmation.
    let send = |r: FleetIn| peer.fleet_in.send(r).expect("send");
    send(record(FleetKind::Look, &other, search ^ 1, 1, 5));
    send(record(FleetKind::Look, &other, search, 1, 5));
    send(record(FleetKind::Look, &other, search, 1, 5));
    out.clear();
    send(record(FleetKind::Resend, &vehicle, search, 1, 0));
    let resent = |o: &[FleetRecord], _: &[Waypoint]| o.iter().any(|r| r.sequence == 1);
    assert!(
        peer.until(&mut out, &mut wps, resent),
        "{}",
        log(dir.path())
    );
    send(record(FleetKind::Confirmed, &other, search, 2, 7));
    let start = Instant::now();
    while matches!(stage.0.try_wait(), Ok(None)) && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = stage
        .0
        .try_wait()
        .expect("status")
        .expect("the stage ended");
    assert!(status.success(), "{status}; log:\n{}", log(dir.path()));
    let l = log(dir.path());
    assert!(
        l.contains("WARN")
            && l.contains("refused fleet record")
            && l.contains("search fingerprint"),
        "{l}"
    );
    let r = MissionResult::load(&file.output.result()).expect("result");
    assert!(r.found);
    assert_eq!(
        (r.found_by.as_deref(), r.found_cell),
        (Some(other.as_str()), Some(7))
    );
    let setup = vehicle_setup(&file).expect("set-up");
    let (_, recovered) =
        Journal::open(&file.output.journal(), &setup.fingerprint).expect("journal");
    let theirs: Vec<u64> = recovered
        .records
        .iter()
        .filter_map(|r| match r {
            LookRecord::Fleet(o) if o.vehicle == other => Some(o.seq),
            _ => None,
        })
        .collect();
    assert_eq!(
        theirs,
        vec![1, 2],
        "each of the other's records journaled once"
    );
    drop(stage);
    drop(peer);
    let nodes = transport::live_nodes(&vehicle).expect("node list");
    assert!(nodes.is_empty(), "live iceoryx2 nodes left: {nodes:?}");
}
