//! Bad input: a mission file with a bad value is refused before anything starts, naming the
//! key; a torn journal is recovered without losing an accepted observation; frames of the wrong
//! size and detections for unknown looks or cells are refused while the mission goes on.

use messages::{Detection, FrameHeader, PixelFormat, WIRE_VERSION};
use std::time::Duration;
use transport::Link;
use vehicle_tests::*;

#[test]
fn a_bad_mission_value_is_refused_before_any_stage_starts() {
    let _serial = serial();
    let m = write_mission("badvalue", 31);
    let text = std::fs::read_to_string(&m.path).expect("read");
    std::fs::write(&m.path, text.replace("hover_s = 3.0", "hover_s = -1.0")).expect("write");
    let code = launch(&m).wait(Duration::from_secs(30), &m);
    assert_eq!(code, 2);
    let l = log(&m);
    assert!(
        l.contains("`planner.hover_s` must be zero or positive"),
        "{l}"
    );
    assert!(!l.contains("started"), "a stage was started: {l}");
}

#[test]
fn a_torn_journal_is_recovered_and_the_mission_ends_the_same() {
    let _serial = serial();
    let m = write_mission("torn", 32);
    let reference = fly_in_process(&m.file, 2_000);
    assert_eq!(
        launch(&m).wait(Duration::from_secs(120), &m),
        0,
        "{}",
        log(&m)
    );
    // Cut the journal in the middle of a line some looks before the end, as a crash would.
    let journal = m.file.output.journal();
    let text = std::fs::read_to_string(&journal).expect("journal");
    let lines: Vec<&str> = text.lines().collect();
    let keep = lines.len() / 2;
    let mut torn = lines[..keep].join("\n");
    torn.push('\n');
    torn.push_str(&lines[keep][..lines[keep].len() / 2]);
    std::fs::write(&journal, torn).expect("tear");
    std::fs::remove_file(m.file.output.result()).expect("remove result");
    assert_eq!(
        launch(&m).wait(Duration::from_secs(120), &m),
        0,
        "{}",
        log(&m)
    );
    let l = log(&m);
    assert!(l.contains("dropped a torn last line"), "{l}");
    assert!(l.contains("resumed from the journal"), "{l}");
    let r = result(&m);
    assert_eq!(r.visited, reference.visited);
    assert_eq!(r.final_map, reference.final_map);
    assert_journal_exactly_once(&m);
    assert_nothing_left(&m);
}

#[test]
fn bad_frames_and_detections_are_refused_and_the_mission_goes_on() {
    let _serial = serial();
    let m = write_mission("badmsg", 33);
    let reference = fly_in_process(&m.file, 2_000);
    let running = launch(&m);
    assert!(
        wait_for(Duration::from_secs(60), || journal_looks(&m) >= 2),
        "{}",
        log(&m)
    );
    // The intruder's ports stay open until the mission ends: a publisher's samples go with it.
    let intruder = {
        let link = Link::open(&m.file.vehicle, "intruder").expect("link");
        let frames = link.frame_outbox(320 * 256).expect("frames");
        frames
            .send_with(320 * 256, |_zeroed| {
                let mut h = FrameHeader::packed(320, 256, PixelFormat::Gray8);
                h.sequence = 1;
                h.waypoint_sequence = 1;
                Ok::<_, ()>(h)
            })
            .expect("send")
            .expect("written");
        let detections = link.outbox::<Detection>().expect("detections");
        let bad_cell = Detection {
            waypoint_sequence: u64::MAX / 2,
            cell: 99_999,
            version: WIRE_VERSION,
            ..Detection::default()
        };
        detections.send(bad_cell).expect("send");
        let unknown_look = Detection {
            waypoint_sequence: 1_000_000,
            cell: 0,
            positive: 1,
            version: WIRE_VERSION,
            ..Detection::default()
        };
        detections.send(unknown_look).expect("send");
        (link, frames, detections)
    };
    let code = running.wait(Duration::from_secs(120), &m);
    drop(intruder);
    let l = log(&m);
    let logged = |stage: &str, what: &str| {
        l.lines()
            .any(|line| line.starts_with(stage) && line.contains(what))
    };
    assert!(logged("[detector]", "WARN detector: refused frame"), "{l}");
    assert!(
        logged("[planner]", "WARN planner: refused detection"),
        "{l}"
    );
    assert_eq!(code, 0, "{l}");
    let r = result(&m);
    assert_eq!(
        r.visited, reference.visited,
        "a refused message changed the mission"
    );
    assert_eq!(r.final_map, reference.final_map);
    assert_journal_exactly_once(&m);
    assert_nothing_left(&m);
}
