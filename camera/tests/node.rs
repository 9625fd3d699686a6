//! The stage's loop over real iceoryx2 shared memory, with a vehicle id of its own.

mod common;

use camera::{Camera, node};
use common::{TARGET_CELL, TempDir, mission, sim_gray, sim_world, waypoint};
use iceoryx2::prelude::*;
use messages::wire::WAYPOINT_MISSION_OVER;
use messages::{FrameHeader, FrameRef, PixelFormat, Waypoint};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use transport::{FrameInbox, Link, Outbox, live_nodes};

/// Sends `w` every 200 ms (the node may not be subscribed yet) until a frame for it arrives;
/// returns its header and bytes.
fn request(out: &Outbox<Waypoint>, frames: &FrameInbox, w: Waypoint) -> (FrameHeader, Vec<u8>) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        out.send(w).expect("send waypoint");
        frames.wait(Duration::from_millis(200)).expect("wait");
        while let Some(sample) = frames.receive().expect("receive") {
            let h = *sample.user_header();
            if h.waypoint_sequence == w.sequence {
                return (h, sample.payload().to_vec());
            }
        }
    }
    panic!("no frame for waypoint {} within 20 s", w.sequence);
}

/// Names of the services of `vehicle` that exist.
fn services_of(vehicle: &str) -> Vec<String> {
    let prefix = format!("drone/{vehicle}/");
    let mut names = Vec::new();
    ipc::Service::list(Config::global_config(), |s| {
        let name = s.static_details.name().as_str().to_owned();
        if name.starts_with(&prefix) {
            names.push(name);
        }
        CallbackProgression::Continue
    })
    .expect("list services");
    names
}

#[test]
fn a_waypoint_in_gives_a_matching_frame_out_and_the_stage_stops_cleanly() {
    let vehicle = format!("camtest{}", std::process::id());
    let dir = TempDir::new("node");
    sim_world(&dir);
    let m = mission(
        &dir,
        &vehicle,
        testkit::mission::Camera {
            camera_id: Some(2),
            ..sim_gray()
        },
        5,
    );
    let camera = Camera::from_mission(&m).expect("camera");
    let stop = Arc::new(AtomicBool::new(false));
    let stage = {
        let (vehicle, stop) = (vehicle.clone(), stop.clone());
        std::thread::spawn(move || node::run(&vehicle, camera, node::Flight::Simulated, stop))
    };
    {
        let link = Link::open(&vehicle, "tester").expect("link");
        let out = link.outbox::<Waypoint>().expect("waypoint outbox");
        let frames = link.frame_inbox().expect("frame inbox");

        let w = waypoint(3, TARGET_CELL, 0);
        let (h, bytes) = request(&out, &frames, w);
        assert_eq!(
            (h.waypoint_sequence, h.cell, h.camera_id),
            (3, TARGET_CELL, 2)
        );
        assert_eq!((h.width, h.height, h.stride), (8, 6, 8));
        assert_eq!(h.format(), Ok(PixelFormat::Gray8));
        assert_eq!(
            (h.x_m, h.y_m, h.latitude_deg),
            (w.x_m, w.y_m, w.latitude_deg)
        );
        assert_eq!(h.mission_time_ns, 8_000_000_000);
        FrameRef::new(h, &bytes).expect("header fits the payload");
        assert!(
            bytes.iter().all(|&b| b >= 250),
            "the target cell shows a target frame"
        );

        // A bad waypoint is refused and the stage goes on; a resent waypoint gives the same
        // frame under a new frame sequence.
        let mut bad = waypoint(4, 0, 0);
        bad.speed_mps = f64::NAN;
        out.send(bad).expect("send bad waypoint");
        let (again, again_bytes) = request(&out, &frames, w);
        assert!(again.sequence > h.sequence);
        assert_eq!(again_bytes, bytes);

        // Once the mission is over no frame is taken.
        let mut over = waypoint(5, 0, 0);
        over.flags = WAYPOINT_MISSION_OVER;
        out.send(over).expect("send mission over");
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(600) {
            frames.wait(Duration::from_millis(100)).expect("wait");
            while let Some(s) = frames.receive().expect("receive") {
                assert_ne!(
                    s.user_header().waypoint_sequence,
                    5,
                    "frame after mission over"
                );
            }
        }
    }
    stop.store(true, Ordering::SeqCst);
    let summary = stage.join().expect("stage thread").expect("stage ran");
    assert!(summary.frames >= 2, "{summary:?}");
    assert!(summary.refused >= 1, "{summary:?}");
    assert_eq!(live_nodes(&vehicle).expect("nodes"), Vec::<String>::new());
    assert_eq!(services_of(&vehicle), Vec::<String>::new());
}
