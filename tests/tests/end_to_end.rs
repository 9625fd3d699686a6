//! The process set under launch flies a small mission to the end and visits exactly the cells
//! of an in-process loop over the same world, frames and detector library without IPC.

use std::time::Duration;
use vehicle_tests::*;

#[test]
fn process_set_finds_the_target_and_matches_the_in_process_loop() {
    let _serial = serial();
    let shm_before = shm_entries();
    let m = write_mission("e2e", 1);
    let reference = fly_in_process(&m.file, 2_000);
    assert!(reference.found, "the reference flight finds the target");
    let code = launch(&m).wait(Duration::from_secs(120), &m);
    let r = result(&m);
    assert_eq!(code, 0, "launch exits 0 when found; log:\n{}", log(&m));
    assert!(r.found);
    assert_eq!(
        r.visited, reference.visited,
        "visited cells differ from the in-process loop"
    );
    assert_eq!(r.final_map, reference.final_map);
    assert_eq!(r.time_s, reference.time_s);
    assert_eq!(r.looks, reference.looks);
    assert!(r.found_lat_lon.is_some(), "the find has WGS84 coordinates");
    assert_journal_exactly_once(&m);
    assert_nothing_left(&m);
    assert_eq!(
        shm_entries(),
        shm_before,
        "launch left something in /dev/shm"
    );
}
