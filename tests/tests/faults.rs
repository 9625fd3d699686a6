//! Fault injection: each stage is SIGKILLed at random points of a mission, over five seeds and
//! several kills per mission; launch restarts it and the mission ends with the same visited
//! cells, final map and result as an uninterrupted flight, with no observation lost or applied
//! twice and nothing left behind. SIGKILL of launch itself leaves no stage alive.

use std::time::{Duration, Instant};
use vehicle_tests::*;

const SEEDS: [u64; 5] = [11, 12, 13, 14, 15];
const KILLS_PER_MISSION: usize = 2;

fn kill_stage_during_missions(stage: &str, program: &str) {
    let _serial = serial();
    let shm_before = shm_entries();
    for seed in SEEDS {
        let m = write_mission(&format!("kill{stage}"), seed);
        let reference = fly_in_process(&m.file, 2_000);
        let strikes = strike_points(
            seed ^ stage.len() as u64,
            reference.looks,
            KILLS_PER_MISSION,
        );
        let flight = fly_with_kills(m, program, &strikes);
        let m = &flight.mission;
        let r = result(m);
        let at = &flight.killed_at;
        assert!(
            !at.is_empty(),
            "seed {seed}: no {stage} was killed; log:\n{}",
            log(m)
        );
        assert_eq!(
            flight.exit_code,
            if reference.found { 0 } else { 1 },
            "seed {seed}; log:\n{}",
            log(m)
        );
        assert_eq!(
            r.visited, reference.visited,
            "seed {seed}: {stage} killed at looks {at:?} changed the visited cells"
        );
        assert_eq!(
            r.final_map, reference.final_map,
            "seed {seed}: final map differs"
        );
        assert_eq!(
            r.time_s, reference.time_s,
            "seed {seed}: mission time differs"
        );
        assert_eq!(r.found, reference.found);
        assert!(
            log(m).contains(&format!("[launch] restarted {stage}")),
            "seed {seed}: no restart logged"
        );
        assert_journal_exactly_once(m);
        assert_nothing_left(m);
    }
    assert_eq!(shm_entries(), shm_before, "something left in /dev/shm");
}

#[test]
fn camera_killed_mid_mission_changes_nothing() {
    kill_stage_during_missions("camera", "camera-stage");
}

#[test]
fn detector_killed_mid_mission_changes_nothing() {
    kill_stage_during_missions("detector", "detector-stage");
}

#[test]
fn planner_killed_mid_mission_changes_nothing() {
    kill_stage_during_missions("planner", "planner-stage");
}

#[test]
fn no_stage_survives_a_killed_launch() {
    let _serial = serial();
    let shm_before = shm_entries();
    let m = long_mission("killlaunch", 30);
    let mut running = launch(&m);
    let started = wait_for(Duration::from_secs(60), || journal_looks(&m) >= 3);
    assert!(started, "the mission never got going; log:\n{}", log(&m));
    sigkill(running.child.id());
    let _ = running.child.wait();
    assert_nothing_left(&m);
    // The stages stopped cleanly on their parent's death, so no node is left to clean either.
    let cleaned = transport::clean_dead_nodes().expect("node list").cleaned;
    assert_eq!(
        cleaned, 0,
        "stages died without cleaning their shared memory"
    );
    // The killed launch could not remove its vehicle lock's file; `launch --clean` takes the
    // lock (the kernel freed it) and removes it, and finds nothing else of the vehicle.
    let lock = transport::lock::vehicle_lock_path(&m.file.vehicle);
    assert!(lock.exists(), "{}", lock.display());
    let clean = std::process::Command::new(binary("launch"))
        .arg("--clean")
        .arg(&m.path)
        .output()
        .expect("launch --clean");
    let said = String::from_utf8_lossy(&clean.stdout);
    assert!(
        clean.status.success() && said.contains("nothing left"),
        "{said}{}",
        String::from_utf8_lossy(&clean.stderr)
    );
    assert!(!lock.exists(), "the stale lock file is gone");
    assert_eq!(shm_entries(), shm_before, "something left in /dev/shm");
}

#[test]
fn ctrl_c_stops_every_stage_cleanly() {
    let _serial = serial();
    let shm_before = shm_entries();
    let m = long_mission("ctrlc", 30);
    let running = launch(&m);
    let started = wait_for(Duration::from_secs(60), || journal_looks(&m) >= 3);
    assert!(started, "the mission never got going; log:\n{}", log(&m));
    testkit::signal(running.child.id(), testkit::Signal::SIGINT).expect("SIGINT to launch");
    let code = running.wait(Duration::from_secs(30), &m);
    assert_eq!(code, 3, "interrupted missions exit 3; log:\n{}", log(&m));
    assert!(log(&m).contains("stopping every stage"), "{}", log(&m));
    assert_nothing_left(&m);
    assert_eq!(
        transport::clean_dead_nodes().expect("node list").cleaned,
        0,
        "a stage was killed instead of stopping cleanly"
    );
    assert_eq!(shm_entries(), shm_before, "something left in /dev/shm");
}

/// A mission for kill tests of `stage`: its restart budget holds `kills` restarts with a
/// short, flat back-off, so that every kill is followed by a new start.
fn kill_mission(name: &str, seed: u64, stage: &str, kills: usize) -> TestMission {
    write_mission_with(name, seed, |m| {
        for s in m.stages.iter_mut().filter(|s| s.name == stage) {
            s.max_restarts = Some(kills as u32 + 5);
            s.restart_window_s = Some(600.0);
            s.backoff_ms = Some(10);
            s.backoff_max_ms = Some(10);
        }
    })
}

/// Asserts that the mission of `m` ended as `reference` did: same exit, cells, map and time.
fn assert_same_as(m: &TestMission, exit_code: i32, reference: &Reference, what: &str) {
    assert_eq!(
        exit_code,
        if reference.found { 0 } else { 1 },
        "{what}; log:\n{}",
        log(m)
    );
    let r = result(m);
    assert_eq!(r.visited, reference.visited, "{what}: visited cells differ");
    assert_eq!(
        r.final_map, reference.final_map,
        "{what}: final map differs"
    );
    assert_eq!(r.time_s, reference.time_s, "{what}: mission time differs");
}

/// Flies `m` once more under launch (the ended mission is flown anew): the vehicle is not
/// grounded by what the kills left.
fn assert_flies_again(m: &TestMission, reference: &Reference, what: &str) {
    let code = launch(m).wait(Duration::from_secs(180), m);
    assert_same_as(m, code, reference, &format!("{what}, flown again"));
    assert_nothing_left(m);
}

fn kill_stage_while_it_starts(stage: &str, program: &str, longest_delay_ms: u64) {
    let _serial = serial();
    let shm_before = shm_entries();
    let kills = tries_from_env("SAR_STARTUP_KILLS", 12);
    let seed = 21;
    let m = kill_mission(&format!("start{stage}"), seed, stage, kills);
    let reference = fly_in_process(&m.file, 2_000);
    // Spread over the stage's start-up: from its exec to well after it has made its services.
    let delay = |k: usize| {
        let h = mission::mix64(seed ^ (k as u64).wrapping_mul(0x9E37));
        Duration::from_micros(h % (longest_delay_ms * 1000))
    };
    let flight = kill_while_starting(m, program, kills, delay);
    let m = &flight.mission;
    eprintln!(
        "{stage}: {} kills in start-up (0-{longest_delay_ms} ms after its start), {} left a half-made service",
        flight.kills, flight.left_half_made
    );
    assert_eq!(flight.kills, kills, "every kill struck; log:\n{}", log(m));
    let what = format!("{stage} killed {kills} times as it started");
    assert_same_as(m, flight.exit_code, &reference, &what);
    assert_journal_exactly_once(m);
    assert_nothing_left(m);
    assert_flies_again(m, &reference, &what);
    // A listener's event segment can leak when a start is killed at the wrong instant (about
    // one in 200 start-up kills; docs/recovery.md): such segments name no vehicle and no one
    // removes them. They are counted and reported, and nothing else may be left.
    let (leaked, left): (Vec<String>, Vec<String>) = shm_entries()
        .into_iter()
        .filter(|e| !shm_before.contains(e))
        .partition(|e| e.ends_with(".event_mgmt"));
    if !leaked.is_empty() {
        eprintln!(
            "{stage}: start-up kills leaked {} listener event segment(s): {leaked:?}",
            leaked.len()
        );
    }
    assert_eq!(left, Vec::<String>::new(), "something left in /dev/shm");
}

#[test]
fn camera_killed_while_it_starts_changes_nothing() {
    kill_stage_while_it_starts("camera", "camera-stage", 120);
}

#[test]
fn detector_killed_while_it_starts_changes_nothing() {
    kill_stage_while_it_starts("detector", "detector-stage", 400);
}

#[test]
fn planner_killed_while_it_starts_changes_nothing() {
    kill_stage_while_it_starts("planner", "planner-stage", 150);
}

/// Kills `program` once as each of `missions` missions ends (within `longest_delay_ms` of the
/// planner writing the result: the planner removes its services right after it, the other
/// stages once launch stops them), then checks the result and that the vehicle flies again
/// with nothing left.
fn kill_stage_as_the_mission_ends(stage: &str, program: &str, longest_delay_ms: u64) {
    let _serial = serial();
    let shm_before = shm_entries();
    let missions = tries_from_env("SAR_END_KILLS", 2);
    let mut struck = 0;
    for k in 0..missions {
        let seed = 31 + k as u64;
        let m = kill_mission(&format!("end{stage}"), seed, stage, 1);
        let reference = fly_in_process(&m.file, 2_000);
        let running = launch(&m);
        let needle = m.path.display().to_string();
        let result_path = m.file.output.result();
        let until = Instant::now() + Duration::from_secs(120);
        while !result_path.exists() && Instant::now() < until {
            std::thread::sleep(Duration::from_micros(500));
        }
        assert!(
            result_path.exists(),
            "seed {seed}: no result; log:\n{}",
            log(&m)
        );
        std::thread::sleep(Duration::from_micros(
            mission::mix64(seed) % (longest_delay_ms * 1000),
        ));
        if let Some(&pid) = pids_with(&needle, Some(program)).first() {
            sigkill(pid);
            struck += 1;
        }
        let code = running.wait(Duration::from_secs(120), &m);
        let what = format!("seed {seed}: {stage} killed as the mission ended");
        assert_same_as(&m, code, &reference, &what);
        assert_nothing_left(&m);
        assert_flies_again(&m, &reference, &what);
    }
    eprintln!("{stage}: killed in {struck} of {missions} mission ends");
    assert_eq!(shm_entries(), shm_before, "something left in /dev/shm");
}

#[test]
fn camera_killed_as_the_mission_ends_changes_nothing() {
    kill_stage_as_the_mission_ends("camera", "camera-stage", 40);
}

#[test]
fn detector_killed_as_the_mission_ends_changes_nothing() {
    kill_stage_as_the_mission_ends("detector", "detector-stage", 40);
}

#[test]
fn planner_killed_as_the_mission_ends_changes_nothing() {
    kill_stage_as_the_mission_ends("planner", "planner-stage", 3);
}

#[test]
fn a_half_made_service_left_behind_does_not_ground_the_vehicle() {
    let _serial = serial();
    let shm_before = shm_entries();
    let m = write_mission("halfmade", 41);
    let reference = fly_in_process(&m.file, 2_000);
    let vehicle = m.file.vehicle.clone();
    // What a planner killed while removing its services leaves (its map and status), and what
    // a stage killed while creating them leaves (commands, waypoints).
    let removed = lay_half_made_services(&vehicle, true, |link| {
        Box::new((
            link.outbox::<messages::MapChange>().expect("map"),
            link.outbox::<messages::MissionStatus>().expect("status"),
        ))
    });
    let created = lay_half_made_services(&vehicle, false, |link| {
        Box::new((
            link.inbox::<messages::Command>().expect("commands"),
            link.outbox::<messages::Waypoint>().expect("waypoints"),
        ))
    });
    assert!(
        half_made_services(&vehicle) == removed.len() + created.len() && !created.is_empty(),
        "laid {removed:?} and {created:?}"
    );
    let code = launch(&m).wait(Duration::from_secs(180), &m);
    assert_same_as(&m, code, &reference, "flown over half-made services");
    for service in removed.iter().chain(&created) {
        assert!(
            log(&m).contains(&format!("removed iceoryx2 service {service} ")),
            "{service} was not repaired; log:\n{}",
            log(&m)
        );
    }
    assert_nothing_left(&m);
    assert_eq!(shm_entries(), shm_before, "something left in /dev/shm");
}

#[test]
fn a_service_no_restart_can_open_stops_the_mission_at_once_naming_it() {
    let _serial = serial();
    let m = write_mission("unopenable", 42);
    let vehicle = m.file.vehicle.clone();
    // Another program holds the vehicle's map topic with another message type.
    let node = iceoryx2::prelude::NodeBuilder::new()
        .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
        .create::<transport::Ipc>()
        .expect("node");
    let name = transport::service_name(&vehicle, "map");
    let _held = node
        .service_builder(&iceoryx2::prelude::ServiceName::new(&name).expect("name"))
        .publish_subscribe::<u64>()
        .open_or_create()
        .expect("the map topic, of another type");
    let code = launch(&m).wait(Duration::from_secs(60), &m);
    let text = log(&m);
    assert_eq!(code, 2, "a configuration error; log:\n{text}");
    assert!(
        text.contains(&format!("cannot open the service {name}"))
            && text.contains("IncompatibleTypes"),
        "the log names the service and why; log:\n{text}"
    );
    assert!(
        !text.contains("[launch] restarted planner"),
        "no pointless restarts; log:\n{text}"
    );
    drop(_held);
    assert_nothing_left(&m);
}
