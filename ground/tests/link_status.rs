//! The `ground` binary says whether it has a link, to whom, and why not: an unreachable
//! endpoint, a TLS handshake refused (no certificate, another CA, a certificate for another
//! name) and the station's own access control refusing a message are reported with their
//! reason on stderr and in `--json`, and `--wait-s` exits non-zero when no vehicle is heard.
//! A vehicle heard is reported with its peer and when it was last heard. Everything on
//! loopback, each test on its own ports; every process is waited for or killed.

mod common;

use groundlink::keys::{Topic, alive_key, key};
use groundlink::security::TlsFiles;
use groundlink::session::open_session;
use groundlink::wire::{MissionState, StatusMsg};
use mission::TlsConfig;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use testkit::TempDir;
use testkit::pki::{Ca, make_ca};
use zenoh::Wait;

/// How long the station waits for a vehicle in the failing cases.
const WAIT_S: &str = "2.5";

/// Bound on one run of the station.
const RUN_LIMIT: Duration = Duration::from_secs(20);

/// Runs `ground` with `args` to its end (killed past [`RUN_LIMIT`]).
fn run_ground(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_ground"))
        .args(args)
        .env("RUST_LOG", "info,zenoh=error")
        .env_remove("RUST_BACKTRACE")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting ground");
    let t = Instant::now();
    while child.try_wait().expect("waiting for ground").is_none() {
        if t.elapsed() > RUN_LIMIT {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().expect("ground's output")
}

/// The `link` lines of a `--json` run.
fn link_lines(out: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["event"] == "link")
        .collect()
}

/// Checks a run that heard nothing: exit 1 naming the wait, and a refusal of `kind` at
/// `endpoint` whose reason contains one of `words`, on stderr and in the last link line.
fn assert_refused(out: &Output, kind: &str, endpoint: &str, words: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "exit status; stderr:\n{stderr}");
    assert!(
        stderr.contains("no vehicle heard within 2.5 s"),
        "the reason to exit: {stderr}"
    );
    let lines = link_lines(out);
    let last = lines.last().expect("a link line on stdout");
    assert_eq!(last["linked"], false, "{last}");
    let refusals = last["refusals"].as_array().expect("refusals");
    let found = refusals
        .iter()
        .find(|r| r["kind"] == kind && r["endpoint"] == endpoint);
    let r = found.unwrap_or_else(|| panic!("no {kind} refusal of {endpoint} in {last}"));
    let reason = r["reason"].as_str().expect("a reason");
    assert!(
        words.iter().any(|w| reason.contains(w)),
        "reason {reason:?} names none of {words:?}"
    );
    assert!(
        stderr.contains(&format!("{endpoint}: ")) && stderr.contains(reason),
        "stderr reports the refusal: {stderr}"
    );
}

#[test]
fn an_unreachable_endpoint_is_reported_and_wait_s_exits_non_zero() {
    let endpoint = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let t = Instant::now();
    let out = run_ground(&["--connect", &endpoint, "--json", "--wait-s", WAIT_S]);
    assert!(
        t.elapsed() < Duration::from_secs(10),
        "took {:?}",
        t.elapsed()
    );
    assert_refused(&out, "unreachable", &endpoint, &["Connection refused"]);
    let first = &link_lines(&out)[0];
    assert_eq!(first["connect"], serde_json::json!([endpoint]));
    assert_eq!(first["peers"], serde_json::json!([]));
}

/// A vehicle's session: listening on `endpoint` (TLS when `tls` is given), publishing its
/// status every 100 ms and holding telemetry's liveliness token, until dropped.
struct Vehicle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Vehicle {
    fn start(endpoint: &str, tls: Option<&TlsFiles>) -> Vehicle {
        let tls = tls.map(|t| TlsConfig {
            root_ca: t.root_ca.clone(),
            cert: t.cert.clone(),
            key: t.key.clone(),
        });
        let session = open_session("peer", &[endpoint.to_owned()], &[], tls.as_ref(), None)
            .expect("vehicle session");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let _token = session
                .liveliness()
                .declare_token(alive_key("sar", "uav1", "telemetry"))
                .wait()
                .expect("token");
            let status = status_json();
            while !flag.load(Ordering::SeqCst) {
                let _ = session
                    .put(key("sar", "uav1", Topic::Status), status.clone())
                    .wait();
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = session.close().wait();
        });
        Vehicle {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Vehicle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn status_json() -> Vec<u8> {
    serde_json::to_vec(&StatusMsg {
        vehicle: "uav1".into(),
        state: MissionState::Running,
        looks: 0,
        time_s: 1.0,
        energy_j: 2.0,
        searched: 0.0,
        cell: 0,
        false_alarms: 0,
        found_cell: None,
        cells: 4,
    })
    .expect("status JSON")
}

#[test]
fn a_heard_vehicle_is_reported_with_its_peer_and_when_it_was_last_heard() {
    let endpoint = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let _vehicle = Vehicle::start(&endpoint, None);
    let out = run_ground(&[
        "--connect",
        &endpoint,
        "--json",
        "--wait-s",
        "5",
        "--duration-s",
        "3",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr:\n{stderr}");
    let lines = link_lines(&out);
    let linked = lines
        .iter()
        .find(|l| l["linked"] == true)
        .unwrap_or_else(|| panic!("no linked line in {lines:?}"));
    assert_eq!(
        linked["peers"].as_array().map(Vec::len),
        Some(1),
        "{linked}"
    );
    assert!(
        linked["linked_since_unix_ms"].as_u64().is_some(),
        "{linked}"
    );
    assert!(
        stderr.contains("link: 1 peer ("),
        "the link is logged: {stderr}"
    );
    // The last line (at the latest 5 s after the first) holds the vehicle and when it was
    // heard: before the line was written, and not long before.
    let last = lines.last().expect("a link line");
    let v = last["vehicles"]
        .as_array()
        .and_then(|vs| vs.iter().find(|v| v["vehicle"] == "uav1"))
        .unwrap_or_else(|| panic!("uav1 not in {last}"));
    let heard = v["last_heard_unix_ms"].as_u64().expect("last heard");
    let now = last["now_unix_ms"].as_u64().expect("now");
    assert!(
        heard <= now && now - heard < 2_000,
        "heard {heard}, now {now}"
    );
}

/// The certificates of one TLS test.
struct Pki {
    dir: TempDir,
    /// The vehicle's: CN `uav1`, for localhost and 127.0.0.1, trusting the mission's CA.
    vehicle: TlsFiles,
    /// The station's: CN `ground-station`, same CA.
    ground: TlsFiles,
}

fn pki(tag: &str) -> (Pki, Ca) {
    let dir = TempDir::new(&format!("ground-link-{tag}"));
    let ca = make_ca(dir.path(), "mission");
    let names = ["localhost", "127.0.0.1"];
    let vehicle = make_leaf(dir.path(), "uav1", &names, &ca, &ca.cert_path);
    let ground = make_leaf(dir.path(), "ground-station", &names, &ca, &ca.cert_path);
    (
        Pki {
            dir,
            vehicle,
            ground,
        },
        ca,
    )
}

fn tls_args<'a>(t: &'a TlsFiles, endpoint: &'a str) -> Vec<&'a str> {
    let s = |p: &'a std::path::Path| p.to_str().expect("UTF-8 path");
    vec![
        "--connect",
        endpoint,
        "--tls-ca",
        s(&t.root_ca),
        "--tls-cert",
        s(&t.cert),
        "--tls-key",
        s(&t.key),
        "--json",
        "--wait-s",
        WAIT_S,
    ]
}

#[test]
fn tls_refusals_are_reported_with_their_reason() {
    let (p, _ca) = pki("tls");
    let endpoint = format!("tls/127.0.0.1:{}", testkit::free_port());
    let _vehicle = Vehicle::start(&endpoint, Some(&p.vehicle));
    // The station's own certificate and CA work: the vehicle is heard.
    let mut ok = tls_args(&p.ground, &endpoint);
    ok.extend(["--duration-s", "3"]);
    let out = run_ground(&ok);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // No certificate at all.
    let out = run_ground(&["--connect", &endpoint, "--json", "--wait-s", WAIT_S]);
    assert_refused(&out, "tls", &endpoint, &["certificate", "Certificate"]);
    // A station that trusts another CA: the vehicle's certificate is not from it.
    let other = make_ca(&p.dir.sub("other"), "other");
    let stranger = TlsFiles {
        root_ca: other.cert_path.clone(),
        ..p.ground.clone()
    };
    let out = run_ground(&tls_args(&stranger, &endpoint));
    assert_refused(&out, "tls", &endpoint, &["UnknownIssuer"]);
}

#[test]
fn a_vehicle_certificate_for_another_name_is_refused_with_that_reason() {
    let (p, ca) = pki("name");
    let wrong = make_leaf(
        &p.dir.sub("wrong"),
        "uav1",
        &["elsewhere.example"],
        &ca,
        &ca.cert_path,
    );
    let endpoint = format!("tls/127.0.0.1:{}", testkit::free_port());
    let _vehicle = Vehicle::start(&endpoint, Some(&wrong));
    let out = run_ground(&tls_args(&p.ground, &endpoint));
    assert_refused(&out, "tls", &endpoint, &["not valid for name"]);
}

#[test]
fn the_stations_access_control_refusing_the_vehicle_is_reported() {
    let dir = TempDir::new("ground-link-acl");
    let acl = dir.join("acl.json5");
    std::fs::write(
        &acl,
        r#"{ enabled: true, default_permission: "allow",
             rules: [{ id: "no-telemetry", messages: ["put", "liveliness_token"],
                       flows: ["ingress"],
                       permission: "deny", key_exprs: ["sar/**"] }],
             subjects: [{ id: "tcp-peers", link_protocols: ["tcp"] }],
             policies: [{ rules: ["no-telemetry"], subjects: ["tcp-peers"] }] }"#,
    )
    .expect("write the ACL");
    let endpoint = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let _vehicle = Vehicle::start(&endpoint, None);
    let acl_arg = acl.to_str().expect("UTF-8 path");
    let out = run_ground(&[
        "--connect",
        &endpoint,
        "--access-control",
        acl_arg,
        "--json",
        "--wait-s",
        WAIT_S,
        "--duration-s",
        "8",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    let last = link_lines(&out).pop().expect("a link line");
    assert_eq!(last["linked"], true, "the link is up: {last}");
    let refusals = last["refusals"].as_array().expect("refusals");
    let r = refusals
        .iter()
        .find(|r| r["kind"] == "access-control" && r["endpoint"] == "sar/uav1/status")
        .unwrap_or_else(|| panic!("no access-control refusal of the status in {last}"));
    assert!(
        r["reason"]
            .as_str()
            .is_some_and(|s| s.contains("unauthorized")),
        "{r}"
    );
    assert!(stderr.contains("access control refused"), "{stderr}");
}

/// [`testkit::pki::make_leaf`] as the station's TLS files.
fn make_leaf(dir: &Path, cn: &str, sans: &[&str], ca: &Ca, trust: &Path) -> TlsFiles {
    let leaf = testkit::pki::make_leaf(dir, cn, sans, ca, trust);
    TlsFiles {
        root_ca: leaf.root_ca,
        cert: leaf.cert,
        key: leaf.key,
    }
}
