//! Several vehicles searching one map, as the ground station sees them: the JSON API's
//! searches, claims (replaced by the next, lapsed when the vehicle is quiet) and shared looks
//! from real fleet messages; a command for a whole search refused with its reason, or sent as
//! one command per vehicle; and, over zenoh, the `ground` binary between two stand-in vehicles
//! that publish fleet messages (good and bad) and answer the fleet's commands, one of them only
//! when the command is sent again. Everything on loopback, each test on its own ports.

mod common;

use common::fixture::{self, catch_up, grid, recording_sink};
use common::http::{get, post};
use ground::fleet::{Fleet, GroundEvent};
use ground::web::{self, WebServer};
use groundlink::keys::{Topic, alive_key, key};
use groundlink::session::open_session;
use groundlink::wire::{
    CommandKind, CommandMsg, FleetMsg, FleetMsgKind, MissionState, ReplyMsg, ReplyOutcome,
};
use serde_json::Value;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The search uav1 and uav2 fly together.
const S1: &str = "00000000000000a1";
/// uav3's search, alone in it.
const S2: &str = "00000000000000b2";

/// Bound on every wait for the station.
const WAIT: Duration = Duration::from_secs(15);

fn fleet_msg(vehicle: &str, search: &str, kind: FleetMsgKind, seq: u64, cells: &[u32]) -> FleetMsg {
    FleetMsg {
        vehicle: vehicle.into(),
        search: search.into(),
        kind,
        seq,
        cell: cells.first().copied().unwrap_or(0),
        ratio: (kind == FleetMsgKind::Look).then_some(0.25),
        time_s: 2.0 * seq as f64,
        cells: if kind == FleetMsgKind::Claim {
            cells.to_vec()
        } else {
            Vec::new()
        },
    }
}

fn claim(vehicle: &str, search: &str, cells: &[u32]) -> GroundEvent {
    GroundEvent::Fleet(fleet_msg(vehicle, search, FleetMsgKind::Claim, 0, cells))
}

fn look(vehicle: &str, search: &str, seq: u64, cell: u32) -> GroundEvent {
    GroundEvent::Fleet(fleet_msg(vehicle, search, FleetMsgKind::Look, seq, &[cell]))
}

/// uav1 and uav2 in search S1 on one 4 × 3 grid (uav1 claimed [1, 2], then [5, 6]; uav2
/// claims [7] and shared looks 1 and 2, look 2 twice), uav3 alone in S2 and quiet for two
/// minutes, uav4 in no search.
fn start() -> (WebServer, Arc<Mutex<Fleet>>, Receiver<(String, CommandMsg)>) {
    let g = grid(4, 3, 10.0);
    let map: Vec<f32> = vec![1.0 / 12.0; 12];
    let fleet = fixture::fleet(&[
        GroundEvent::CatchUp(catch_up("uav1", g.clone(), &map, 5, &["planner"])),
        GroundEvent::CatchUp(catch_up("uav2", g.clone(), &map, 9, &["planner"])),
        GroundEvent::CatchUp(catch_up("uav4", g, &map, 1, &["planner"])),
        claim("uav1", S1, &[1, 2]),
        claim("uav1", S1, &[5, 6]),
        claim("uav2", S1, &[7]),
        look("uav2", S1, 1, 3),
        look("uav2", S1, 2, 4),
        look("uav2", S1, 2, 4),
        claim("uav3", S2, &[9]),
    ]);
    {
        let mut f = fleet.lock().expect("fleet");
        f.vehicle_mut("uav3").last_heard_unix_ms = Some(groundlink::unix_ms() - 120_000);
        // uav1 heard last: its map is the search's.
        let later = f.vehicles["uav2"].last_heard_unix_ms.map(|t| t + 500);
        f.vehicle_mut("uav1").last_heard_unix_ms = later;
    }
    let (sink, rx) = recording_sink();
    let addr: SocketAddr = "127.0.0.1:0".parse().expect("address");
    let server = web::serve(addr, fleet.clone(), sink).expect("serving");
    (server, fleet, rx)
}

fn vehicle<'a>(f: &'a Value, id: &str) -> &'a Value {
    f["vehicles"]
        .as_array()
        .and_then(|vs| vs.iter().find(|v| v["vehicle"] == id))
        .unwrap_or_else(|| panic!("{id} not in {f}"))
}

#[test]
fn the_api_groups_vehicles_by_search_with_their_standing_claims_and_shared_looks() {
    let (server, _fleet, _rx) = start();
    let f = get(server.addr(), "/api/fleet")
        .expect("fleet")
        .json()
        .expect("json");
    assert_eq!(
        f["searches"],
        serde_json::json!([
            { "search": S1, "vehicles": ["uav1", "uav2"], "map_vehicle": "uav1" },
            { "search": S2, "vehicles": ["uav3"], "map_vehicle": null },
        ])
    );
    assert_eq!(f["claim_ttl_s"], 60.0);
    let uav1 = vehicle(&f, "uav1");
    assert_eq!(uav1["search"], S1);
    assert_eq!(
        uav1["claim"]["cells"],
        serde_json::json!([5, 6]),
        "replaced"
    );
    assert_eq!(uav1["claim"]["time_s"], 0.0);
    assert!(uav1["claim"]["heard_unix_ms"].as_u64().is_some(), "{uav1}");
    let uav2 = vehicle(&f, "uav2");
    assert_eq!(uav2["claim"]["cells"], serde_json::json!([7]));
    assert_eq!(
        (
            uav2["fleet_looks"].as_u64(),
            uav2["fleet_observations"].as_u64()
        ),
        (Some(2), Some(2))
    );
    assert_eq!(uav2["last_observation"]["seq"], 2);
    assert_eq!(uav2["last_observation"]["cell"], 4);
    assert_eq!(uav2["last_observation"]["kind"], "look");
    let uav3 = vehicle(&f, "uav3");
    assert_eq!(
        (uav3["search"].as_str(), uav3["claim"].is_null()),
        (Some(S2), true),
        "lapsed: {uav3}"
    );
    let uav4 = vehicle(&f, "uav4");
    assert!(
        uav4["search"].is_null() && uav4["claim"].is_null(),
        "on its own: {uav4}"
    );
}

#[test]
fn a_search_command_is_refused_with_its_reason_or_sent_once_to_each_vehicle_still_searching() {
    let (server, fleet, rx) = start();
    let a = server.addr();
    {
        let mut f = fleet.lock().expect("fleet");
        let mut done = fixture::status("uav3", 9, 90.0, 1.0, 0.5);
        done.state = MissionState::EnergyBudget;
        f.apply(&GroundEvent::Status(done)).expect("applies");
    }
    let path = |s: &str| format!("/api/search/{s}/command");
    let cases: &[(String, &str, u16, &str)] = &[
        (
            path("a1"),
            r#"{"kind":"abort"}"#,
            400,
            "not a search fingerprint",
        ),
        (
            path("00000000000000c3"),
            r#"{"kind":"abort"}"#,
            404,
            "unknown search 00000000000000c3",
        ),
        (
            path(S1),
            r#"{"kind":"confirm","look":1,"cell":2}"#,
            400,
            "answers one vehicle's alert",
        ),
        (
            path(S1),
            r#"{"kind":"abort","look":1}"#,
            400,
            "abort takes no `look`",
        ),
        (
            path(S1),
            r#"{"kind":"new-prior"}"#,
            400,
            "new-prior needs `prior`",
        ),
        (path(S1), r#"{"kind":"abort""#, 400, "not a command"),
        (
            path(S2),
            r#"{"kind":"abort"}"#,
            409,
            "no vehicle still searching (1 ended",
        ),
    ];
    for (path, body, status, reason) in cases {
        let r = post(a, path, body).expect("answer");
        let j = r.json().expect("a JSON error");
        assert_eq!(r.status, *status, "{path} {body}: {j}");
        let error = j["error"].as_str().unwrap_or_default();
        assert!(
            error.contains(reason),
            "{path} {body}: {error:?} does not say {reason:?}"
        );
    }
    assert_eq!(get(a, &path(S1)).expect("answer").status, 405);
    assert!(
        rx.recv_timeout(Duration::from_millis(300)).is_err(),
        "a refused command was sent"
    );
    assert!(fleet.lock().expect("fleet").pending.is_empty());
    // Upper-case hex names the same search.
    let r = post(
        a,
        &path(&S1.to_uppercase()),
        r#"{"kind":"new-prior","prior":{"x_m":15,"y_m":5,"sigma_m":8}}"#,
    )
    .expect("answer");
    let j = r.json().expect("json");
    assert_eq!((r.status, j["search"].as_str()), (200, Some(S1)), "{j}");
    let answered: Vec<(String, u64)> = j["commands"]
        .as_array()
        .expect("commands")
        .iter()
        .map(|c| {
            (
                c["vehicle"].as_str().unwrap_or("").to_owned(),
                c["id"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    let sent: Vec<(String, CommandMsg)> = (0..2)
        .map(|_| rx.recv_timeout(Duration::from_secs(2)).expect("sent"))
        .collect();
    assert!(
        rx.recv_timeout(Duration::from_millis(200)).is_err(),
        "one per vehicle"
    );
    let got: Vec<(String, u64)> = sent.iter().map(|(v, c)| (v.clone(), c.id)).collect();
    assert_eq!(got, answered);
    assert_eq!(
        got.iter().map(|g| g.0.as_str()).collect::<Vec<_>>(),
        ["uav1", "uav2"]
    );
    assert_ne!(got[0].1, got[1].1, "each vehicle its own command");
    for (_, c) in &sent {
        assert_eq!(
            (c.kind, c.prior.as_ref().map(|p| p.sigma_m)),
            (CommandKind::NewPrior, Some(8.0))
        );
    }
    let pending = fleet.lock().expect("fleet").pending.clone();
    assert!(
        got.iter()
            .all(|(v, id)| pending.get(id).is_some_and(|p| p.vehicle == *v))
    );
}

/// How a stand-in vehicle answers a command: `None` to stay silent this time.
type Answer = fn(&CommandMsg, usize) -> Option<(ReplyOutcome, Option<String>)>;

/// One vehicle of the search on its own zenoh session (listening on `endpoint`): every
/// 100 ms its status, its claim and one of its looks 1–3 again, once a second two bad fleet
/// messages; answers its `state` query, and answers each command as `answer` says (given
/// how many copies of it came). Stops when dropped.
struct StandIn {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// Every command received, copies included.
    received: Arc<Mutex<Vec<CommandMsg>>>,
}

impl StandIn {
    fn start(id: &'static str, endpoint: &str, cells: Vec<u32>, answer: Answer) -> StandIn {
        let session =
            open_session("peer", &[endpoint.to_owned()], &[], None, None).expect("vehicle session");
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(Mutex::new(Vec::new()));
        let (flag, log) = (stop.clone(), received.clone());
        let thread = std::thread::spawn(move || {
            let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
            let _cmd = session
                .declare_subscriber(key("sar", id, Topic::Command))
                .callback(move |s| {
                    let _ = tx.send(s.payload().to_bytes().into_owned());
                })
                .wait()
                .expect("command subscriber");
            let catch_up = serde_json::to_vec(&catch_up(
                id,
                grid(4, 3, 10.0),
                &[1.0 / 12.0; 12],
                1,
                &["telemetry"],
            ))
            .expect("catch-up json");
            let state_key = key("sar", id, Topic::State);
            let _state = session
                .declare_queryable(state_key.clone())
                .callback(move |q| {
                    let _ = q.reply(&state_key, catch_up.clone()).wait();
                })
                .wait()
                .expect("state queryable");
            let _token = session
                .liveliness()
                .declare_token(alive_key("sar", id, "telemetry"))
                .wait()
                .expect("token");
            let mut copies: BTreeMap<u64, usize> = BTreeMap::new();
            let put = |topic: Topic, bytes: Vec<u8>| {
                let _ = session.put(key("sar", id, topic), bytes).wait();
            };
            let mut turn = 0u64;
            while !flag.load(Ordering::SeqCst) {
                put(
                    Topic::Status,
                    serde_json::to_vec(&fixture::status(id, turn, turn as f64, 0.0, 0.1))
                        .expect("json"),
                );
                let claim = fleet_msg(id, S1, FleetMsgKind::Claim, 0, &cells);
                put(Topic::FleetClaim, serde_json::to_vec(&claim).expect("json"));
                let look = fleet_msg(id, S1, FleetMsgKind::Look, turn % 3 + 1, &[cells[0]]);
                put(Topic::FleetObs, serde_json::to_vec(&look).expect("json"));
                if id == "uav2" && turn % 10 == 0 {
                    // A claim naming uav1 under uav2's key, and one too long.
                    let forged = fleet_msg("uav1", S1, FleetMsgKind::Claim, 0, &[99]);
                    put(
                        Topic::FleetClaim,
                        serde_json::to_vec(&forged).expect("json"),
                    );
                    let long = fleet_msg(id, S1, FleetMsgKind::Claim, 0, &[98; 17]);
                    put(Topic::FleetClaim, serde_json::to_vec(&long).expect("json"));
                }
                while let Ok(bytes) = rx.try_recv() {
                    let Ok(c) = serde_json::from_slice::<CommandMsg>(&bytes) else {
                        continue;
                    };
                    let n = copies.entry(c.id).or_insert(0);
                    *n += 1;
                    if let Some((outcome, reason)) = answer(&c, *n) {
                        let reply = ReplyMsg {
                            vehicle: id.into(),
                            id: c.id,
                            outcome,
                            reason,
                        };
                        put(Topic::Reply, serde_json::to_vec(&reply).expect("json"));
                    }
                    log.lock().unwrap_or_else(|e| e.into_inner()).push(c);
                }
                turn += 1;
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = session.close().wait();
        });
        StandIn {
            stop,
            thread: Some(thread),
            received,
        }
    }

    /// How many copies of command `id` came.
    fn copies(&self, id: u64) -> usize {
        let r = self.received.lock().unwrap_or_else(|e| e.into_inner());
        r.iter().filter(|c| c.id == id).count()
    }
}

impl Drop for StandIn {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The `ground` binary, killed and reaped when dropped; its stderr goes to a file.
struct Station {
    child: Child,
    stderr: std::path::PathBuf,
    _dir: testkit::TempDir,
}

impl Station {
    fn start(connect: &[String], http: SocketAddr) -> Station {
        let dir = testkit::TempDir::new("ground-fleet");
        let stderr = dir.join("stderr.log");
        let file = std::fs::File::create(&stderr).expect("stderr file");
        let mut args: Vec<String> = vec![
            "--http".into(),
            http.to_string(),
            "--duration-s".into(),
            "40".into(),
        ];
        for c in connect {
            args.extend(["--connect".into(), c.clone()]);
        }
        let child = Command::new(env!("CARGO_BIN_EXE_ground"))
            .args(&args)
            .env("RUST_LOG", "info,zenoh=error")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(file)
            .spawn()
            .expect("starting ground");
        Station {
            child,
            stderr,
            _dir: dir,
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Polls `/api/fleet` until `done` holds for it; fails with the last answer after [`WAIT`].
fn wait_fleet(http: SocketAddr, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    let t = Instant::now();
    let mut last = Value::Null;
    while t.elapsed() < WAIT {
        if let Ok(f) = get(http, "/api/fleet").and_then(|r| r.json()) {
            if done(&f) {
                return f;
            }
            last = f;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("{what}: not within {WAIT:?}; last /api/fleet: {last}");
}

/// The reply `vehicle` gave to command `id`, as `/api/fleet` shows it.
fn reply<'a>(f: &'a Value, vehicle_id: &str, id: u64) -> Option<&'a Value> {
    vehicle(f, vehicle_id)["replies"]
        .as_array()?
        .iter()
        .find(|r| r["id"] == id)
}

fn post_search(http: SocketAddr, body: &str) -> Vec<(String, u64)> {
    let r = post(http, &format!("/api/search/{S1}/command"), body).expect("answer");
    let j = r.json().expect("json");
    assert_eq!(r.status, 200, "{j}");
    j["commands"]
        .as_array()
        .expect("commands")
        .iter()
        .map(|c| {
            (
                c["vehicle"].as_str().unwrap_or("").to_owned(),
                c["id"].as_u64().unwrap_or(0),
            )
        })
        .collect()
}

/// uav1 applies a command at once; uav2 only when it comes again, and refuses a new prior.
fn answer_uav1(_: &CommandMsg, _: usize) -> Option<(ReplyOutcome, Option<String>)> {
    Some((ReplyOutcome::Applied, None))
}

fn answer_uav2(c: &CommandMsg, copies: usize) -> Option<(ReplyOutcome, Option<String>)> {
    match c.kind {
        CommandKind::NewPrior => Some((
            ReplyOutcome::Refused,
            Some("the prior lies outside the area".into()),
        )),
        _ => (copies >= 2).then_some((ReplyOutcome::Applied, None)),
    }
}

#[test]
fn over_zenoh_a_fleet_command_reaches_each_vehicle_as_its_own_and_each_reply_is_shown() {
    let [p1, p2, web] = testkit::free_ports::<3>();
    let endpoints: Vec<String> = [p1, p2]
        .iter()
        .map(|p| format!("tcp/127.0.0.1:{p}"))
        .collect();
    let uav1 = StandIn::start("uav1", &endpoints[0], vec![1, 2, 3], answer_uav1);
    let uav2 = StandIn::start("uav2", &endpoints[1], vec![7, 8], answer_uav2);
    let http: SocketAddr = format!("127.0.0.1:{web}").parse().expect("address");
    let station = Station::start(&endpoints, http);
    let f = wait_fleet(
        http,
        "both vehicles in one search with their claims and looks",
        |f| {
            f["searches"][0]["vehicles"] == serde_json::json!(["uav1", "uav2"])
                && ["uav1", "uav2"].iter().all(|v| {
                    f["vehicles"].as_array().is_some_and(|vs| {
                        vs.iter().any(|x| {
                            x["vehicle"] == *v && !x["claim"].is_null() && x["fleet_looks"] == 3
                        })
                    })
                })
        },
    );
    assert_eq!(
        vehicle(&f, "uav1")["claim"]["cells"],
        serde_json::json!([1, 2, 3])
    );
    assert_eq!(
        vehicle(&f, "uav2")["claim"]["cells"],
        serde_json::json!([7, 8])
    );
    assert!(
        ["uav1", "uav2"].contains(&f["searches"][0]["map_vehicle"].as_str().unwrap_or("")),
        "{f}"
    );

    let abort = post_search(http, r#"{"kind":"abort"}"#);
    let vehicles: Vec<&str> = abort.iter().map(|a| a.0.as_str()).collect();
    assert_eq!(vehicles, ["uav1", "uav2"]);
    let (id1, id2) = (abort[0].1, abort[1].1);
    wait_fleet(http, "both vehicles' answers to the abort", |f| {
        reply(f, "uav1", id1).is_some_and(|r| r["outcome"] == "applied")
            && reply(f, "uav2", id2).is_some_and(|r| r["outcome"] == "applied")
            && ["uav1", "uav2"]
                .iter()
                .all(|v| vehicle(f, v)["pending"] == serde_json::json!([]))
    });
    assert!(
        uav1.copies(id1) >= 1 && uav1.copies(id2) == 0,
        "uav1 gets only its own"
    );
    assert!(
        uav2.copies(id2) >= 2 && uav2.copies(id1) == 0,
        "uav2's is resent until answered"
    );
    for (standin, id) in [(&uav1, id1), (&uav2, id2)] {
        let r = standin.received.lock().expect("received").clone();
        let c = r.iter().find(|c| c.id == id).expect("received");
        assert_eq!(
            (c.kind, c.from.as_deref()),
            (CommandKind::Abort, Some("ground-station"))
        );
    }

    let prior = post_search(
        http,
        r#"{"kind":"new-prior","prior":{"x_m":20,"y_m":15,"sigma_m":10}}"#,
    );
    let f = wait_fleet(http, "both answers to the new prior", |f| {
        reply(f, "uav1", prior[0].1).is_some() && reply(f, "uav2", prior[1].1).is_some()
    });
    assert_eq!(
        reply(&f, "uav1", prior[0].1).expect("reply")["outcome"],
        "applied"
    );
    let refused = reply(&f, "uav2", prior[1].1).expect("reply");
    assert_eq!(refused["outcome"], "refused");
    assert_eq!(refused["reason"], "the prior lies outside the area");

    // The bad messages were refused, named in the log, and changed nothing.
    assert_eq!(
        vehicle(&f, "uav1")["claim"]["cells"],
        serde_json::json!([1, 2, 3])
    );
    assert_eq!(
        vehicle(&f, "uav2")["claim"]["cells"],
        serde_json::json!([7, 8])
    );
    let log = station.log();
    for want in [
        "fleet message on sar/uav2/fleet-claim refused: it names vehicle \"uav1\", but the key is \"uav2\"'s",
        "fleet message on sar/uav2/fleet-claim refused: fleet claim from uav2: 17 cells, at most 16",
    ] {
        let line = log.lines().find(|l| l.contains(want));
        assert!(
            line.is_some_and(|l| l.contains("WARN")),
            "no warning {want:?} in:\n{log}"
        );
    }
    assert!(!log.contains("panicked"), "{log}");
}
