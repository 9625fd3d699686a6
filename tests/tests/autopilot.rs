//! The vehicle's real links: the autopilot stage against a real MAVLink peer (MAVSDK's server
//! plug-ins in `tests/harness/mavlink_vehicle.py`, from the PyPI `mavsdk` wheel that
//! `scripts/setup.sh` installs), and the camera's GStreamer source through the detector.
//!
//! Without `mavsdk` the autopilot tests fail and say so; they never pass without a peer.

use messages::{AutopilotState, WIRE_VERSION, Waypoint};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use testkit::Signal;
use testkit::mission::{Autopilot, Camera, Mission, Stage};
use vehicle_tests::*;

/// The harness flies this many times faster than real time.
const TIME_SCALE: f64 = 50.0;
/// launch's exit code for a mission it refuses.
const REFUSED: i32 = 2;

/// The test autopilot: one `mavlink_vehicle.py` process, sending to the stage's UDP port.
struct Harness {
    child: Option<Child>,
    args: Vec<String>,
    log: PathBuf,
    out: PathBuf,
}

impl Harness {
    /// Starts the harness for mission `m`, hovering over the mission's start cell (where the
    /// planner begins), and waits for its `ready`.
    fn start(m: &TestMission, port: u16) -> Harness {
        let available = Command::new("python3")
            .args(["-c", "import mavsdk"])
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            available,
            "the autopilot tests need MAVSDK's Python wheel (mavsdk 4.1.0): run `bash scripts/setup.sh`"
        );
        let grid = m.file.grid().expect("grid");
        let (x, y) = grid.centre(mission::grid::start_cell(&grid));
        let (lat, lon) = grid.to_geo(x, y).expect("the test area has an origin");
        let args = vec![
            repo()
                .join("tests/harness/mavlink_vehicle.py")
                .display()
                .to_string(),
            "--connect".into(),
            format!("udpout://127.0.0.1:{port}"),
            "--home".into(),
            format!("{lat},{lon},100"),
            "--altitude".into(),
            m.file.area.altitude_m.to_string(),
            "--speed".into(),
            m.file.planner.speed_mps.to_string(),
            "--time-scale".into(),
            TIME_SCALE.to_string(),
            "--log".into(),
            m.dir.join("harness.jsonl").display().to_string(),
            "--state".into(),
            m.dir.join("harness-state.json").display().to_string(),
        ];
        let mut h = Harness {
            child: None,
            args,
            log: m.dir.join("harness.jsonl"),
            out: m.dir.join("harness.out"),
        };
        h.run();
        h
    }

    fn run(&mut self) {
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.out)
            .expect("harness output file");
        let child = Command::new("python3")
            .args(&self.args)
            .stdin(Stdio::null())
            .stdout(out.try_clone().expect("output"))
            .stderr(out)
            .spawn()
            .expect("start the harness");
        self.child = Some(child);
        let ready = wait_for(Duration::from_secs(20), || {
            std::fs::read_to_string(&self.out)
                .is_ok_and(|t| t.lines().filter(|l| l.trim() == "ready").count() >= self.starts())
        });
        assert!(ready, "the harness did not start: {}", self.output());
    }

    /// How many times the harness was started.
    fn starts(&self) -> usize {
        self.events()
            .iter()
            .filter(|e| e["event"] == "start")
            .count()
            .max(1)
    }

    /// Stops the harness process at once (the link is lost; the vehicle's state file stays).
    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    fn output(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }

    /// The harness' event log.
    fn events(&self) -> Vec<serde_json::Value> {
        std::fs::read_to_string(&self.log)
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    fn count(&self, event: &str) -> usize {
        self.events().iter().filter(|e| e["event"] == event).count()
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        if let Some(c) = &mut self.child {
            let _ = testkit::signal(c.id(), Signal::SIGTERM);
            if !wait_for(Duration::from_secs(3), || {
                matches!(c.try_wait(), Ok(Some(_)))
            }) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }
}

/// The test mission flown by an autopilot on UDP `port`, with a link timeout of 2.5 s (the
/// harness, like PX4, beats once a second).
fn with_autopilot(port: u16) -> impl Fn(&mut Mission) {
    move |m: &mut Mission| {
        m.autopilot = Some(Autopilot {
            link_timeout_ms: Some(2500),
            ack_timeout_ms: Some(500),
            ..Autopilot::at(&format!("udpin:127.0.0.1:{port}"))
        });
        m.camera.time_scale = Some(TIME_SCALE);
        m.set_stage(Stage {
            backoff_ms: Some(20),
            ..Stage::new("autopilot", bin_dir().join("autopilot-stage"))
        });
    }
}

/// The waypoint item of every upload the harness received, as (latitude, longitude).
fn uploaded_waypoints(h: &Harness) -> Vec<(f64, f64)> {
    h.events()
        .iter()
        .filter(|e| e["event"] == "upload")
        .filter_map(|e| {
            let items = e["items"].as_array()?;
            let w = items.iter().find(|i| i["command"] == 16)?;
            Some((w["lat"].as_f64()?, w["lon"].as_f64()?))
        })
        .collect()
}

/// The mission's cells in WGS84, as the harness logs positions (1e-7 degrees).
fn cell_positions(m: &TestMission, cells: &[usize]) -> Vec<(f64, f64)> {
    let grid = m.file.grid().expect("grid");
    let round = |v: f64| (v * 1e7).round() / 1e7;
    cells
        .iter()
        .map(|&c| {
            let (x, y) = grid.centre(c);
            let (lat, lon) = grid.to_geo(x, y).expect("origin");
            (round(lat), round(lon))
        })
        .collect()
}

fn distinct_in_order(v: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for p in v {
        if out.last() != Some(p) {
            out.push(*p);
        }
    }
    out
}

#[test]
fn a_mission_flown_by_the_autopilot_takes_the_simulated_cameras_course() {
    let _serial = serial();
    let port = testkit::free_port();
    let m = write_mission_with("mav", 11, |m| {
        with_autopilot(port)(m);
        if let Some(a) = &mut m.autopilot {
            a.on_end = Some("return-home".into());
        }
    });
    let reference = fly_in_process(&m.file, 2_000);
    let harness = Harness::start(&m, port);
    let code = launch(&m).wait(Duration::from_secs(240), &m);
    let l = log(&m);
    assert_eq!(code, if reference.found { 0 } else { 1 }, "{l}");
    let r = result(&m);
    assert_eq!(r.visited, reference.visited, "{l}");
    assert_journal_exactly_once(&m);
    // Every look was uploaded to the autopilot at its cell's centre and reached there.
    let flown = distinct_in_order(&uploaded_waypoints(&harness));
    assert_eq!(flown, cell_positions(&m, &reference.visited), "{l}");
    let reached = harness
        .events()
        .iter()
        .filter(|e| e["event"] == "reached" && e["command"] == 16)
        .count();
    assert!(reached >= reference.visited.len(), "{reached} reached; {l}");
    assert_eq!(
        harness.count("refused"),
        0,
        "the stage asked to arm, take off or land"
    );
    // The camera took every frame's pose from the autopilot's stream.
    // (A look the planner re-requested is photographed twice.)
    let frames = l
        .split("capture → autopilot pose match over ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse::<usize>().ok());
    assert!(
        frames >= Some(reference.visited.len()),
        "{frames:?} frames; {l}"
    );
    drop(harness);
    assert_nothing_left(&m);
}

#[test]
fn the_vehicle_holds_while_the_link_is_lost_and_the_search_resumes_without_a_lost_or_doubled_look()
{
    let _serial = serial();
    let port = testkit::free_port();
    let m = long_mission_with("mavlost", 30, with_autopilot(port));
    let reference = fly_in_process(&m.file, 2_000);
    let mut harness = Harness::start(&m, port);
    let running = launch(&m);
    assert!(
        wait_for(Duration::from_secs(60), || journal_looks(&m) >= 10),
        "the mission did not get going: {}",
        log(&m)
    );
    harness.kill();
    // Past the link timeout, the search stands still: no look is applied without the vehicle.
    assert!(
        wait_for(Duration::from_secs(10), || log(&m)
            .contains("autopilot link lost")),
        "{}",
        log(&m)
    );
    let stalled = journal_looks(&m);
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        journal_looks(&m) <= stalled + 1,
        "looks went on without the autopilot"
    );
    harness.run();
    let code = running.wait(Duration::from_secs(240), &m);
    let l = log(&m);
    assert_eq!(code, if reference.found { 0 } else { 1 }, "{l}");
    assert_eq!(result(&m).visited, reference.visited, "{l}");
    assert_journal_exactly_once(&m);
    // The restarted vehicle was told to hold before its leg was uploaded again.
    let events = harness.events();
    let restart = events
        .iter()
        .rposition(|e| e["event"] == "start")
        .expect("two starts");
    let after: Vec<&str> = events[restart..]
        .iter()
        .filter_map(|e| match e["event"].as_str() {
            Some("mode") => e["mode"].as_str(),
            Some("upload") => Some("upload"),
            _ => None,
        })
        .collect();
    assert_eq!(after.first(), Some(&"hold"), "{after:?}");
    assert!(after.contains(&"upload"), "{after:?}");
    assert!(l.contains("autopilot link up"), "{l}");
    drop(harness);
    assert_nothing_left(&m);
}

#[test]
fn the_autopilot_stage_killed_mid_mission_is_restarted_and_the_mission_ends_the_same() {
    let _serial = serial();
    let port = testkit::free_port();
    let m = long_mission_with("mavkill", 30, with_autopilot(port));
    let reference = fly_in_process(&m.file, 2_000);
    let harness = Harness::start(&m, port);
    let flight = fly_with_kills(m, "autopilot-stage", &[8, 20]);
    let m = &flight.mission;
    let l = log(m);
    assert_eq!(flight.killed_at.len(), 2, "{l}");
    assert_eq!(flight.exit_code, if reference.found { 0 } else { 1 }, "{l}");
    assert_eq!(result(m).visited, reference.visited, "{l}");
    assert_journal_exactly_once(m);
    assert!(l.matches("started autopilot").count() >= 3, "{l}");
    drop(harness);
    assert_nothing_left(m);
}

/// The autopilot stage run alone by a test; stopped when dropped (SIGTERM, then SIGKILL after
/// 5 s), also when the test fails before it stops it.
struct AloneStage(Child);

impl Drop for AloneStage {
    fn drop(&mut self) {
        let c = &mut self.0;
        let _ = testkit::signal(c.id(), Signal::SIGTERM);
        if !wait_for(Duration::from_secs(5), || {
            matches!(c.try_wait(), Ok(Some(_)))
        }) {
            let _ = c.kill();
        }
        let _ = c.wait();
    }
}

/// Runs the autopilot stage alone for mission `m`, its log in the test folder.
fn autopilot_stage(m: &TestMission) -> AloneStage {
    let out = std::fs::File::create(m.dir.join("autopilot.log")).expect("log");
    let child = Command::new(bin_dir().join("autopilot-stage"))
        .arg("--mission")
        .arg(&m.path)
        .stdin(Stdio::null())
        .stdout(out.try_clone().expect("log"))
        .stderr(out)
        .spawn()
        .expect("start the autopilot stage");
    AloneStage(child)
}

#[test]
fn a_waypoint_outside_the_area_is_refused_and_one_inside_is_uploaded_acknowledged_and_reached() {
    let _serial = serial();
    let port = testkit::free_port();
    let m = write_mission_with("mavfence", 3, with_autopilot(port));
    let harness = Harness::start(&m, port);
    let stage = autopilot_stage(&m);
    let last = follow_two_waypoints(&m, &harness);
    assert!(
        last.link_up() && (last.x_m - 100.0).abs() < 2.0 * 2.0,
        "{last:?}"
    );
    drop(stage);
    let l = std::fs::read_to_string(m.dir.join("autopilot.log")).unwrap_or_default();
    assert!(l.contains("lies outside the search area"), "{l}");
    drop(harness);
    assert_nothing_left(&m);
}

/// Sends the autopilot stage of `m` a waypoint outside the area, then one inside, each until
/// the stage's state answers it (refused, then reached); returns the last state.
fn follow_two_waypoints(m: &TestMission, harness: &Harness) -> AutopilotState {
    let link = transport::Link::open(&m.file.vehicle, "test").expect("node");
    let waypoints = link.outbox::<Waypoint>().expect("waypoints");
    let states = link.inbox_unwoken::<AutopilotState>().expect("states");
    let mut last = AutopilotState::default();
    let mut follow = |until: &dyn Fn(&AutopilotState) -> bool, resend: &Waypoint| {
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(20) {
            for s in states.drain().expect("states") {
                last = s;
            }
            if until(&last) {
                return true;
            }
            waypoints.send(*resend).expect("send");
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    };
    let leg = |sequence: u64, x_m: f64| Waypoint {
        sequence,
        x_m,
        y_m: 60.0,
        from_x_m: 20.0,
        from_y_m: 20.0,
        altitude_m: m.file.area.altitude_m,
        speed_mps: 20.0,
        hover_s: 1.0,
        version: WIRE_VERSION,
        cell: 1,
        ..Waypoint::default()
    };
    let outside = leg(1, m.file.area.width_m + 200.0);
    assert!(
        follow(&|s| s.refused_sequence == 1, &outside),
        "the outside waypoint was not refused: {}",
        std::fs::read_to_string(m.dir.join("autopilot.log")).unwrap_or_default()
    );
    assert_eq!(
        harness.count("upload"),
        0,
        "a waypoint outside the area reached the autopilot"
    );
    let inside = leg(2, 100.0);
    assert!(
        follow(&|s| s.reached_sequence == 2, &inside),
        "the inside waypoint was not reached: {}",
        std::fs::read_to_string(m.dir.join("autopilot.log")).unwrap_or_default()
    );
    assert_eq!(harness.count("upload"), 1);
    last
}

#[test]
fn the_vehicle_holds_when_the_planner_goes_quiet_mid_leg() {
    let _serial = serial();
    let port = testkit::free_port();
    let m = write_mission_with("mavquiet", 4, |m| {
        with_autopilot(port)(m);
        if let Some(a) = &mut m.autopilot {
            a.planner_timeout_ms = Some(1500);
        }
    });
    let harness = Harness::start(&m, port);
    let stage = autopilot_stage(&m);
    let link = transport::Link::open(&m.file.vehicle, "test").expect("node");
    let waypoints = link.outbox::<Waypoint>().expect("waypoints");
    // 250 m at 1 m/s: 250 s of the harness' clock, 5 s of real time. No planner node runs, and
    // the waypoint is sent once: the planner is quiet from the start.
    let slow = Waypoint {
        sequence: 1,
        x_m: 260.0,
        y_m: 100.0,
        from_x_m: 10.0,
        from_y_m: 100.0,
        altitude_m: m.file.area.altitude_m,
        speed_mps: 1.0,
        hover_s: 0.0,
        version: WIRE_VERSION,
        cell: 5,
        ..Waypoint::default()
    };
    let uploaded = wait_for(Duration::from_secs(10), || {
        if harness.count("upload") == 0 {
            let _ = waypoints.send(slow);
        }
        harness.count("upload") > 0
    });
    assert!(uploaded, "the leg was never uploaded");
    let held = wait_for(Duration::from_secs(4), || {
        harness
            .events()
            .iter()
            .any(|e| e["event"] == "mode" && e["mode"] == "hold")
    });
    let l = std::fs::read_to_string(m.dir.join("autopilot.log")).unwrap_or_default();
    assert!(held, "the vehicle did not hold: {l}");
    assert_eq!(
        harness.count("reached"),
        1,
        "only the speed item: the leg was cut short"
    );
    assert!(l.contains("no planner for"), "{l}");
    drop(stage);
    drop(waypoints);
    drop(link);
    drop(harness);
    assert_nothing_left(&m);
}

/// A test mission whose camera is GStreamer pipeline `pipeline`, ending after `time_limit_s`.
fn with_pipeline(pipeline: String, time_limit_s: f64) -> impl Fn(&mut Mission) {
    move |m: &mut Mission| {
        m.camera = Camera::gstreamer(&pipeline);
        m.planner.time_limit_s = time_limit_s;
    }
}

#[test]
fn a_videotestsrc_pipeline_flies_through_the_detector_until_the_time_limit() {
    let _serial = serial();
    let m = write_mission_with(
        "gstv",
        5,
        with_pipeline("videotestsrc pattern=black is-live=true".into(), 1000.0),
    );
    let code = launch(&m).wait(Duration::from_secs(120), &m);
    let l = log(&m);
    // Black shows no person, and no ground check finds one: the time limit ends the search.
    assert_eq!(code, 1, "{l}");
    assert_eq!(
        result(&m).end,
        mission::result::MissionEnd::TimeLimit,
        "{l}"
    );
    assert!(journal_looks(&m) >= 5, "{l}");
    assert_journal_exactly_once(&m);
    assert_nothing_left(&m);
}

/// The person frame of the sample the test model scores highest, as the camera's image
/// folder shows it and the detector library classifies it in this process.
fn person_frame(m: &TestMission) -> PathBuf {
    let dir = repo().join("data-sample/sar_frames_val/person");
    let spec = camera::source::OutputSpec::from_config(&m.file.camera).expect("output");
    let frames = camera::source::FrameSet::load(&dir, spec).expect("person frames");
    let mut det = detector::Detector::load_with(
        &m.file.detector.model,
        &detector::DetectorOptions {
            card: None,
            threads: Some(1),
        },
    )
    .expect("detector");
    let mut score = |i: usize| {
        let header = messages::FrameHeader::packed(spec.width, spec.height, spec.format);
        let frame = messages::FrameRef::new(header, frames.pixels(i)).expect("frame");
        det.classify_frame(&frame, m.file.detector.tile_overlap)
            .expect("classify")
            .score
    };
    let best = (0..frames.len())
        .map(|i| (score(i), i))
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .expect("a person frame");
    dir.join(frames.name(best.1))
}

#[test]
fn a_filesrc_pipeline_of_a_person_frame_gives_positive_detections() {
    let _serial = serial();
    let sim = write_mission("gstfsim", 6);
    let pipeline = format!(
        "filesrc location={} ! decodebin ! imagefreeze is-live=true",
        person_frame(&sim).display()
    );
    let m = write_mission_with("gstf", 6, with_pipeline(pipeline, 400.0));
    let code = launch(&m).wait(Duration::from_secs(120), &m);
    let l = log(&m);
    assert!(code == 0 || code == 1, "{l}");
    let detected = journal_records(&m)
        .iter()
        .filter(|r| matches!(r, planner::online::LookRecord::Look { detected: true, .. }))
        .count();
    assert!(
        detected >= 1,
        "no look of the person frame was positive: {l}"
    );
    assert_journal_exactly_once(&m);
    assert_nothing_left(&m);
}

#[test]
fn a_pipeline_that_cannot_start_is_refused_before_any_stage_starts() {
    let _serial = serial();
    let missing = Path::new("/nonexistent/frames.mp4");
    let m = write_mission_with(
        "gstbad",
        7,
        with_pipeline(
            format!("filesrc location={} ! decodebin", missing.display()),
            200.0,
        ),
    );
    let code = launch(&m).wait(Duration::from_secs(60), &m);
    let l = log(&m);
    assert_eq!(code, REFUSED, "{l}");
    assert!(!l.contains("started"), "a stage was started: {l}");
    assert!(
        l.contains("/nonexistent/frames.mp4"),
        "the error does not name the pipeline: {l}"
    );
    assert_nothing_left(&m);
}

/// The `home="LAT,LON,ALT"` line of `scripts/sitl.sh`.
fn sitl_script_home() -> (f64, f64) {
    let script = std::fs::read_to_string(repo().join("scripts/sitl.sh")).expect("scripts/sitl.sh");
    let line = script
        .lines()
        .find_map(|l| l.trim().strip_prefix("home=\""))
        .expect("a home=\"…\" line in scripts/sitl.sh");
    let mut parts = line
        .trim_end_matches('"')
        .split(',')
        .map(|v| v.parse::<f64>());
    match (parts.next(), parts.next()) {
        (Some(Ok(lat)), Some(Ok(lon))) => (lat, lon),
        _ => panic!("scripts/sitl.sh: home=\"{line} is not LAT,LON,ALT"),
    }
}

#[test]
fn the_sitl_script_starts_the_harness_over_the_shipped_missions_start_cell() {
    let m = mission::MissionFile::load(&repo().join("missions/mavlink-sitl.toml"))
        .expect("the shipped SITL mission is valid");
    let a = m.autopilot.as_ref().expect("it has an autopilot");
    assert_eq!(a.url, "udpin:127.0.0.1:14540");
    let grid = m.grid().expect("grid");
    let (x, y) = grid.centre(mission::grid::start_cell(&grid));
    let (lat, lon) = grid.to_geo(x, y).expect("origin");
    let (script_lat, script_lon) = sitl_script_home();
    assert!(
        (script_lat - lat).abs() < 1e-7 && (script_lon - lon).abs() < 1e-7,
        "scripts/sitl.sh home is {script_lat},{script_lon}; the start cell's centre is {lat:.7},{lon:.7}"
    );
}
