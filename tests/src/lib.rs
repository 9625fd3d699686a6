//! Harness of the process-level tests: writes a small mission for a test with its own vehicle
//! id and output folder, flies the same mission in one process without IPC (the reference),
//! runs `launch` on it, finds and kills stage processes, and checks that nothing is left
//! behind. Every wait is bounded in time.

pub mod fleet;
pub mod ground_team;

use messages::FrameRef;
use mission::MissionFile;
use mission::result::{MissionEnd, MissionResult};
use planner::ground_check::{Answer, GroundCheck, SimulatedTeam};
use planner::journal::Journal;
use planner::node::waypoint;
use planner::online::{LookRecord, OnlineMission};
use planner::setup::vehicle_setup;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};
use testkit::Signal;
use testkit::mission::{Area, Camera, Detector, Gaussian, Mission, Prior, Stage, World};

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_owned()
}

/// The folder of the workspace's binaries built with the tests' profile.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_owned()
}

/// A stage binary, checked to exist.
pub fn binary(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} is missing: build the stages first (`cargo build --workspace --bins`, as scripts/test.sh does)",
        p.display()
    );
    p
}

static SERIAL: Mutex<()> = Mutex::new(());

/// Process tests run one at a time, so that /dev/shm can be compared before and after.
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

pub use testkit::shm_entries;

/// A test's mission: its file, its folder and its parsed contents.
pub struct TestMission {
    /// The mission file.
    pub path: PathBuf,
    /// The test's folder (mission file, journal, result).
    pub dir: PathBuf,
    /// The parsed mission.
    pub file: MissionFile,
}

/// The shipped thermal model with its card's operating threshold set to 0.5 (the card's own rates
/// there), in `dir/model/`: at the shipped threshold (0.9) a 100-cell test mission sees hardly
/// a false alarm, and the tests need alerts, ground checks and their faults. Returns the model
/// path (a symbolic link to `models/sar.onnx`, the card beside it).
pub fn test_model(dir: &Path) -> PathBuf {
    let shipped = repo().join("models/sar.onnx");
    let folder = dir.join("model");
    std::fs::create_dir_all(&folder).expect("test model folder");
    let model = folder.join("sar.onnx");
    std::os::unix::fs::symlink(&shipped, &model).expect("linking the shipped model");
    let text = std::fs::read_to_string(shipped.with_extension("json")).expect("the shipped card");
    let mut card: serde_json::Value = serde_json::from_str(&text).expect("card JSON");
    let half = card["roc"]
        .as_array()
        .and_then(|roc| {
            roc.iter()
                .find(|p| p["threshold"] == serde_json::json!(0.5))
        })
        .cloned()
        .expect("the card's ROC has the 0.5 point");
    card["planner"]["threshold"] = serde_json::json!(0.5);
    card["planner"]["e_d"] = half["e_d"].clone();
    card["planner"]["e_f"] = half["e_f"].clone();
    std::fs::write(folder.join("sar.json"), card.to_string()).expect("writing the test card");
    model
}

/// Writes a mission on a 10×10-cell area for test `name` with its own vehicle id; `seed`
/// moves the target and the frame choice.
pub fn write_mission(name: &str, seed: u64) -> TestMission {
    write_mission_with(name, seed, |_| {})
}

/// [`write_mission`] with `edit` applied to the mission before it is written (e.g.
/// [`ground_team::remote_ground`]).
pub fn write_mission_with(name: &str, seed: u64, edit: impl FnOnce(&mut Mission)) -> TestMission {
    let vehicle = format!("t{}{name}{seed}", std::process::id());
    let dir = std::env::temp_dir().join(format!("vehicle-test-{vehicle}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("test folder");
    let h = mission::mix64(seed ^ 0xA5A5);
    let frames = repo().join("data-sample/sar_frames_val");
    let mut m = Mission::new(&vehicle);
    m.area = Area::thermal(300.0, 250.0);
    m.prior = Prior::GaussianMixture {
        uniform_weight: Some(0.3),
        components: vec![Gaussian {
            x_m: 150.0,
            y_m: 125.0,
            sigma_x_m: 70.0,
            sigma_y_m: 60.0,
            weight: 1.0,
        }],
    };
    m.world = World {
        target_x_m: 20.0 + (h % 260) as f64,
        target_y_m: 20.0 + ((h >> 20) % 210) as f64,
        seed: Some(seed),
    };
    m.camera = Camera::sim(frames.join("person"), frames.join("none"));
    m.detector = Detector {
        model: test_model(&dir),
        threads: Some(1),
    };
    m.planner.time_limit_s = 200_000.0;
    m.planner.rerequest_ms = Some(400);
    m.output_dir = dir.join("out");
    m.stages = Stage::vehicle(Some(&bin_dir()), Some(20));
    edit(&mut m);
    let path = dir.join("mission.toml");
    m.write(&path).expect("write mission");
    let file = MissionFile::load(&path).expect("test mission is valid");
    TestMission { path, dir, file }
}

/// What the in-process reference flight gives.
pub struct Reference {
    /// Cells photographed, in order.
    pub visited: Vec<usize>,
    /// Final probability map.
    pub final_map: Vec<f64>,
    /// Whether the target was found.
    pub found: bool,
    /// Mission clock at the end, seconds.
    pub time_s: f64,
    /// Looks applied.
    pub looks: u64,
}

/// Flies `mission` in this process: the same simulated world and frames (the camera library),
/// the same detector library, the same online mission and check policy, without IPC. Bounded
/// by `max_looks`.
pub fn fly_in_process(mission: &MissionFile, max_looks: u64) -> Reference {
    let setup = vehicle_setup(mission).expect("set-up");
    let mut team = SimulatedTeam {
        target: setup.target,
    };
    let mut m = OnlineMission::new(setup.spec).expect("mission");
    let mut cam = camera::Camera::from_mission(mission).expect("camera");
    let mut det = detector::model::FrameModel::load(
        &mission.detector.model,
        mission.detector.threads,
        mission.detector.tile_overlap,
        mission.camera.width,
        mission.camera.height,
    )
    .expect("detector");
    let mut buf = vec![0u8; cam.frame_bytes()];
    while m.end().is_none() && m.looks() < max_looks {
        if let Some(look) = m.awaiting_verdict() {
            let Answer::Verdict(v) = team.answer(&look) else {
                unreachable!("the simulated team answers at once")
            };
            m.verdict(look.sequence, v).expect("verdict");
            continue;
        }
        let look = m.pending().expect("a look");
        let wp = waypoint(&m, &look, mission.area.altitude_m);
        let header = cam.capture(&wp, &mut buf).expect("capture");
        let frame = FrameRef::new(header, &buf).expect("frame");
        let answer = det.judge(&frame).expect("judge");
        let reading = planner::evidence::Reading {
            positive: answer.positive,
            score: Some(f64::from(answer.score)),
        };
        m.observe_reading(look.sequence, look.cell, reading)
            .expect("observe");
    }
    Reference {
        visited: m.path().to_vec(),
        final_map: m.belief().probabilities(),
        found: m.end() == Some(MissionEnd::Found),
        time_s: m.clock().time_s,
        looks: m.looks(),
    }
}

/// A running `launch`.
pub struct Launched {
    /// The launch process.
    pub child: Child,
    started: Instant,
}

/// Starts `launch` on `mission` (no progress bar), its output to a log file in the test folder.
pub fn launch(mission: &TestMission) -> Launched {
    launch_with_env(mission, &[])
}

/// [`launch`] with environment variables `env` set for launch and its stages.
pub fn launch_with_env(mission: &TestMission, env: &[(&str, &Path)]) -> Launched {
    let log = std::fs::File::create(mission.dir.join("launch.log")).expect("log file");
    let child = Command::new(binary("launch"))
        .envs(env.iter().copied())
        .arg(&mission.path)
        .arg("--no-progress")
        .stdin(Stdio::null())
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .spawn()
        .expect("start launch");
    Launched {
        child,
        started: Instant::now(),
    }
}

impl Launched {
    /// Waits for launch to exit, at most `limit`; kills it (and fails) past that.
    pub fn wait(mut self, limit: Duration, mission: &TestMission) -> i32 {
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                return status.code().unwrap_or(-1);
            }
            if self.started.elapsed() > limit {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!("launch ran past {limit:?}; log:\n{}", log(mission));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Launched {
    /// A test that fails before [`Launched::wait`] still stops its mission: SIGTERM (launch
    /// stops every stage), then SIGKILL after 10 s (the stages die with launch).
    fn drop(&mut self) {
        let running = |child: &mut Child| matches!(child.try_wait(), Ok(None));
        if !running(&mut self.child) {
            return;
        }
        // Our own child, not yet reaped, so its pid is still ours.
        let _ = testkit::signal(self.child.id(), Signal::SIGTERM);
        let t = Instant::now();
        while running(&mut self.child) {
            if t.elapsed() > Duration::from_secs(10) {
                let _ = self.child.kill();
                let _ = self.child.wait();
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// The launch log of a test mission.
pub fn log(mission: &TestMission) -> String {
    std::fs::read_to_string(mission.dir.join("launch.log")).unwrap_or_default()
}

/// Pids of live processes whose command line holds `needle` (and, when given, whose
/// program name is `program`).
pub fn pids_with(needle: &str, program: Option<&str>) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if !args.iter().any(|a| a.contains(needle)) {
            continue;
        }
        if let Some(p) = program {
            if !args.first().is_some_and(|a| a.ends_with(p)) {
                continue;
            }
        }
        // A zombie has no command line; skip exited ones explicitly.
        let zombie = std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|s| s.contains(") Z "))
            .unwrap_or(true);
        if !zombie {
            out.push(pid);
        }
    }
    out
}

/// Sends SIGKILL to `pid` (a process that is gone already is no error).
pub fn sigkill(pid: u32) {
    let _ = testkit::signal(pid, Signal::SIGKILL);
}

/// Looks applied so far according to the mission's journal (0 before it exists).
pub fn journal_looks(mission: &TestMission) -> usize {
    std::fs::read_to_string(mission.file.output.journal())
        .map(|t| t.lines().filter(|l| l.contains("\"look\"")).count())
        .unwrap_or(0)
}

/// The mission's journal records, read as the planner reads them.
pub fn journal_records(mission: &TestMission) -> Vec<LookRecord> {
    let setup = vehicle_setup(&mission.file).expect("set-up");
    let (_, recovered) =
        Journal::open(&mission.file.output.journal(), &setup.fingerprint).expect("journal");
    recovered.records
}

/// The mission's result.
pub fn result(mission: &TestMission) -> MissionResult {
    MissionResult::load(&mission.file.output.result())
        .unwrap_or_else(|e| panic!("no result ({e}); log:\n{}", log(mission)))
}

/// Waits until `cond` holds, at most `limit`; returns whether it held.
pub fn wait_for(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let t = Instant::now();
    while t.elapsed() < limit {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    cond()
}

/// Asserts that no process of this mission is alive and no iceoryx2 node of its vehicle is
/// alive or dead-but-uncleaned.
pub fn assert_nothing_left(mission: &TestMission) {
    let gone = wait_for(Duration::from_secs(5), || {
        pids_with(&mission.path.display().to_string(), None).is_empty()
    });
    assert!(
        gone,
        "stage processes survive: {:?}",
        pids_with(&mission.path.display().to_string(), None)
    );
    let nodes = transport::live_nodes(&mission.file.vehicle).expect("node list");
    assert!(nodes.is_empty(), "live iceoryx2 nodes left: {nodes:?}");
    let left = transport::repair::leftovers(&mission.file.vehicle).expect("iceoryx2's files");
    assert!(
        left.is_empty(),
        "iceoryx2 keeps services or nodes of vehicle {}: {left:?}",
        mission.file.vehicle
    );
}

/// Half-made services of vehicle `vehicle` in iceoryx2's files now (what a kill at the wrong
/// instant leaves before launch's repair removes it).
pub fn half_made_services(vehicle: &str) -> usize {
    transport::repair::leftovers(vehicle)
        .map(|l| l.services.iter().filter(|(_, s)| s.is_half_made()).count())
        .unwrap_or(0)
}

/// Leaves vehicle `vehicle`'s services that `open` opens half-made, exactly as a process killed
/// between two of iceoryx2's steps leaves them: each service is created, its static config file
/// kept, the service removed with its last user, and the file written back, read-only
/// (`finished`: a kill while the service was being removed) or read-write (a kill while it was
/// being created). Only services that did not exist before are laid. Returns those laid.
pub fn lay_half_made_services(
    vehicle: &str,
    finished: bool,
    open: impl FnOnce(&transport::Link) -> Box<dyn std::any::Any>,
) -> Vec<String> {
    use std::os::unix::fs::PermissionsExt;
    let services: Vec<_> = transport::repair::vehicle_services(vehicle)
        .into_iter()
        .filter(|s| {
            transport::repair::inspect(s).expect("inspect")
                == transport::repair::ServiceState::Absent
        })
        .collect();
    let kept: Vec<(PathBuf, Vec<u8>, String)> = {
        let link = transport::Link::open(vehicle, "maker").expect("node");
        let _ports = open(&link);
        services
            .iter()
            .filter_map(|s| {
                let path = transport::repair::static_config_path(s).expect("path");
                std::fs::read(&path).ok().map(|b| (path, b, s.name.clone()))
            })
            .collect()
    };
    let mode = if finished { 0o444 } else { 0o600 };
    for (path, bytes, _) in &kept {
        std::fs::write(path, bytes).expect("writing the static config back");
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).expect("mode");
    }
    kept.into_iter().map(|(_, _, name)| name).collect()
}

/// A mission flown under launch while one stage was SIGKILLed again and again as it started.
pub struct StartupKills {
    /// The mission.
    pub mission: TestMission,
    /// launch's exit code.
    pub exit_code: i32,
    /// Kills made.
    pub kills: usize,
    /// Kills after which a half-made service of the vehicle was seen (the window was hit).
    pub left_half_made: usize,
}

/// Flies `mission` under launch and SIGKILLs each new process of the stage running `program`
/// `kills` times, each `delay(k)` after it was first seen, counting the kills that left a
/// half-made service behind; then lets the mission finish. Bounded: 20 s for each new process,
/// 240 s in all.
pub fn kill_while_starting(
    mission: TestMission,
    program: &str,
    kills: usize,
    delay: impl Fn(usize) -> Duration,
) -> StartupKills {
    let running = launch(&mission);
    let needle = mission.path.display().to_string();
    let result_path = mission.file.output.result();
    let until = Instant::now() + Duration::from_secs(240);
    let (mut last, mut made, mut left_half_made) = (None, 0, 0);
    while made < kills && Instant::now() < until && !result_path.exists() {
        let seen = Instant::now() + Duration::from_secs(20);
        let pid = loop {
            let new = pids_with(&needle, Some(program))
                .into_iter()
                .find(|&p| Some(p) != last);
            if new.is_some() || Instant::now() > seen {
                break new;
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        let Some(pid) = pid else { break };
        std::thread::sleep(delay(made));
        sigkill(pid);
        last = Some(pid);
        made += 1;
        if half_made_services(&mission.file.vehicle) > 0 {
            left_half_made += 1;
        }
    }
    let exit_code = running.wait(Duration::from_secs(240), &mission);
    StartupKills {
        mission,
        exit_code,
        kills: made,
        left_half_made,
    }
}

/// A number of tries from environment variable `name` (the repeat script asks for more),
/// `default` when unset.
pub fn tries_from_env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Checks the journal: every look from 1 to the last applied exactly once, in order.
pub fn assert_journal_exactly_once(mission: &TestMission) {
    let records = journal_records(mission);
    let looks: Vec<u64> = records
        .iter()
        .filter_map(|r| match r {
            LookRecord::Look { sequence, .. } => Some(*sequence),
            _ => None,
        })
        .collect();
    let expected: Vec<u64> = (1..=looks.len() as u64).collect();
    assert_eq!(
        looks, expected,
        "looks lost or applied twice in the journal"
    );
}

/// A mission flown under launch while one stage was SIGKILLed at chosen points.
pub struct KilledFlight {
    /// The mission.
    pub mission: TestMission,
    /// launch's exit code.
    pub exit_code: i32,
    /// Looks applied when each kill struck.
    pub killed_at: Vec<usize>,
    /// From each SIGKILL to the next look applied (the mission moving again).
    pub restart_latencies: Vec<Duration>,
}

/// Flies `mission` under launch and SIGKILLs the stage running `program` once the journal
/// reaches each look count of `strike_at` (in order), waiting each time until the mission
/// moves again. Bounded: at most 60 s per strike and 180 s in all.
pub fn fly_with_kills(mission: TestMission, program: &str, strike_at: &[usize]) -> KilledFlight {
    let running = launch(&mission);
    let needle = mission.path.display().to_string();
    let result_path = mission.file.output.result();
    let mut killed_at = Vec::new();
    let mut restart_latencies = Vec::new();
    for &at in strike_at {
        let reached = wait_for(Duration::from_secs(60), || {
            journal_looks(&mission) >= at || result_path.exists()
        });
        if !reached || result_path.exists() {
            break;
        }
        let Some(&pid) = pids_with(&needle, Some(program)).first() else {
            continue;
        };
        let looks = journal_looks(&mission);
        sigkill(pid);
        let struck = Instant::now();
        killed_at.push(looks);
        if wait_for(Duration::from_secs(30), || {
            journal_looks(&mission) > looks || result_path.exists()
        }) && !result_path.exists()
        {
            restart_latencies.push(struck.elapsed());
        }
    }
    let exit_code = running.wait(Duration::from_secs(180), &mission);
    KilledFlight {
        mission,
        exit_code,
        killed_at,
        restart_latencies,
    }
}

/// Look counts at which to strike `kills` times, spread over a mission of `looks` looks and
/// varied by `seed`.
pub fn strike_points(seed: u64, looks: u64, kills: usize) -> Vec<usize> {
    let span = (looks as usize).max(2);
    (0..kills)
        .map(|k| {
            let h = mission::mix64(seed.wrapping_mul(31) ^ k as u64) as usize;
            1 + k * span / kills + h % (span / kills).max(1)
        })
        .collect()
}

/// A test mission whose flight lasts at least `looks` looks (tries seeds from 100 on), for
/// tests that must interrupt a mission under way.
pub fn long_mission(name: &str, looks: u64) -> TestMission {
    long_mission_with(name, looks, |_| {})
}

/// [`long_mission`] with `edit` applied to the mission before it is written.
pub fn long_mission_with(name: &str, looks: u64, edit: impl Fn(&mut Mission)) -> TestMission {
    for seed in 100..140 {
        let m = write_mission_with(name, seed, &edit);
        if fly_in_process(&m.file, looks).looks >= looks {
            return m;
        }
    }
    panic!("no seed in 100..140 gives a mission of {looks} looks");
}
