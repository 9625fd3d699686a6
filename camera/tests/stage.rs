//! The `camera-stage` binary as launch runs it: a frame per waypoint, a clean exit on SIGTERM.

mod common;

use common::{TARGET_CELL, TempDir, mission, sim_gray, sim_world, waypoint};
use messages::Waypoint;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use transport::{Link, live_nodes};

#[test]
fn the_binary_answers_a_waypoint_and_exits_cleanly_on_sigterm() {
    let vehicle = format!("camstage{}", std::process::id());
    let dir = TempDir::new("stage");
    sim_world(&dir);
    mission(&dir, &vehicle, sim_gray(), 0);
    let mut child = Command::new(env!("CARGO_BIN_EXE_camera-stage"))
        .arg("--mission")
        .arg(dir.join("mission.toml"))
        .stderr(Stdio::piped())
        .spawn()
        .expect("start camera-stage");
    let got_frame = {
        let link = Link::open(&vehicle, "tester").expect("link");
        let out = link.outbox::<Waypoint>().expect("waypoint outbox");
        let frames = link.frame_inbox().expect("frame inbox");
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut got = None;
        while got.is_none() && Instant::now() < deadline {
            out.send(waypoint(1, TARGET_CELL, 0)).expect("send");
            frames.wait(Duration::from_millis(200)).expect("wait");
            if let Some(s) = frames.receive().expect("receive") {
                got = Some(*s.user_header());
            }
        }
        got
    };
    testkit::signal(child.id(), testkit::Signal::SIGTERM).expect("SIGTERM to camera-stage");
    let exit = child.wait().expect("wait for camera-stage");
    let mut log = String::new();
    if let Some(mut e) = child.stderr.take() {
        e.read_to_string(&mut log).expect("read log");
    }
    let header = got_frame.unwrap_or_else(|| panic!("no frame; log:\n{log}"));
    assert_eq!((header.waypoint_sequence, header.cell), (1, TARGET_CELL));
    assert!(exit.success(), "{exit:?}; log:\n{log}");
    let first = log.lines().next().unwrap_or_default();
    assert!(first.contains("INFO camera: ready: 8x6 Gray8"), "{log}");
    assert!(log.contains("stopping:"), "{log}");
    assert_eq!(live_nodes(&vehicle).expect("nodes"), Vec::<String>::new());
}
