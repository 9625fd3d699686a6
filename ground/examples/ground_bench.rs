//! Benchmarks of the ground link over loopback, against the real `telemetry-stage` process:
//!
//! - delay from a detection published on the vehicle to its alert at the ground station
//!   (median and p99), plain TCP and TLS with mutual authentication;
//! - catch-up time of a ground station joining mid-mission (query → decoded map applied),
//!   with the default mission's 5,056-cell map and with a 1,000,000-cell map;
//! - the loop's time per cell on the default mission with telemetry running (and a ground
//!   station following it) against without the telemetry stage, `--loops N` runs each.
//!
//! The bench plays the camera, detector and planner over iceoryx2 (a frame, its positive
//! detection, the planner's alert and status), so only telemetry and zenoh are timed.
//! Run with `cargo run --release -p ground --example ground_bench` after building the
//! release binaries (`bash scripts/run.sh` does).

use anyhow::{Context, bail};
use ground::fleet::{Fleet, GroundEvent};
use ground::link::{GroundLink, GroundSettings};
use groundlink::unix_ns;
use messages::wire::{AlertCode, CommandCode};
use messages::{
    AlertEvent, Command, Detection, FrameHeader, MissionStatus, PersonBox, PixelFormat,
    SnapshotHeader, WIRE_VERSION,
};
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};
use testkit::mission::{Area, Camera, Mission, Stage as StageTable, Telemetry, Tls};
use testkit::{Signal, TempDir};
use transport::Link;

const PREFIX: &str = "bench";

struct Stage(Child);

impl Drop for Stage {
    fn drop(&mut self) {
        // SIGTERM first so the stage removes its iceoryx2 node, then make sure.
        let _ = testkit::signal(self.0.id(), Signal::SIGTERM);
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(3) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_owned)
        .unwrap_or_default()
}

/// Writes a mission over `area_m` (the default mission's thermal camera at 60 m) with a
/// telemetry section; returns its file and its grid's cells.
fn write_mission(
    dir: &Path,
    vehicle: &str,
    area_m: (f64, f64),
    telemetry: Telemetry,
) -> anyhow::Result<(PathBuf, usize)> {
    let repo = repo();
    let frames = repo.join("data-sample/sar_frames_val");
    let mut m = Mission::new(vehicle);
    m.area = Area::thermal(area_m.0, area_m.1);
    m.world.target_x_m = 10.0;
    m.world.target_y_m = 10.0;
    m.camera = Camera::sim(frames.join("person"), frames.join("none"));
    m.detector.model = repo.join("models/sar.onnx");
    m.planner.time_limit_s = 200_000.0;
    m.output_dir = dir.join("out");
    m.telemetry = Some(telemetry);
    m.set_stage(StageTable::new("telemetry", "telemetry-stage"));
    let path = dir.join(format!("{vehicle}.toml"));
    m.write(&path)?;
    let mission = mission::MissionFile::load(&path)?;
    let cells = mission.grid()?.len();
    Ok((path, cells))
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// One telemetry stage with a fake vehicle around it and a ground station connected.
struct Rig {
    _stage: Stage,
    link: Link,
    ground: GroundLink,
    vehicle: String,
    cells: usize,
    // Removed after the stage above has stopped.
    _dir: TempDir,
}

impl Rig {
    fn start(name: &str, area_m: (f64, f64), tls: Option<&Path>) -> anyhow::Result<Rig> {
        let vehicle = format!("{name}{}", std::process::id());
        let dir = TempDir::new(&format!("ground-bench-{vehicle}"));
        let port = testkit::free_port();
        let scheme = if tls.is_some() { "tls" } else { "tcp" };
        let telemetry = Telemetry {
            connect: Vec::new(),
            prefix: Some(PREFIX.into()),
            listen: vec![format!("{scheme}/127.0.0.1:{port}")],
            map_rate_hz: Some(20.0),
            tls: tls.map(|certs| Tls {
                root_ca: certs.join("ca.pem"),
                cert: certs.join("vehicle.pem"),
                key: certs.join("vehicle.key"),
            }),
        };
        let (mission, cells) = write_mission(dir.path(), &vehicle, area_m, telemetry)?;
        let bin = repo().join("target/release/telemetry-stage");
        if !bin.is_file() {
            bail!(
                "{} is missing: build the release binaries first",
                bin.display()
            );
        }
        let stage = Stage(
            Process::new(&bin)
                .arg("--mission")
                .arg(&mission)
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
                .context("starting telemetry-stage")?,
        );
        let link = Link::open(&vehicle, "planner")?;
        let ground = GroundLink::open(&GroundSettings {
            mode: "peer".into(),
            connect: vec![format!("{scheme}/127.0.0.1:{port}")],
            prefix: PREFIX.into(),
            tls: tls.map(|c| mission::TlsConfig {
                root_ca: c.join("ca.pem"),
                cert: c.join("ground.pem"),
                key: c.join("ground.key"),
            }),
            ..GroundSettings::default()
        })?;
        Ok(Rig {
            _stage: stage,
            link,
            ground,
            vehicle,
            cells,
            _dir: dir,
        })
    }
}

/// Detection → alert at the ground, `n` times.
fn alert_delays(rig: &Rig, n: usize) -> anyhow::Result<Vec<f64>> {
    let frames = rig.link.frame_outbox(640 * 512)?;
    let detections = rig.link.outbox::<Detection>()?;
    let alerts = rig.link.outbox::<AlertEvent>()?;
    let statuses = rig.link.outbox::<MissionStatus>()?;
    // Wait until the ground hears the vehicle at all.
    let t = Instant::now();
    loop {
        statuses.send(MissionStatus::default())?;
        let heard = rig
            .ground
            .events(Duration::from_millis(100))
            .into_iter()
            .any(|e| matches!(e, Ok(GroundEvent::Status(_))));
        if heard {
            break;
        }
        if t.elapsed() > Duration::from_secs(20) {
            bail!("the ground never heard the telemetry stage");
        }
    }
    let mut delays = Vec::with_capacity(n);
    for look in 1..=n as u64 {
        let cell = (look as u32) % rig.cells as u32;
        frames
            .send_with(640 * 512, |buf| {
                buf.fill(60);
                Ok::<_, std::convert::Infallible>(FrameHeader {
                    sequence: look,
                    waypoint_sequence: look,
                    cell,
                    timestamp_ns: unix_ns(),
                    ..FrameHeader::packed(640, 512, PixelFormat::Gray8)
                })
            })?
            .ok();
        let sent = unix_ns();
        let mut d = Detection {
            frame_sequence: look,
            waypoint_sequence: look,
            capture_timestamp_ns: sent,
            score: 0.9,
            threshold: 0.5,
            cell,
            positive: 1,
            tile_width: 256,
            tile_height: 256,
            tiles: 9,
            person_count: 1,
            ..Detection::default()
        };
        // One person, outlined in the photo and placed on the ground: the alert's seen point.
        d.persons[0] = PersonBox {
            east_m: 12.5,
            north_m: 20.0,
            centre_x_px: 320.0,
            centre_y_px: 256.0,
            width_px: 24.0,
            height_px: 48.0,
            score: 0.9,
            ..PersonBox::default()
        };
        d.set_model_id("bench");
        detections.send(d)?;
        let event = |state: AlertCode| AlertEvent {
            look,
            time_s: look as f64,
            version: WIRE_VERSION,
            state: state as u32,
            cell,
            reserved: 0,
        };
        alerts.send(event(AlertCode::Open))?;
        let t = Instant::now();
        let got = loop {
            let arrived = rig
                .ground
                .events(Duration::from_millis(200))
                .into_iter()
                .flatten()
                .any(|e| matches!(e, GroundEvent::Alert(a) if a.look == look && a.seen.is_some()));
            if arrived {
                break Some(unix_ns());
            }
            if t.elapsed() > Duration::from_secs(5) {
                break None;
            }
        };
        match got {
            Some(at) => delays.push((at.saturating_sub(sent)) as f64 / 1e6),
            None => bail!("alert of look {look} never reached the ground with its seen point"),
        }
        alerts.send(event(AlertCode::Rejected))?;
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(delays)
}

/// Ground joins: query → decode → map applied, `n` times, after the vehicle has sent a
/// snapshot of its whole map.
fn catch_up_times(rig: &Rig, n: usize) -> anyhow::Result<Vec<f64>> {
    let snapshots = rig.link.snapshot_outbox(rig.cells * 8)?;
    let commands = rig.link.inbox::<Command>()?;
    let payload: Vec<u8> = (0..rig.cells)
        .flat_map(|i| (1.0 / rig.cells as f64 * (1.0 + (i % 7) as f64 / 7.0)).to_le_bytes())
        .collect();
    let header = SnapshotHeader {
        cells: rig.cells as u32,
        version: WIRE_VERSION,
        ..SnapshotHeader::default()
    };
    // Answer the stage's sync request with the snapshot, as the planner does.
    let t = Instant::now();
    let mut ready = false;
    while !ready && t.elapsed() < Duration::from_secs(20) {
        commands.wait(Duration::from_millis(100))?;
        let syncs = commands
            .drain()?
            .iter()
            .any(|c| CommandCode::from_raw(c.kind) == Some(CommandCode::Sync));
        if syncs || t.elapsed() > Duration::from_secs(1) {
            snapshots.send(header, &payload)?;
        }
        ready = rig
            .ground
            .catch_up(&rig.vehicle, Duration::from_secs(5))
            .is_ok();
    }
    if !ready {
        bail!("no catch-up answer");
    }
    let mut times = Vec::with_capacity(n);
    for _ in 0..n {
        let mut fleet = Fleet::new("bench");
        let t = Instant::now();
        let c = rig.ground.catch_up(&rig.vehicle, Duration::from_secs(10))?;
        fleet.apply(&GroundEvent::CatchUp(c))?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        if fleet.vehicles[&rig.vehicle].map.len() != rig.cells {
            bail!("the catch-up map has the wrong size");
        }
    }
    Ok(times)
}

fn make_certs(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let ca_key = rcgen::KeyPair::generate()?;
    let mut ca = rcgen::CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(rcgen::DnType::CommonName, "bench CA");
    let ca_cert = ca.self_signed(&ca_key)?;
    let issuer = rcgen::Issuer::new(ca, ca_key);
    std::fs::write(dir.join("ca.pem"), ca_cert.pem())?;
    for (name, cn) in [("vehicle", "uav1"), ("ground", "ground-station")] {
        let key = rcgen::KeyPair::generate()?;
        let mut p = rcgen::CertificateParams::new(vec!["localhost".to_owned()])?;
        p.subject_alt_names
            .push(rcgen::SanType::IpAddress(std::net::IpAddr::from([
                127, 0, 0, 1,
            ])));
        p.distinguished_name.push(rcgen::DnType::CommonName, cn);
        let cert = p.signed_by(&key, &issuer)?;
        std::fs::write(dir.join(format!("{name}.pem")), cert.pem())?;
        std::fs::write(dir.join(format!("{name}.key")), key.serialize_pem())?;
    }
    Ok(())
}

/// The default mission, made absolute, flown under `launch` with or without telemetry;
/// returns the loop's (median, p99) per cell and the detector's median, ms.
fn fly_default(with_telemetry: bool, run: usize) -> anyhow::Result<(f64, f64, f64)> {
    let repo = repo();
    let text = std::fs::read_to_string(repo.join("missions/default.toml"))?;
    let vehicle = format!("bl{}{}{run}", std::process::id(), u8::from(with_telemetry));
    let dir = TempDir::new(&format!("ground-bench-{vehicle}"));
    let port = testkit::free_port();
    let mut text = text
        .replace("\"../", &format!("\"{}/", repo.display()))
        .replace("vehicle = \"uav1\"", &format!("vehicle = \"{vehicle}\""))
        .replace(
            &format!("dir = \"{}/out/mission\"", repo.display()),
            &format!("dir = \"{}\"", dir.join("out").display()),
        )
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{port}"));
    if !with_telemetry {
        let cut = |text: &str, from: &str, to: Option<&str>| -> anyhow::Result<String> {
            let a = text.find(from).context("section not found")?;
            let b = match to {
                Some(t) => a + text[a..].find(t).context("end not found")?,
                None => text.len(),
            };
            Ok(format!("{}{}", &text[..a], &text[b..]))
        };
        text = cut(&text, "[telemetry]", Some("[stages.camera]"))?;
        text = cut(&text, "[stages.telemetry]", None)?;
    }
    let mission = dir.join("mission.toml");
    std::fs::write(&mission, &text)?;
    // With telemetry, a ground station follows the whole flight: the real `ground` binary,
    // under SCHED_IDLE (`chrt --idle`), since on a real mission it runs on another machine,
    // not on the vehicle's cores.
    let events_log = dir.join("ground.jsonl");
    let ground = if with_telemetry {
        Some(Stage(
            Process::new("chrt")
                .args(["--idle", "0"])
                .arg(repo.join("target/release/ground"))
                .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--json"])
                .stdout(std::fs::File::create(&events_log)?)
                .stderr(Stdio::null())
                .spawn()
                .context("starting the ground station")?,
        ))
    } else {
        None
    };
    let status = Process::new(repo.join("target/release/launch"))
        .arg(&mission)
        .arg("--no-progress")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()?;
    drop(ground);
    let events = with_telemetry
        .then(|| std::fs::read_to_string(&events_log).map(|t| t.lines().count()))
        .transpose()?;
    if status.code() != Some(0) {
        bail!("the default mission did not find the target ({status})");
    }
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/result.json"))?)?;
    let t = &result["timing"];
    if let Some(n) = events {
        eprintln!("  (the ground station received {n} events)");
    }
    Ok((
        t["loop_median_ms"].as_f64().unwrap_or(f64::NAN),
        t["loop_p99_ms"].as_f64().unwrap_or(f64::NAN),
        t["detector_median_ms"].as_f64().unwrap_or(f64::NAN),
    ))
}

fn main() -> anyhow::Result<()> {
    let loops: usize = std::env::args()
        .skip_while(|a| a != "--loops")
        .nth(1)
        .map(|v| v.parse())
        .transpose()
        .context("--loops takes a number")?
        .unwrap_or(2);
    let n = 200;
    println!("# ground link over loopback ({n} alerts each)");
    for tls in [false, true] {
        let certs = TempDir::new("ground-bench-certs");
        if tls {
            make_certs(certs.path())?;
        }
        let rig = Rig::start(
            if tls { "bt" } else { "bp" },
            (2000.0, 2000.0),
            tls.then_some(certs.path()),
        )?;
        let mut d = alert_delays(&rig, n)?;
        println!(
            "detection → alert at the ground, {}: median {:.2} ms, p99 {:.2} ms",
            if tls { "TLS (mutual)" } else { "plain TCP" },
            quantile(&mut d, 0.5),
            quantile(&mut d, 0.99)
        );
        drop(rig);
    }
    // The default mission's 2 km × 2 km, and an area of about a million cells.
    for area in [(2000.0, 2000.0), (31_680.0, 25_330.0)] {
        let rig = Rig::start("bc", area, None)?;
        let mut t = catch_up_times(&rig, 10)?;
        println!(
            "catch-up of a ground joining mid-mission, {} cells: median {:.1} ms, worst {:.1} ms",
            rig.cells,
            quantile(&mut t, 0.5),
            quantile(&mut t, 1.0)
        );
    }
    println!("# the default mission's loop per cell, {loops} runs each, alternating");
    for run in 0..loops {
        for with in [false, true] {
            let (median, p99, detector) = fly_default(with, run)?;
            println!(
                "{} telemetry: loop median {median:.2} ms, p99 {p99:.2} ms (detector {detector:.2} ms)",
                if with { "with   " } else { "without" }
            );
        }
    }
    Ok(())
}
