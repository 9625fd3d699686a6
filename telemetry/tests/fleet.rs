//! The fleet over zenoh between real `telemetry-stage` processes, one per vehicle (its own id,
//! output folder and loopback port; each connecting to the others, or through a TCP relay
//! that cuts the link, or as clients of a zenoh router in this process), with this process standing
//! in for each vehicle's planner over iceoryx2 (a thread per vehicle: it sends `fleet-out`,
//! reads `fleet-in`, and answers a `Resend` as the planner does, from its own records, at most
//! 8 a request). Prints the figures the README quotes (latency from one vehicle's `fleet-out`
//! to another's `fleet-in`, bytes of a look on the link, catch-up time after a partition);
//! asserts none of them.

use groundlink::session::open_session;
use groundlink::wire::FleetMsg;
use messages::{FleetIn, FleetKind, FleetOut, FleetRecord};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use testkit::mission::{
    Area, Camera, Fleet as FleetSection, Mission, Stage as StageEntry, Telemetry,
};
use testkit::{Signal, TempDir};
use transport::Link;
use zenoh::Wait;

/// The longest any one wait of these tests lasts.
const LIMIT: Duration = Duration::from_secs(30);
/// How long a test waits after the last awaited record for any repeat to show up.
const SETTLE: Duration = Duration::from_millis(600);

static SERIAL: Mutex<()> = Mutex::new(());

/// One test at a time: /dev/shm is compared before and after, and the machine has 2 cores.
fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_owned)
        .unwrap_or_default()
}

/// What the stand-in planner saw or did.
#[derive(Debug, Clone, Copy)]
enum Event {
    /// A `fleet-in` record, when it was read.
    In(FleetRecord, Instant),
    /// An own record sent on `fleet-out`, when.
    Sent(FleetRecord, Instant),
}

enum Order {
    /// Send an own record.
    Send(FleetRecord),
    /// Keep an own observation without sending it: it was lost on the way (an overflow).
    Lose(FleetRecord),
    Stop,
}

/// A vehicle's planner as telemetry sees it, on a thread of its own (iceoryx2 ports stay on
/// the thread that made them). Stopped and joined when dropped.
struct FakePlanner {
    orders: mpsc::Sender<Order>,
    events: mpsc::Receiver<Event>,
    seen: Vec<Event>,
    thread: Option<JoinHandle<()>>,
}

impl FakePlanner {
    fn start(vehicle: &str) -> FakePlanner {
        let (orders, order_rx) = mpsc::channel();
        let (event_tx, events) = mpsc::channel();
        let (ready_tx, ready) = mpsc::channel();
        let vehicle = vehicle.to_owned();
        let thread =
            std::thread::spawn(move || planner_thread(&vehicle, order_rx, event_tx, ready_tx));
        let up = ready
            .recv_timeout(LIMIT)
            .expect("the planner's thread never came up");
        up.expect("the planner's iceoryx2 ports");
        FakePlanner {
            orders,
            events,
            seen: Vec::new(),
            thread: Some(thread),
        }
    }

    fn send(&self, r: FleetRecord) {
        self.orders
            .send(Order::Send(r))
            .expect("the planner's thread");
    }

    fn lose(&self, r: FleetRecord) {
        self.orders
            .send(Order::Lose(r))
            .expect("the planner's thread");
    }

    /// Everything seen so far.
    fn seen(&mut self) -> &[Event] {
        self.seen.extend(self.events.try_iter());
        &self.seen
    }

    /// The `fleet-in` records so far, with when they came.
    fn ins(&mut self) -> Vec<(FleetRecord, Instant)> {
        self.seen()
            .iter()
            .filter_map(|e| match e {
                Event::In(r, at) => Some((*r, *at)),
                Event::Sent(..) => None,
            })
            .collect()
    }

    /// How many times each observation of `vehicle` came in, by sequence.
    fn observations_of(&mut self, vehicle: &str) -> BTreeMap<u64, usize> {
        let mut out = BTreeMap::new();
        for (r, _) in self.ins() {
            if r.vehicle() == vehicle && r.kind == FleetKind::Look as u32 {
                *out.entry(r.sequence).or_default() += 1;
            }
        }
        out
    }

    /// Waits (bounded) until every one of `seqs` of `vehicle` came in.
    fn wait_for(&mut self, vehicle: &str, seqs: impl IntoIterator<Item = u64> + Clone) -> Instant {
        let t = Instant::now();
        loop {
            let got = self.observations_of(vehicle);
            if seqs.clone().into_iter().all(|s| got.contains_key(&s)) {
                return Instant::now();
            }
            let missing: Vec<u64> = seqs
                .clone()
                .into_iter()
                .filter(|s| !got.contains_key(s))
                .collect();
            assert!(
                t.elapsed() < LIMIT,
                "{vehicle}'s observations {missing:?} never came"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn clear(&mut self) {
        self.seen();
        self.seen.clear();
    }
}

impl Drop for FakePlanner {
    fn drop(&mut self) {
        let _ = self.orders.send(Order::Stop);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn planner_thread(
    vehicle: &str,
    orders: mpsc::Receiver<Order>,
    events: mpsc::Sender<Event>,
    ready: mpsc::Sender<Result<(), String>>,
) {
    let ports = Link::open(vehicle, "planner").and_then(|link| {
        let out = link.outbox::<FleetOut>()?;
        let inbox = link.inbox::<FleetIn>()?;
        Ok((link, out, inbox))
    });
    let (_link, out, inbox) = match ports {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    let mut own: BTreeMap<u64, FleetRecord> = BTreeMap::new();
    let send = |r: FleetRecord| {
        if out.send(FleetOut(r)).is_ok() {
            let _ = events.send(Event::Sent(r, Instant::now()));
        }
    };
    let deadline = Instant::now() + Duration::from_secs(600);
    while Instant::now() < deadline {
        let _ = inbox.wait(Duration::from_millis(2));
        for FleetIn(r) in inbox.drain().unwrap_or_default() {
            let _ = events.send(Event::In(r, Instant::now()));
            if r.kind == FleetKind::Resend as u32 {
                own.range(r.sequence..).take(8).for_each(|(_, o)| send(*o));
            }
        }
        loop {
            match orders.try_recv() {
                Ok(Order::Send(r)) => {
                    if r.kind != FleetKind::Claim as u32 {
                        own.insert(r.sequence, r);
                    }
                    send(r);
                }
                Ok(Order::Lose(r)) => {
                    own.insert(r.sequence, r);
                }
                Ok(Order::Stop) | Err(mpsc::TryRecvError::Disconnected) => return,
                Err(mpsc::TryRecvError::Empty) => break,
            }
        }
    }
}

/// One vehicle's telemetry stage as a process, logging into `log`; stopped (SIGTERM, then
/// SIGKILL) when dropped.
struct Stage {
    mission: PathBuf,
    log: PathBuf,
    child: Option<Child>,
}

impl Stage {
    fn start(mission: &Path, log: &Path) -> Stage {
        let mut s = Stage {
            mission: mission.to_owned(),
            log: log.to_owned(),
            child: None,
        };
        s.restart();
        s
    }

    fn restart(&mut self) {
        self.stop();
        let log = File::options()
            .create(true)
            .append(true)
            .open(&self.log)
            .expect("the stage's log");
        let child = Command::new(env!("CARGO_BIN_EXE_telemetry-stage"))
            .arg("--mission")
            .arg(&self.mission)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start telemetry-stage");
        self.child = Some(child);
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    fn stop(&mut self) {
        let Some(mut c) = self.child.take() else {
            return;
        };
        let _ = testkit::signal(c.id(), Signal::SIGTERM);
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = c.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.kill();
        let _ = c.wait();
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Stage {
    fn drop(&mut self) {
        self.stop();
        if std::thread::panicking() {
            eprintln!("---- {} ----\n{}", self.log.display(), self.log_text());
        }
    }
}

/// Where each vehicle's telemetry listens and what it connects to (by vehicle).
struct Net {
    listen: Vec<Vec<String>>,
    connect: Vec<Vec<String>>,
}

/// One vehicle: its id, its telemetry and its stand-in planner.
struct Vehicle {
    id: String,
    out: PathBuf,
    stage: Stage,
    planner: FakePlanner,
}

/// The vehicles of one test and the search they share.
struct Fleet {
    prefix: String,
    search: u64,
    endpoints: Vec<String>,
    vehicles: Vec<Vehicle>,
    _dir: TempDir,
}

impl Fleet {
    /// `n` vehicles `<tag><pid>v<i>`, each listening on a free port and connecting to the
    /// others; returns once each one's claims reach every other.
    fn start(tag: &str, n: usize) -> Fleet {
        let listen: Vec<String> = (0..n)
            .map(|_| format!("tcp/127.0.0.1:{}", testkit::free_port()))
            .collect();
        let connect = (0..n)
            .map(|i| {
                let others = listen.iter().enumerate().filter(|(j, _)| *j != i);
                others.map(|(_, e)| e.clone()).collect()
            })
            .collect();
        let listen = listen.into_iter().map(|e| vec![e]).collect();
        Fleet::start_with(tag, Net { listen, connect })
    }

    /// Vehicles listening and connecting as `net` says.
    fn start_with(tag: &str, net: Net) -> Fleet {
        let dir = TempDir::new(&format!("telemetry-fleet-{tag}"));
        let pid = std::process::id();
        let prefix = format!("fleet{tag}{pid}");
        let n = net.listen.len();
        let endpoints: Vec<String> = net.listen.iter().flatten().cloned().collect();
        let mut searches = Vec::new();
        let vehicles = (0..n)
            .map(|i| {
                let id = format!("{tag}{pid}v{i}");
                let vdir = dir.sub(&id);
                let (listen, connect) = (net.listen[i].clone(), net.connect[i].clone());
                let mission = write_mission(&vdir, &id, &prefix, listen, connect);
                let file = mission::MissionFile::load(&mission).expect("the mission");
                searches.push(
                    file.search_fingerprint()
                        .expect("fingerprint")
                        .expect("a fleet"),
                );
                let planner = FakePlanner::start(&id);
                let stage = Stage::start(&mission, &vdir.join("telemetry.log"));
                Vehicle {
                    id,
                    out: vdir.join("out"),
                    stage,
                    planner,
                }
            })
            .collect();
        assert!(searches.windows(2).all(|w| w[0] == w[1]), "one search");
        let mut fleet = Fleet {
            prefix,
            search: searches[0],
            endpoints,
            vehicles,
            _dir: dir,
        };
        fleet.wait_connected();
        fleet
    }

    /// Sends claims from each vehicle until every other one has one; then forgets them.
    fn wait_connected(&mut self) {
        let t = Instant::now();
        for i in 0..self.vehicles.len() {
            let id = self.vehicles[i].id.clone();
            loop {
                self.vehicles[i].planner.send(self.claim(i, &[0]));
                std::thread::sleep(Duration::from_millis(100));
                let reached = (0..self.vehicles.len()).filter(|&j| j != i).all(|j| {
                    self.vehicles[j]
                        .planner
                        .ins()
                        .iter()
                        .any(|(r, _)| r.kind == FleetKind::Claim as u32 && r.vehicle() == id)
                });
                if reached {
                    break;
                }
                assert!(
                    t.elapsed() < LIMIT,
                    "{id}'s claims never reached the others"
                );
            }
        }
        for v in &mut self.vehicles {
            v.planner.clear();
        }
    }

    fn look(&self, i: usize, seq: u64) -> FleetRecord {
        look(&self.vehicles[i].id, self.search, seq)
    }

    fn claim(&self, i: usize, cells: &[u32]) -> FleetRecord {
        let mut r = FleetRecord::new(FleetKind::Claim, &self.vehicles[i].id, self.search);
        r.set_claim(cells);
        r
    }

    /// Stops every process and thread, cleans what dead nodes left, and checks that no
    /// vehicle's node lives on and /dev/shm holds nothing new.
    fn shut_down(self, shm_before: &[String]) {
        let ids: Vec<String> = self.vehicles.iter().map(|v| v.id.clone()).collect();
        drop(self);
        let _ = transport::clean_dead_nodes();
        for id in &ids {
            assert_eq!(
                transport::live_nodes(id).expect("nodes"),
                Vec::<String>::new()
            );
        }
        let new: Vec<String> = testkit::shm_entries()
            .into_iter()
            .filter(|e| !shm_before.contains(e))
            .collect();
        assert!(new.is_empty(), "left in /dev/shm: {new:?}");
    }
}

fn look(vehicle: &str, search: u64, seq: u64) -> FleetRecord {
    let mut r = FleetRecord::new(FleetKind::Look, vehicle, search);
    (r.sequence, r.cell, r.ratio, r.time_s) = (seq, (seq % 97) as u32, 0.35, seq as f64 * 4.5);
    r
}

/// A small mission of `vehicle` in search `valley` with its telemetry listening on `listen`
/// and connecting to `connect`.
fn write_mission(
    dir: &Path,
    vehicle: &str,
    prefix: &str,
    listen: Vec<String>,
    connect: Vec<String>,
) -> PathBuf {
    let frames = repo().join("data-sample/sar_frames_val");
    let mut m = Mission::new(vehicle);
    m.area = Area::thermal(400.0, 300.0);
    m.camera = Camera::sim(frames.join("person"), frames.join("none"));
    m.detector.model = repo().join("models/sar.onnx");
    m.output_dir = dir.join("out");
    m.telemetry = Some(Telemetry {
        connect,
        prefix: Some(prefix.to_owned()),
        listen,
        map_rate_hz: None,
        tls: None,
    });
    m.fleet = Some(FleetSection {
        search: "valley".into(),
        claim_ttl_s: None,
    });
    m.set_stage(StageEntry::new(
        "telemetry",
        env!("CARGO_BIN_EXE_telemetry-stage"),
    ));
    let path = dir.join("mission.toml");
    m.write(&path).expect("write the mission");
    path
}

/// The `p`-quantile of sorted `xs`, in milliseconds.
fn quantile_ms(xs: &[Duration], p: f64) -> f64 {
    let i = ((xs.len() as f64 - 1.0) * p).round() as usize;
    xs.get(i).map_or(f64::NAN, |d| d.as_secs_f64() * 1e3)
}

#[test]
fn looks_and_claims_reach_every_other_vehicle_once_and_foreign_records_are_dropped() {
    let _serial = serial();
    let shm_before = testkit::shm_entries();
    let mut fleet = Fleet::start("fa", 3);
    let ids: Vec<String> = fleet.vehicles.iter().map(|v| v.id.clone()).collect();
    const LOOKS: u64 = 200;
    let (latency, sending) = send_looks_one_by_one(&mut fleet, LOOKS);
    fleet.vehicles[2].planner.wait_for(&ids[0], 1..=LOOKS);
    claims_reach_the_others(&mut fleet);
    std::thread::sleep(SETTLE);
    for j in [1, 2] {
        let got = fleet.vehicles[j].planner.observations_of(&ids[0]);
        assert_eq!(got.len(), LOOKS as usize, "vehicle {j}");
        let repeated: Vec<_> = got.iter().filter(|(_, n)| **n != 1).collect();
        assert!(
            repeated.is_empty(),
            "vehicle {j} got looks more than once: {repeated:?}"
        );
    }
    let own_back = fleet.vehicles[0]
        .planner
        .ins()
        .iter()
        .filter(|(r, _)| r.vehicle() == ids[0] && r.kind != FleetKind::Resend as u32)
        .count();
    assert_eq!(own_back, 0, "a vehicle's own looks came back to it");
    foreign_records_are_dropped(&mut fleet);
    let bytes =
        serde_json::to_vec(&FleetMsg::try_from(&fleet.look(0, 1234)).expect("wire")).expect("json");
    println!(
        "fleet look fleet-out → other vehicle's fleet-in over zenoh on loopback, {} looks: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (fleet-out → a zenoh subscriber: p50 {:.2} ms, p99 {:.2} ms); a look is {} bytes of JSON on the link (key {} bytes)",
        latency.len(),
        quantile_ms(&latency, 0.5),
        quantile_ms(&latency, 0.99),
        quantile_ms(&latency, 1.0),
        quantile_ms(&sending, 0.5),
        quantile_ms(&sending, 0.99),
        bytes.len(),
        groundlink::keys::key(&fleet.prefix, &ids[0], groundlink::keys::Topic::FleetObs).len(),
    );
    fleet.shut_down(&shm_before);
}

/// Sends `looks` looks from vehicle 0, each once vehicle 1's planner has the one before;
/// returns, sorted, each one's time from vehicle 0's `fleet-out` to vehicle 1's `fleet-in`,
/// and to a zenoh subscriber of this process (the sending half).
fn send_looks_one_by_one(fleet: &mut Fleet, looks: u64) -> (Vec<Duration>, Vec<Duration>) {
    let from = fleet.vehicles[0].id.clone();
    let observer = open_session("peer", &[], &fleet.endpoints, None, None).expect("zenoh session");
    let (put_tx, put_rx) = mpsc::channel();
    let obs_key = groundlink::keys::key(&fleet.prefix, &from, groundlink::keys::Topic::FleetObs);
    let _puts = observer
        .declare_subscriber(obs_key)
        .callback(move |_| {
            let _ = put_tx.send(Instant::now());
        })
        .wait()
        .expect("subscribe");
    std::thread::sleep(Duration::from_millis(300));
    let (mut latency, mut sending) = (Vec::new(), Vec::new());
    for seq in 1..=looks {
        fleet.vehicles[0].planner.send(fleet.look(0, seq));
        fleet.vehicles[1].planner.wait_for(&from, [seq]);
        let put_at = put_rx.recv_timeout(LIMIT).ok();
        let sent = fleet.vehicles[0]
            .planner
            .seen()
            .iter()
            .rev()
            .find_map(|e| match e {
                Event::Sent(r, at) if r.sequence == seq && r.kind == FleetKind::Look as u32 => {
                    Some(*at)
                }
                _ => None,
            });
        let ins = fleet.vehicles[1].planner.ins();
        let got = ins
            .iter()
            .find(|(r, _)| r.vehicle() == from && r.sequence == seq);
        if let (Some(sent), Some((_, at))) = (sent, got) {
            latency.push(at.duration_since(sent));
            sending.extend(put_at.map(|p| p.saturating_duration_since(sent)));
        }
    }
    let _ = observer.close().wait();
    latency.sort();
    sending.sort();
    (latency, sending)
}

/// A claim of vehicle 1 reaches vehicles 0 and 2 with its cells.
fn claims_reach_the_others(fleet: &mut Fleet) {
    let claimer = fleet.vehicles[1].id.clone();
    let claim = fleet.claim(1, &[5, 6, 7]);
    fleet.vehicles[1].planner.send(claim);
    let t = Instant::now();
    for j in [0, 2] {
        loop {
            let got = fleet.vehicles[j].planner.ins().iter().any(|(r, _)| {
                r.kind == FleetKind::Claim as u32
                    && r.vehicle() == claimer
                    && r.claim() == [5, 6, 7]
            });
            if got {
                break;
            }
            assert!(t.elapsed() < LIMIT, "vehicle {j} never got the claim");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// A message of another search, one that is not JSON, and one of an unknown vehicle of this
/// search, put by this process on the fleet's keys: only the last reaches the planners, once,
/// and the refusals are logged naming the key (the other search's once).
fn foreign_records_are_dropped(fleet: &mut Fleet) {
    let session = open_session("peer", &[], &fleet.endpoints, None, None).expect("zenoh session");
    let foreign_key = format!("{}/intruder/fleet-obs", fleet.prefix);
    let ghost_key = format!("{}/ghost/fleet-obs", fleet.prefix);
    let json =
        |r: &FleetRecord| serde_json::to_vec(&FleetMsg::try_from(r).expect("wire")).expect("json");
    let other_search = json(&look("intruder", fleet.search ^ 1, 1));
    let ghost = json(&look("ghost", fleet.search, 1));
    let t = Instant::now();
    loop {
        session
            .put(&foreign_key, other_search.clone())
            .wait()
            .expect("put");
        session
            .put(&foreign_key, b"not json".to_vec())
            .wait()
            .expect("put");
        // Twice: a repeat on the wire reaches the planner once.
        session.put(&ghost_key, ghost.clone()).wait().expect("put");
        session.put(&ghost_key, ghost.clone()).wait().expect("put");
        std::thread::sleep(Duration::from_millis(100));
        let all = fleet
            .vehicles
            .iter_mut()
            .all(|v| v.planner.observations_of("ghost").contains_key(&1));
        if all {
            break;
        }
        assert!(
            t.elapsed() < LIMIT,
            "ghost's look never reached every planner"
        );
    }
    std::thread::sleep(SETTLE);
    for v in &mut fleet.vehicles {
        assert_eq!(
            v.planner.observations_of("ghost").get(&1),
            Some(&1),
            "{} got ghost's look once",
            v.id
        );
        let intruder = v
            .planner
            .ins()
            .iter()
            .filter(|(r, _)| r.vehicle() == "intruder")
            .count();
        assert_eq!(intruder, 0, "{} got a record of another search", v.id);
        let log = v.stage.log_text();
        assert!(
            log.contains(&format!(
                "refused a message on {foreign_key}: not a fleet message"
            )),
            "{log}"
        );
        let once = log.matches("dropping intruder's messages: search").count();
        assert_eq!(once, 1, "the other search is said once: {log}");
    }
    let _ = session.close().wait();
}

#[test]
fn a_restarted_telemetry_asks_its_planner_to_resend_from_its_first_missing_sequence() {
    let _serial = serial();
    let shm_before = testkit::shm_entries();
    let mut fleet = Fleet::start("fr", 2);
    let (a, b) = (fleet.vehicles[0].id.clone(), fleet.vehicles[1].id.clone());
    for seq in 1..=5 {
        fleet.vehicles[0].planner.send(fleet.look(0, seq));
    }
    fleet.vehicles[1].planner.wait_for(&a, 1..=5);
    // Killed, and a write cut short; the planner's looks 6 and 7 find no telemetry.
    fleet.vehicles[0].stage.kill();
    let own_log = fleet.vehicles[0].out.join("fleet/own.jsonl");
    let mut text = std::fs::read(&own_log).expect("the own log");
    text.extend_from_slice(b"{\"vehicle\":\"");
    std::fs::write(&own_log, &text).expect("a torn line");
    for seq in 6..=7 {
        fleet.vehicles[0].planner.lose(fleet.look(0, seq));
    }
    fleet.vehicles[0].planner.clear();
    fleet.vehicles[0].stage.restart();
    let first_resend = wait_resend(&mut fleet.vehicles[0].planner);
    assert_eq!(first_resend, 6, "asked from the first look its log lacks");
    fleet.vehicles[1].planner.wait_for(&a, 1..=7);
    // A gap while it runs (look 9 lost in an overflow of its inbox): asked again from 9.
    fleet.vehicles[0].planner.send(fleet.look(0, 8));
    fleet.vehicles[1].planner.wait_for(&a, [8]);
    fleet.vehicles[0].planner.clear();
    fleet.vehicles[0].planner.lose(fleet.look(0, 9));
    fleet.vehicles[0].planner.send(fleet.look(0, 10));
    assert_eq!(
        wait_resend(&mut fleet.vehicles[0].planner),
        9,
        "the gap before 10"
    );
    fleet.vehicles[1].planner.wait_for(&a, 1..=10);
    std::thread::sleep(SETTLE);
    let got = fleet.vehicles[1].planner.observations_of(&a);
    assert!(
        got.values().all(|&n| n == 1),
        "{b} got each look of {a} once: {got:?}"
    );
    let lines = std::fs::read_to_string(&own_log).expect("the own log");
    assert_eq!(lines.lines().count(), 10, "{lines}");
    assert!(lines.ends_with('\n'));
    fleet.shut_down(&shm_before);
}

/// The sequence of the next `Resend` the planner gets.
fn wait_resend(planner: &mut FakePlanner) -> u64 {
    let t = Instant::now();
    loop {
        if let Some((r, _)) = planner
            .ins()
            .iter()
            .find(|(r, _)| r.kind == FleetKind::Resend as u32)
        {
            return r.sequence;
        }
        assert!(t.elapsed() < LIMIT, "no Resend came");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_partitioned_vehicle_catches_up_on_every_missed_observation_through_fleet_history() {
    let _serial = serial();
    let shm_before = testkit::shm_entries();
    let mut fleet = Fleet::start("fp", 3);
    let ids: Vec<String> = fleet.vehicles.iter().map(|v| v.id.clone()).collect();
    for seq in 1..=3 {
        for i in 0..2 {
            fleet.vehicles[i].planner.send(fleet.look(i, seq));
        }
    }
    for id in &ids[..2] {
        fleet.vehicles[2].planner.wait_for(id, 1..=3);
    }
    fleet.vehicles[2].stage.stop();
    const LAST: u64 = 60;
    for seq in 4..=LAST {
        for i in 0..2 {
            fleet.vehicles[i].planner.send(fleet.look(i, seq));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    fleet.vehicles[1].planner.wait_for(&ids[0], 1..=LAST);
    fleet.vehicles[0].planner.wait_for(&ids[1], 1..=LAST);
    fleet.vehicles[2].planner.clear();
    let first_run = fleet.vehicles[2].stage.log_text().len();
    let rejoined = Instant::now();
    fleet.vehicles[2].stage.restart();
    let a = fleet.vehicles[2].planner.wait_for(&ids[0], 4..=LAST);
    let b = fleet.vehicles[2].planner.wait_for(&ids[1], 4..=LAST);
    let caught_up = a.max(b).duration_since(rejoined);
    std::thread::sleep(SETTLE);
    let log = fleet.vehicles[2].stage.log_text().split_off(first_run);
    for id in &ids[..2] {
        let n = log.matches(&format!("caught up with {id} after")).count();
        assert_eq!(n, 1, "one catch-up on {id} per rejoin: {log}");
    }
    println!(
        "fleet catch-up: a telemetry started after missing {} observations of each of 2 vehicles had them all {:.0} ms after its start (process start included)",
        LAST - 3,
        caught_up.as_secs_f64() * 1e3
    );
    fleet.shut_down(&shm_before);
}

/// How the relay's link fails.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Outage {
    /// Every connection is closed at once and new ones are refused: a radio modem that reports
    /// its loss, so zenoh learns of it at once.
    Closed,
    /// Bytes stop both ways without a close and new connections wait unanswered: out of radio
    /// range, so zenoh learns of it only when its lease runs out.
    Silent,
}

/// A TCP relay on loopback from `port` to `target` whose link can fail (see [`Outage`]) and
/// come back.
struct Relay {
    port: u16,
    link: RelayLink,
    thread: Option<JoinHandle<()>>,
}

impl Relay {
    fn start(target: u16) -> Relay {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind the relay");
        listener.set_nonblocking(true).expect("non-blocking");
        let port = listener.local_addr().expect("address").port();
        let link = RelayLink::default();
        let thread = {
            let link = link.clone();
            std::thread::spawn(move || relay_accept(&listener, target, &link))
        };
        Relay {
            port,
            link,
            thread: Some(thread),
        }
    }

    fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }

    /// Fails the link as `outage` says.
    fn fail(&self, outage: Outage) {
        match outage {
            Outage::Closed => self.close_all(),
            Outage::Silent => self.link.stalled.store(true, Ordering::SeqCst),
        }
    }

    /// Closes every connection and refuses new ones.
    fn close_all(&self) {
        self.link.cut.store(true, Ordering::SeqCst);
        let mut streams = self.link.streams.lock().unwrap_or_else(|e| e.into_inner());
        for s in streams.drain(..) {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    /// Bytes relayed so far, both ways.
    fn bytes(&self) -> u64 {
        self.link.bytes.load(Ordering::SeqCst)
    }

    fn restore(&self) {
        self.link.cut.store(false, Ordering::SeqCst);
        self.link.stalled.store(false, Ordering::SeqCst);
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.link.stop.store(true, Ordering::SeqCst);
        self.close_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What the relay's threads share.
#[derive(Default, Clone)]
struct RelayLink {
    /// Refuse new connections (the old ones were closed).
    cut: Arc<AtomicBool>,
    /// Move no byte and accept nothing.
    stalled: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    streams: Arc<Mutex<Vec<TcpStream>>>,
    /// Bytes relayed, both ways.
    bytes: Arc<AtomicU64>,
}

/// The longest the relay's threads run.
const RELAY_LIFE: Duration = Duration::from_secs(600);

/// Accepts until stopped (at most [`RELAY_LIFE`]), relaying each connection both ways.
fn relay_accept(listener: &TcpListener, target: u16, link: &RelayLink) {
    let deadline = Instant::now() + RELAY_LIFE;
    while !link.stop.load(Ordering::SeqCst) && Instant::now() < deadline {
        if link.stalled.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(10));
            continue;
        }
        let Ok((inbound, _)) = listener.accept() else {
            std::thread::sleep(Duration::from_millis(10));
            continue;
        };
        if link.cut.load(Ordering::SeqCst) {
            continue;
        }
        let Ok(outbound) = TcpStream::connect(("127.0.0.1", target)) else {
            continue;
        };
        let _ = inbound.set_nonblocking(false);
        let pairs = [(&inbound, &outbound), (&outbound, &inbound)];
        for (from, to) in pairs {
            if let (Ok(r), Ok(w)) = (from.try_clone(), to.try_clone()) {
                let link = link.clone();
                std::thread::spawn(move || relay_pump(r, w, &link));
            }
        }
        let mut kept = link.streams.lock().unwrap_or_else(|e| e.into_inner());
        kept.extend([inbound, outbound]);
    }
}

/// Copies `from` to `to` while the link is not stalled, until either side closes or the relay
/// stops; then closes both.
fn relay_pump(mut from: TcpStream, mut to: TcpStream, link: &RelayLink) {
    let _ = from.set_read_timeout(Some(Duration::from_millis(20)));
    let mut buf = vec![0u8; 1 << 16];
    let deadline = Instant::now() + RELAY_LIFE;
    while !link.stop.load(Ordering::SeqCst) && Instant::now() < deadline {
        if link.stalled.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(10));
            continue;
        }
        match from.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                if to.write_all(&buf[..n]).is_err() {
                    break;
                }
                link.bytes.fetch_add(n as u64, Ordering::SeqCst);
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(_) => break,
        }
    }
    let _ = to.shutdown(Shutdown::Both);
    let _ = from.shutdown(Shutdown::Both);
}

/// How long the link is down and how often each vehicle looks meanwhile.
struct Partition {
    outage: Outage,
    length: Duration,
    look_every: Duration,
}

/// Vehicle 1 reaches vehicle 0 only through a relay (vehicle 0 only listens); after one look
/// each, the link fails for `p.length` while both vehicles look (and claim) every
/// `p.look_every`. Checks that once the link is back each vehicle gets every look of the other
/// once, through one catch-up per rejoin, and prints how long that took.
fn partition_and_rejoin(tag: &str, p: &Partition) {
    let shm_before = testkit::shm_entries();
    // Vehicle 0's port is known before it starts: the relay needs it.
    let target = testkit::free_port();
    let relay = Relay::start(target);
    let net = Net {
        listen: vec![
            vec![format!("tcp/127.0.0.1:{target}")],
            vec![format!("tcp/127.0.0.1:{}", testkit::free_port())],
        ],
        connect: vec![Vec::new(), vec![relay.endpoint()]],
    };
    let mut fleet = Fleet::start_with(tag, net);
    let ids: Vec<String> = fleet.vehicles.iter().map(|v| v.id.clone()).collect();
    // The link's cost of a look: vehicle 0 looks and claims, vehicle 1 only listens.
    const STEADY: u64 = 20;
    let bytes_before = relay.bytes();
    for seq in 1..=STEADY {
        fleet.vehicles[0].planner.send(fleet.look(0, seq));
        fleet.vehicles[0]
            .planner
            .send(fleet.claim(0, &[seq as u32]));
        std::thread::sleep(Duration::from_millis(50));
    }
    fleet.vehicles[1].planner.wait_for(&ids[0], 1..=STEADY);
    let per_look = (relay.bytes() - bytes_before) as f64 / STEADY as f64;
    fleet.vehicles[1].planner.send(fleet.look(1, 1));
    fleet.vehicles[0].planner.wait_for(&ids[1], [1]);
    relay.fail(p.outage);
    let down = Instant::now();
    let before = [STEADY, 1];
    let mut last = before;
    while down.elapsed() < p.length {
        std::thread::sleep(p.look_every.min(p.length.saturating_sub(down.elapsed())));
        for (i, seq) in last.iter_mut().enumerate() {
            *seq += 1;
            fleet.vehicles[i].planner.send(fleet.look(i, *seq));
            fleet.vehicles[i]
                .planner
                .send(fleet.claim(i, &[*seq as u32]));
        }
    }
    std::thread::sleep(Duration::from_millis(100));
    for (i, other) in [(1, 0), (0, 1)] {
        let during = fleet.vehicles[i].planner.observations_of(&ids[other]);
        assert_eq!(
            during.keys().copied().collect::<Vec<u64>>(),
            (1..=before[other]).collect::<Vec<u64>>(),
            "the link was down ({:?})",
            p.outage
        );
    }
    let logs_before: Vec<usize> = fleet
        .vehicles
        .iter()
        .map(|v| v.stage.log_text().len())
        .collect();
    let back = Instant::now();
    relay.restore();
    let mut took = Vec::new();
    for (i, other) in [(1, 0), (0, 1)] {
        let missed = before[other] + 1..=last[other];
        let done = fleet.vehicles[i].planner.wait_for(&ids[other], missed);
        took.push(done.duration_since(back).as_secs_f64() * 1e3);
    }
    std::thread::sleep(SETTLE);
    for (i, other) in [(1, 0), (0, 1)] {
        let got = fleet.vehicles[i].planner.observations_of(&ids[other]);
        assert!(got.values().all(|&n| n == 1), "each once: {got:?}");
        let log = fleet.vehicles[i].stage.log_text().split_off(logs_before[i]);
        let n = log
            .matches(&format!("caught up with {} after", ids[other]))
            .count();
        assert_eq!(
            n, 1,
            "{} catches up on {} once per rejoin: {log}",
            ids[i], ids[other]
        );
    }
    println!(
        "fleet link: a look with its claim is {per_look:.0} bytes through the relay (zenoh's framing included); link {:?} for {:.1} s, {} looks of each vehicle missed: vehicle 1 had vehicle 0's {:.0} ms and vehicle 0 had vehicle 1's {:.0} ms after the link came back (zenoh's reconnection included)",
        p.outage,
        p.length.as_secs_f64(),
        last[1] - 1,
        took[0],
        took[1]
    );
    fleet.shut_down(&shm_before);
    drop(relay);
}

#[test]
fn a_vehicle_whose_link_drops_catches_up_once_both_ways_when_it_comes_back() {
    let _serial = serial();
    partition_and_rejoin(
        "fl",
        &Partition {
            outage: Outage::Closed,
            length: Duration::from_millis(300),
            look_every: Duration::from_millis(15),
        },
    );
}

/// The benchmark of a 60 s partition, both ways a link can fail, a look (and a claim) of each
/// vehicle every second: `cargo test --release -p telemetry --test fleet -- --ignored
/// --nocapture` (about three minutes).
#[test]
#[ignore = "a benchmark of about three minutes: run with --ignored"]
fn a_60_s_partition_heals_both_ways() {
    let _serial = serial();
    for (tag, outage) in [("fb", Outage::Closed), ("fs", Outage::Silent)] {
        partition_and_rejoin(
            tag,
            &Partition {
                outage,
                length: Duration::from_secs(60),
                look_every: Duration::from_secs(1),
            },
        );
    }
}

#[test]
fn vehicles_that_only_connect_meet_through_a_router_and_catch_up_when_it_comes_back() {
    let _serial = serial();
    let shm_before = testkit::shm_entries();
    let endpoint = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let router = || {
        open_session("router", std::slice::from_ref(&endpoint), &[], None, None).expect("router")
    };
    let mut up = Some(router());
    let net = Net {
        listen: vec![Vec::new(), Vec::new()],
        connect: vec![vec![endpoint.clone()], vec![endpoint.clone()]],
    };
    let mut fleet = Fleet::start_with("fc", net);
    let ids: Vec<String> = fleet.vehicles.iter().map(|v| v.id.clone()).collect();
    fleet.vehicles[0].planner.send(fleet.look(0, 1));
    fleet.vehicles[1].planner.wait_for(&ids[0], [1]);
    if let Some(r) = up.take() {
        r.close().wait().expect("close the router");
    }
    for seq in 2..=10 {
        fleet.vehicles[0].planner.send(fleet.look(0, seq));
    }
    std::thread::sleep(Duration::from_millis(300));
    let first_run = fleet.vehicles[1].stage.log_text().len();
    up = Some(router());
    fleet.vehicles[1].planner.wait_for(&ids[0], 2..=10);
    std::thread::sleep(SETTLE);
    let got = fleet.vehicles[1].planner.observations_of(&ids[0]);
    assert!(got.values().all(|&n| n == 1), "each once: {got:?}");
    let log = fleet.vehicles[1].stage.log_text().split_off(first_run);
    let n = log
        .matches(&format!("caught up with {} after", ids[0]))
        .count();
    assert_eq!(n, 1, "one catch-up per rejoin: {log}");
    fleet.shut_down(&shm_before);
    drop(up);
}
