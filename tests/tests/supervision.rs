//! Supervision: one launch per vehicle and output folder, a stage that is not required left
//! down when it cannot be kept running, configuration errors refused before anything starts
//! (or, met by a stage, never retried), a grid too large refused before it is allocated, and
//! a hung stage killed and restarted without changing the mission.

use std::time::Duration;
use testkit::mission::{Stage, Telemetry};
use vehicle_tests::*;

/// Launch's exit code for a mission it refuses.
const REFUSED: i32 = 2;

fn expected_code(reference: &Reference) -> i32 {
    if reference.found { 0 } else { 1 }
}

/// A telemetry section listening on loopback `port`.
fn telemetry_on(port: u16) -> Telemetry {
    Telemetry {
        connect: Vec::new(),
        prefix: None,
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        map_rate_hz: None,
        tls: None,
    }
}

/// Launches `m`, asserts that it is refused (exit 2) before any stage starts, and returns
/// its log for the test's own assertions on the reason.
fn refused_before_any_stage_starts(m: &TestMission) -> String {
    let code = launch(m).wait(Duration::from_secs(30), m);
    let l = log(m);
    assert_eq!(code, REFUSED, "{l}");
    assert!(!l.contains("started"), "a stage was started: {l}");
    l
}

#[test]
fn two_launches_of_one_vehicle_started_together_fly_it_once() {
    let _serial = serial();
    let first = write_mission("twice", 41);
    let reference = fly_in_process(&first.file, 2_000);
    // The same vehicle with its own output folder and its own temporary folder (the vehicle's
    // lock does not follow TMPDIR: iceoryx2's services do not), started at the same moment.
    let vehicle = first.file.vehicle.clone();
    let second = write_mission_with("twiceb", 41, |m| m.vehicle = vehicle.clone());
    let tmp = second.dir.join("tmp");
    std::fs::create_dir_all(&tmp).expect("a temporary folder of its own");
    let a = launch(&first);
    let b = launch_with_env(&second, &[("TMPDIR", &tmp)]);
    let (code_a, code_b) = (
        a.wait(Duration::from_secs(120), &first),
        b.wait(Duration::from_secs(120), &second),
    );
    let (flown, refused) = match (code_a, code_b) {
        (REFUSED, c) if c != REFUSED => (&second, &first),
        (c, REFUSED) if c != REFUSED => (&first, &second),
        _ => panic!(
            "exactly one launch must be refused, got {code_a} and {code_b}; logs:\n{}\n---\n{}",
            log(&first),
            log(&second)
        ),
    };
    let l = log(refused);
    assert!(
        l.contains(&format!(
            "vehicle {vehicle} is already flown by another launch (launch pid"
        )),
        "{l}"
    );
    assert!(
        !l.contains("started camera"),
        "the refused launch started a stage: {l}"
    );
    assert_eq!(
        expected_code(&reference),
        if std::ptr::eq(flown, &first) {
            code_a
        } else {
            code_b
        }
    );
    let r = result(flown);
    assert_eq!(r.visited, reference.visited, "{}", log(flown));
    assert_journal_exactly_once(flown);
    assert_nothing_left(flown);
}

#[test]
fn two_vehicles_cannot_share_an_output_folder() {
    let _serial = serial();
    let first = long_mission("sharedout", 20);
    let out = first.file.output.dir.clone();
    let second = write_mission_with("sharedoutb", 100, |m| m.output_dir = out.clone());
    let a = launch(&first);
    assert!(
        wait_for(Duration::from_secs(60), || journal_looks(&first) >= 1),
        "{}",
        log(&first)
    );
    let code = launch(&second).wait(Duration::from_secs(60), &second);
    assert_eq!(code, REFUSED, "{}", log(&second));
    let l = log(&second);
    assert!(
        l.contains(&format!(
            "output folder {} is already flown by another launch",
            out.display()
        )),
        "{l}"
    );
    assert!(
        a.wait(Duration::from_secs(120), &first) <= 1,
        "{}",
        log(&first)
    );
    assert_journal_exactly_once(&first);
    assert_nothing_left(&first);
}

#[test]
fn a_telemetry_stage_out_of_restarts_is_left_down_and_the_search_goes_on() {
    let _serial = serial();
    let port = testkit::free_port();
    let m = write_mission_with("telemdown", 42, |m| {
        m.telemetry = Some(telemetry_on(port));
        // A telemetry that fails at once, every time.
        m.set_stage(Stage {
            backoff_ms: Some(10),
            max_restarts: Some(2),
            ..Stage::new("telemetry", "/bin/false")
        });
    });
    let reference = fly_in_process(&m.file, 2_000);
    let code = launch(&m).wait(Duration::from_secs(120), &m);
    let l = log(&m);
    assert_eq!(code, expected_code(&reference), "{l}");
    assert!(
        l.contains("telemetry exited with status 1 and has used its 2 restarts within 120 s; it is not required: left down, the search goes on"),
        "{l}"
    );
    assert_eq!(result(&m).visited, reference.visited);
    assert_nothing_left(&m);
}

#[test]
fn an_empty_frames_folder_is_refused_before_any_stage_starts() {
    let _serial = serial();
    let m = write_mission_with("noframes", 43, |m| {
        let empty = std::env::temp_dir().join(format!("empty-frames-{}", std::process::id()));
        std::fs::create_dir_all(&empty).expect("empty folder");
        m.camera.target_frames = Some(empty);
    });
    let l = refused_before_any_stage_starts(&m);
    assert!(l.contains("holds no image files"), "{l}");
}

#[test]
fn a_journal_of_another_mission_is_refused_before_any_stage_starts() {
    let _serial = serial();
    let m = write_mission("foreign", 44);
    std::fs::create_dir_all(&m.file.output.dir).expect("output folder");
    std::fs::write(
        m.file.output.journal(),
        "{\"journal\":1,\"mission\":\"another\"}\n",
    )
    .expect("foreign journal");
    let l = refused_before_any_stage_starts(&m);
    assert!(l.contains("belongs to mission \"another\""), "{l}");
}

#[test]
fn a_listen_port_in_use_is_refused_before_any_stage_starts() {
    let _serial = serial();
    let holder = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = holder.local_addr().expect("address").port();
    let m = write_mission_with("portinuse", 45, |m| {
        m.telemetry = Some(telemetry_on(port));
        m.set_stage(Stage::new("telemetry", bin_dir().join("telemetry-stage")));
    });
    let l = refused_before_any_stage_starts(&m);
    assert!(
        l.contains(&format!("telemetry cannot listen on tcp/127.0.0.1:{port}")),
        "{l}"
    );
    drop(holder);
}

#[test]
fn a_stage_stopped_by_a_configuration_error_is_not_restarted() {
    let _serial = serial();
    // An image that lists as one but does not decode: launch's check passes, the camera
    // stage meets the error when it loads its frames.
    let m = write_mission_with("undecodable", 46, |m| {
        let bad = std::env::temp_dir().join(format!("bad-frames-{}", std::process::id()));
        std::fs::create_dir_all(&bad).expect("folder");
        std::fs::write(bad.join("frame.png"), b"not a PNG").expect("bad image");
        m.camera.empty_frames = Some(bad);
    });
    let code = launch(&m).wait(Duration::from_secs(30), &m);
    let l = log(&m);
    assert_eq!(code, REFUSED, "{l}");
    assert!(l.contains("cannot read image"), "{l}");
    assert!(l.contains("camera stopped on a configuration error"), "{l}");
    assert!(!l.contains("restarted camera"), "retried: {l}");
    assert_nothing_left(&m);
}

#[test]
fn a_grid_too_large_is_refused_with_its_memory_before_anything_is_allocated() {
    let _serial = serial();
    let m = write_mission("hugearea", 47);
    let text = std::fs::read_to_string(&m.path).expect("read");
    let huge = text
        .replace("width_m = 300.0", "width_m = 1e9")
        .replace("height_m = 250.0", "height_m = 1e9");
    assert_ne!(huge, text, "the area's size is in the file");
    std::fs::write(&m.path, huge).expect("write");
    let l = refused_before_any_stage_starts(&m);
    assert!(
        l.contains("`area` the area cuts into") && l.contains("GiB"),
        "{l}"
    );
}

#[test]
fn a_frozen_detector_is_killed_as_hung_and_the_mission_ends_the_same() {
    let _serial = serial();
    let shm_before = shm_entries();
    let m = long_mission_with("hung", 20, |m| {
        m.set_stage(Stage {
            hang_timeout_ms: Some(1500),
            backoff_ms: Some(20),
            ..Stage::new("detector", bin_dir().join("detector-stage"))
        });
    });
    let reference = fly_in_process(&m.file, 2_000);
    let running = launch(&m);
    assert!(
        wait_for(Duration::from_secs(60), || journal_looks(&m) >= 3),
        "the mission never got going; log:\n{}",
        log(&m)
    );
    let needle = m.path.display().to_string();
    let pid = *pids_with(&needle, Some("detector-stage"))
        .first()
        .expect("a detector runs");
    testkit::signal(pid, testkit::Signal::SIGSTOP).expect("SIGSTOP the detector");
    let code = running.wait(Duration::from_secs(120), &m);
    let l = log(&m);
    assert_eq!(code, expected_code(&reference), "{l}");
    assert!(
        l.contains(&format!("detector (pid {pid}) sent no heartbeat for")),
        "{l}"
    );
    assert!(l.contains("restarted detector"), "{l}");
    let r = result(&m);
    assert_eq!(r.visited, reference.visited);
    assert_eq!(r.final_map, reference.final_map);
    assert_journal_exactly_once(&m);
    assert_nothing_left(&m);
    assert_eq!(shm_entries(), shm_before, "something left in /dev/shm");
}
