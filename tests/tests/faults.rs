//! Fault injection: each stage is SIGKILLed at random points of a mission, over five seeds and
//! several kills per mission; launch restarts it and the mission ends with the same visited
//! cells, final map and result as an uninterrupted flight, with no observation lost or applied
//! twice and nothing left behind. SIGKILL of launch itself leaves no stage alive.

use std::time::Duration;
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
