//! Mutual TLS and the shipped access-control file on loopback: a vehicle session listening on
//! `tls/127.0.0.1:<port>` with `session_config` and `config/access_control.json5`, and five
//! peers — the ground station (its own certificate), an intruder (a certificate of the same CA
//! with the wrong common name), a peer holding the vehicle's own certificate (CN `uav1`), a
//! rogue (a certificate named `ground-station` but signed by another CA) and a plain `tcp/`
//! peer. Then the fleet example `config/access_control_fleet.json5` between two vehicles
//! (`uav1`, `uav2`), a copy of a vehicle's certificate, an intruder and the ground station.
//! Certificates are made with rcgen (`testkit::pki`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use groundlink::security::{TlsFiles, session_config};
use testkit::TempDir;
use testkit::pki::{Ca, make_ca};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

/// Every wait of these tests, positive or negative.
const WAIT: Duration = Duration::from_secs(3);
const STATUS_KEY: &str = "sar/uav1/status";
const CMD_KEY: &str = "sar/uav1/cmd";
const STATE_KEY: &str = "sar/uav1/state";
const ALIVE_KEY: &str = "sar/uav1/alive/telemetry";

/// A leaf certificate with common name `cn`, signed by `ca`, valid as both TLS server and
/// client for `localhost` and 127.0.0.1; `trust` is the root CA its holder trusts.
fn make_leaf(dir: &Path, cn: &str, ca: &Ca, trust: &Path) -> TlsFiles {
    let leaf = testkit::pki::make_leaf(dir, cn, &["localhost", "127.0.0.1"], ca, trust);
    TlsFiles {
        root_ca: leaf.root_ca,
        cert: leaf.cert,
        key: leaf.key,
    }
}

/// The certificates of one test: the mission's CA and the vehicle's, ground station's,
/// intruder's and rogue's files.
struct Pki {
    _dir: TempDir,
    vehicle: TlsFiles,
    ground: TlsFiles,
    intruder: TlsFiles,
    rogue: TlsFiles,
}

fn make_pki(tag: &str) -> Pki {
    let dir = TempDir::new(&format!("telemetry-security-{tag}"));
    let ca = make_ca(dir.path(), "mission");
    let other = make_ca(dir.path(), "other");
    let vehicle = make_leaf(dir.path(), "uav1", &ca, &ca.cert_path);
    let ground = make_leaf(dir.path(), "ground-station", &ca, &ca.cert_path);
    let intruder = make_leaf(dir.path(), "intruder", &ca, &ca.cert_path);
    // The rogue claims to be the ground station, trusts the mission's CA (whose certificate
    // is public), but its certificate comes from another CA.
    let rogue_dir = dir.sub("rogue");
    let rogue = make_leaf(&rogue_dir, "ground-station", &other, &ca.cert_path);
    Pki {
        _dir: dir,
        vehicle,
        ground,
        intruder,
        rogue,
    }
}

fn shipped_acl() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/access_control.json5")
}

/// The vehicle: listens with TLS and the shipped ACL, publishes its status every 100 ms,
/// answers state queries, holds a liveliness token and keeps every command it receives.
struct Vehicle {
    session: Session,
    endpoint_port: u16,
    commands: Subscriber<FifoChannelHandler<Sample>>,
    stop: Arc<AtomicBool>,
    publisher: Option<JoinHandle<()>>,
    _queryable: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Vehicle {
    fn start(tls: &TlsFiles) -> Vehicle {
        let port = testkit::free_port();
        let config = session_config(
            "peer",
            &[format!("tls/127.0.0.1:{port}")],
            &[],
            Some(tls),
            Some(&shipped_acl()),
        )
        .expect("vehicle config");
        let session = zenoh::open(config).wait().expect("open vehicle session");
        let commands = session
            .declare_subscriber(CMD_KEY)
            .wait()
            .expect("command subscriber");
        let queryable = session
            .declare_queryable(STATE_KEY)
            .callback(|query| {
                let _ = query.reply(STATE_KEY, "state-of-uav1").wait();
            })
            .wait()
            .expect("state queryable");
        let token = session
            .liveliness()
            .declare_token(ALIVE_KEY)
            .wait()
            .expect("liveliness token");
        let stop = Arc::new(AtomicBool::new(false));
        let publisher = {
            let session = session.clone();
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut n = 0u32;
                // Bounded: the tests stop it long before.
                while !stop.load(Ordering::Relaxed) && n < 600 {
                    let _ = session.put(STATUS_KEY, format!("status {n}")).wait();
                    n += 1;
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        Vehicle {
            session,
            endpoint_port: port,
            commands,
            stop,
            publisher: Some(publisher),
            _queryable: queryable,
            _token: token,
        }
    }

    fn tls_endpoint(&self) -> String {
        format!("tls/127.0.0.1:{}", self.endpoint_port)
    }

    /// The commands received so far.
    fn received_commands(&self) -> Vec<String> {
        let mut out = Vec::new();
        while let Ok(Some(sample)) = self.commands.try_recv() {
            out.push(payload(&sample));
        }
        out
    }
}

impl Drop for Vehicle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.publisher.take() {
            let _ = t.join();
        }
        let _ = self.session.close().wait();
    }
}

fn payload(sample: &Sample) -> String {
    sample
        .payload()
        .try_to_string()
        .map(|s| s.into_owned())
        .unwrap_or_default()
}

/// A peer session connecting to `endpoint`, with `tls` (and the shipped ACL when `acl`).
fn peer(endpoint: &str, tls: Option<&TlsFiles>, acl: bool) -> Session {
    let acl_file = shipped_acl();
    peer_with_acl(endpoint, tls, acl.then_some(acl_file.as_path()))
}

/// A peer session connecting to `endpoint`, with `tls` and the access-control file `acl`.
fn peer_with_acl(endpoint: &str, tls: Option<&TlsFiles>, acl: Option<&Path>) -> Session {
    let config =
        session_config("peer", &[], &[endpoint.to_string()], tls, acl).expect("peer config");
    zenoh::open(config).wait().expect("open peer session")
}

/// Whether `session` has `vehicle` among its peers within [`WAIT`].
fn connected_to(session: &Session, vehicle: &Vehicle) -> bool {
    connected_to_session(session, &vehicle.session)
}

/// Whether `session` has `other` among its peers within [`WAIT`].
fn connected_to_session(session: &Session, other: &Session) -> bool {
    let target = other.zid();
    let deadline = Instant::now() + WAIT;
    while Instant::now() < deadline {
        if session.info().peers_zid().wait().any(|z| z == target) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// Puts commands on the vehicle's command key every 100 ms until the vehicle has one, or
/// [`WAIT`] has passed; returns what the vehicle received.
fn send_commands(sender: &Session, vehicle: &Vehicle) -> Vec<String> {
    send_labelled_commands(sender, vehicle, "command")
}

/// [`send_commands`] with payloads `<label> <n>`, so a test can tell whose commands arrived.
fn send_labelled_commands(sender: &Session, vehicle: &Vehicle, label: &str) -> Vec<String> {
    let deadline = Instant::now() + WAIT;
    let mut got = Vec::new();
    let mut n = 0;
    while Instant::now() < deadline && got.is_empty() {
        sender
            .put(CMD_KEY, format!("{label} {n}"))
            .wait()
            .expect("put command");
        n += 1;
        std::thread::sleep(Duration::from_millis(100));
        got = vehicle.received_commands();
    }
    got
}

/// What `session` learns of the vehicle within [`WAIT`]: a status sample, state replies,
/// liveliness of the vehicle's token.
struct Seen {
    status: Option<String>,
    state: Vec<String>,
    alive: bool,
}

fn observe(session: &Session) -> Seen {
    let alive = session
        .liveliness()
        .declare_subscriber("sar/*/alive/**")
        .history(true)
        .wait()
        .expect("liveliness subscriber");
    let status = session
        .declare_subscriber("sar/*/status")
        .wait()
        .expect("status subscriber");
    let first = status
        .recv_timeout(WAIT)
        .ok()
        .flatten()
        .map(|s| payload(&s));
    let replies = session
        .get("sar/*/state")
        .timeout(Duration::from_secs(1))
        .wait()
        .expect("state query");
    let mut state = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            state.push(payload(sample));
        }
    }
    let mut saw_alive = false;
    while let Ok(Some(sample)) = alive.try_recv() {
        if sample.kind() == SampleKind::Put && sample.key_expr().as_str() == ALIVE_KEY {
            saw_alive = true;
        }
    }
    Seen {
        status: first,
        state,
        alive: saw_alive,
    }
}

#[test]
fn the_ground_station_gets_telemetry_and_its_commands_reach_the_vehicle() {
    let pki = make_pki("ground");
    let vehicle = Vehicle::start(&pki.vehicle);
    // The ground station runs the same ACL file: there the `uav1` rules apply.
    let ground = peer(&vehicle.tls_endpoint(), Some(&pki.ground), true);
    assert!(connected_to(&ground, &vehicle), "ground never connected");

    let seen = observe(&ground);
    let status = seen.status.expect("the ground got no status");
    assert!(status.starts_with("status "), "{status}");
    assert_eq!(seen.state, vec!["state-of-uav1".to_string()]);
    assert!(
        seen.alive,
        "the ground did not see the vehicle's liveliness token"
    );

    let commands = send_commands(&ground, &vehicle);
    assert!(
        commands.iter().any(|c| c.starts_with("command ")),
        "no command reached the vehicle: {commands:?}"
    );
    let _ = ground.close().wait();
}

#[test]
fn an_intruder_with_a_valid_certificate_but_the_wrong_name_gets_nothing_and_commands_nothing() {
    let pki = make_pki("intruder");
    let vehicle = Vehicle::start(&pki.vehicle);
    let intruder = peer(&vehicle.tls_endpoint(), Some(&pki.intruder), false);
    // The TLS link is up (same CA): what stops it is the access control.
    assert!(
        connected_to(&intruder, &vehicle),
        "intruder never connected"
    );

    let seen = observe(&intruder);
    assert_eq!(seen.status, None, "the intruder received the status");
    assert!(
        seen.state.is_empty(),
        "the intruder's query was answered: {:?}",
        seen.state
    );
    assert!(!seen.alive, "the intruder saw the vehicle's liveliness");

    let commands = send_commands(&intruder, &vehicle);
    assert!(
        commands.is_empty(),
        "the intruder's commands arrived: {commands:?}"
    );
    let _ = intruder.close().wait();
}

#[test]
fn a_peer_with_the_vehicles_own_certificate_cannot_command_it() {
    let pki = make_pki("own-cert");
    let vehicle = Vehicle::start(&pki.vehicle);
    // The vehicle's certificate copied off the vehicle (or a second process holding it): the
    // link is up and the peer is `uav1` to the access control, which lets `uav1` publish its
    // telemetry, but a command must come from the ground station's certificate only.
    let twin = peer(&vehicle.tls_endpoint(), Some(&pki.vehicle), false);
    assert!(
        connected_to(&twin, &vehicle),
        "the peer with the vehicle's certificate never connected"
    );
    let commands = send_labelled_commands(&twin, &vehicle, "twin");
    assert!(
        commands.is_empty(),
        "commands put with the vehicle's own certificate arrived: {commands:?}"
    );
    // The vehicle still takes the ground station's commands, so the refusal above is the
    // certificate's, not a vehicle that takes none; and none of the twin's came late.
    let ground = peer(&vehicle.tls_endpoint(), Some(&pki.ground), true);
    assert!(connected_to(&ground, &vehicle), "ground never connected");
    let mut received = send_labelled_commands(&ground, &vehicle, "ground");
    assert!(
        received.iter().any(|c| c.starts_with("ground ")),
        "no command of the ground station reached the vehicle: {received:?}"
    );
    received.extend(vehicle.received_commands());
    assert!(
        received.iter().all(|c| c.starts_with("ground ")),
        "a command put with the vehicle's own certificate arrived: {received:?}"
    );
    let _ = twin.close().wait();
    let _ = ground.close().wait();
}

#[test]
fn a_rogue_certificate_from_another_ca_cannot_connect() {
    let pki = make_pki("rogue");
    let vehicle = Vehicle::start(&pki.vehicle);
    let rogue = peer(&vehicle.tls_endpoint(), Some(&pki.rogue), false);
    assert!(
        !connected_to(&rogue, &vehicle),
        "a certificate from another CA was accepted"
    );
    let seen = observe(&rogue);
    assert_eq!(seen.status, None);
    assert!(seen.state.is_empty());
    assert!(!seen.alive);
    let commands = send_commands(&rogue, &vehicle);
    assert!(
        commands.is_empty(),
        "the rogue's commands arrived: {commands:?}"
    );
    let _ = rogue.close().wait();
}

#[test]
fn a_plain_tcp_peer_gets_nothing_from_a_tls_only_vehicle() {
    let pki = make_pki("tcp");
    let vehicle = Vehicle::start(&pki.vehicle);
    let plain = peer(
        &format!("tcp/127.0.0.1:{}", vehicle.endpoint_port),
        None,
        false,
    );
    assert!(
        !connected_to(&plain, &vehicle),
        "a plain TCP peer connected"
    );
    let seen = observe(&plain);
    assert_eq!(seen.status, None);
    assert!(seen.state.is_empty());
    assert!(!seen.alive);
    let commands = send_commands(&plain, &vehicle);
    assert!(
        commands.is_empty(),
        "plain TCP commands arrived: {commands:?}"
    );
    let _ = plain.close().wait();
}

// ---- The fleet example: vehicles that share their looks and command no one ----

fn fleet_acl() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/access_control_fleet.json5")
}

/// A vehicle of the fleet as the access control sees it: TLS and the fleet ACL, listening on
/// a port of its own and connecting to `connect`; subscribed to its own command key and to
/// the others' observations and claims; answering its `fleet-history`; holding its telemetry
/// token.
struct FleetVehicle {
    name: String,
    session: Session,
    port: u16,
    commands: Subscriber<FifoChannelHandler<Sample>>,
    fleet: Vec<Subscriber<FifoChannelHandler<Sample>>>,
    _history: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl FleetVehicle {
    fn start(name: &str, tls: &TlsFiles, connect: &[String]) -> FleetVehicle {
        let port = testkit::free_port();
        let listen = [format!("tls/127.0.0.1:{port}")];
        let config = session_config("peer", &listen, connect, Some(tls), Some(&fleet_acl()))
            .expect("vehicle config");
        let session = zenoh::open(config).wait().expect("open vehicle session");
        let commands = session
            .declare_subscriber(format!("sar/{name}/cmd"))
            .wait()
            .expect("command subscriber");
        // As the telemetry stage subscribes: one subscriber per topic.
        let fleet = ["sar/*/fleet-obs", "sar/*/fleet-claim"]
            .map(|k| {
                session
                    .declare_subscriber(k)
                    .allowed_origin(zenoh::sample::Locality::Remote)
                    .wait()
                    .expect("fleet subscriber")
            })
            .into();
        let history_key = format!("sar/{name}/fleet-history");
        let answer = format!("history-of-{name}");
        let history = session
            .declare_queryable(&history_key)
            .callback({
                let history_key = history_key.clone();
                move |q| {
                    let _ = q.reply(&history_key, answer.clone()).wait();
                }
            })
            .wait()
            .expect("history queryable");
        let token = session
            .liveliness()
            .declare_token(format!("sar/{name}/alive/telemetry"))
            .wait()
            .expect("telemetry token");
        FleetVehicle {
            name: name.to_owned(),
            session,
            port,
            commands,
            fleet,
            _history: history,
            _token: token,
        }
    }

    fn endpoint(&self) -> String {
        format!("tls/127.0.0.1:{}", self.port)
    }

    /// The (key, payload) of the fleet messages received so far.
    fn fleet_received(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        for sub in &self.fleet {
            while let Ok(Some(s)) = sub.try_recv() {
                out.push((s.key_expr().as_str().to_owned(), payload(&s)));
            }
        }
        out
    }

    fn received_commands(&self) -> Vec<String> {
        let mut out = Vec::new();
        while let Ok(Some(s)) = self.commands.try_recv() {
            out.push(payload(&s));
        }
        out
    }
}

impl Drop for FleetVehicle {
    fn drop(&mut self) {
        let _ = self.session.close().wait();
    }
}

/// Puts `value` on `key` from `from` every 100 ms until `seen` says it arrived (or [`WAIT`]).
fn put_until(from: &Session, key: &str, value: &str, mut seen: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + WAIT;
    while Instant::now() < deadline {
        from.put(key, value.to_owned()).wait().expect("put");
        std::thread::sleep(Duration::from_millis(100));
        if seen() {
            return true;
        }
    }
    false
}

/// The payloads of the replies to `selector` within a second.
fn replies(session: &Session, selector: &str) -> Vec<String> {
    let replies = session
        .get(selector)
        .timeout(Duration::from_secs(1))
        .wait()
        .expect("query");
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            out.push(payload(sample));
        }
    }
    out
}

/// Whether a querier of `vehicle`'s `fleet-history` on `session` sees its queryable within
/// [`WAIT`] (the telemetry stage sends a catch-up query only then).
fn history_found(session: &Session, vehicle: &str) -> bool {
    let querier = session
        .declare_querier(format!("sar/{vehicle}/fleet-history"))
        .wait()
        .expect("querier");
    let deadline = Instant::now() + WAIT;
    while Instant::now() < deadline {
        if querier.matching_status().wait().is_ok_and(|m| m.matching()) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// The keys of the liveliness tokens `session` sees under `pattern`.
fn tokens(session: &Session, pattern: &str) -> Vec<String> {
    let replies = session
        .liveliness()
        .get(pattern)
        .timeout(Duration::from_secs(1))
        .wait()
        .expect("liveliness query");
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            out.push(sample.key_expr().as_str().to_owned());
        }
    }
    out
}

struct FleetPki {
    _dir: TempDir,
    uav1: TlsFiles,
    uav2: TlsFiles,
    ground: TlsFiles,
    intruder: TlsFiles,
}

fn make_fleet_pki() -> FleetPki {
    let dir = TempDir::new("telemetry-security-fleet");
    let ca = make_ca(dir.path(), "mission");
    let leaf = |cn: &str| make_leaf(dir.path(), cn, &ca, &ca.cert_path);
    FleetPki {
        uav1: leaf("uav1"),
        uav2: leaf("uav2"),
        ground: leaf("ground-station"),
        intruder: leaf("intruder"),
        _dir: dir,
    }
}

#[test]
fn in_a_fleet_vehicles_share_looks_claims_and_histories_and_command_no_one() {
    let pki = make_fleet_pki();
    let uav2 = FleetVehicle::start("uav2", &pki.uav2, &[]);
    let uav1 = FleetVehicle::start("uav1", &pki.uav1, &[uav2.endpoint()]);
    assert!(
        connected_to_session(&uav1.session, &uav2.session),
        "the vehicles never connected"
    );

    // What a vehicle of the fleet may do: its own looks and claims reach the other, each
    // answers the other's history query and sees its telemetry token.
    for (from, to, topic) in [
        (&uav1, &uav2, "fleet-obs"),
        (&uav1, &uav2, "fleet-claim"),
        (&uav2, &uav1, "fleet-obs"),
    ] {
        let key = format!("sar/{}/{topic}", from.name);
        let mut got = Vec::new();
        let arrived = put_until(&from.session, &key, "look", || {
            got.extend(to.fleet_received());
            got.iter().any(|(k, _)| *k == key)
        });
        assert!(arrived, "{key} never reached {}", to.name);
    }
    for (asker, asked) in [(&uav1, &uav2), (&uav2, &uav1)] {
        assert!(
            history_found(&asker.session, &asked.name),
            "{}'s querier never saw {}'s fleet-history queryable",
            asker.name,
            asked.name
        );
        let selector = format!("sar/{}/fleet-history?after=3", asked.name);
        assert_eq!(
            replies(&asker.session, &selector),
            vec![format!("history-of-{}", asked.name)],
            "{} asked {}'s history",
            asker.name,
            asked.name
        );
    }
    let seen = tokens(&uav1.session, "sar/*/alive/telemetry");
    assert!(
        seen.contains(&"sar/uav2/alive/telemetry".to_string()),
        "uav1 does not see uav2's telemetry token: {seen:?}"
    );

    // What none may do: uav1 puts on uav2's command key and speaks for uav2; a copy of uav2's
    // own certificate puts on uav2's command key; an intruder (same CA, unknown name) puts,
    // listens and asks.
    let twin = peer_with_acl(&uav2.endpoint(), Some(&pki.uav2), None);
    let intruder = peer_with_acl(&uav2.endpoint(), Some(&pki.intruder), None);
    assert!(
        connected_to_session(&twin, &uav2.session),
        "the twin never connected"
    );
    assert!(
        connected_to_session(&intruder, &uav2.session),
        "the intruder never connected"
    );
    let overheard = intruder
        .declare_subscriber("sar/**")
        .allowed_origin(zenoh::sample::Locality::Remote)
        .wait()
        .expect("intruder's subscriber");
    let deadline = Instant::now() + WAIT;
    while Instant::now() < deadline {
        let puts = [
            (&uav1.session, "sar/uav2/cmd", "uav1-command"),
            (&uav1.session, "sar/uav2/fleet-obs", "forged"),
            (&twin, "sar/uav2/cmd", "twin-command"),
            (&intruder, "sar/uav2/cmd", "intruder-command"),
            (&intruder, "sar/intruder/fleet-obs", "intruder-look"),
            (&uav2.session, "sar/uav2/fleet-obs", "uav2-look"),
        ];
        for (session, key, value) in puts {
            session.put(key, value).wait().expect("put");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        uav2.received_commands(),
        Vec::<String>::new(),
        "a vehicle's certificate commanded uav2"
    );
    let at_uav2 = uav2.fleet_received();
    assert!(
        at_uav2.is_empty(),
        "uav2 took a forged or foreign look: {at_uav2:?}"
    );
    let mut heard = Vec::new();
    while let Ok(Some(s)) = overheard.try_recv() {
        heard.push(s.key_expr().as_str().to_owned());
    }
    assert!(heard.is_empty(), "the intruder overheard {heard:?}");
    assert!(
        replies(&intruder, "sar/*/fleet-history").is_empty(),
        "the intruder's query was answered"
    );
    assert!(
        tokens(&intruder, "sar/**").is_empty(),
        "the intruder saw a token"
    );

    // The ground station's command does reach uav2: the refusals above are the certificates'.
    let ground = peer_with_acl(&uav2.endpoint(), Some(&pki.ground), Some(&fleet_acl()));
    assert!(
        connected_to_session(&ground, &uav2.session),
        "the ground never connected"
    );
    let mut commands = Vec::new();
    let arrived = put_until(&ground, "sar/uav2/cmd", "ground-command", || {
        commands.extend(uav2.received_commands());
        !commands.is_empty()
    });
    assert!(arrived, "the ground station's command never reached uav2");
    assert!(
        commands.iter().all(|c| c == "ground-command"),
        "{commands:?}"
    );
    for s in [twin, intruder, ground] {
        let _ = s.close().wait();
    }
}
