//! The camera's domain: frame choice, target cell, conversion, folders, flight timing.

mod common;

use camera::source::{FrameSet, OutputSpec};
use camera::{Camera, CameraError};
use common::{
    CELLS, TARGET_CELL, TempDir, camera, gray_png, mission, rgb_png, sim_gray, sim_world, waypoint,
};
use messages::{FrameRef, PixelFormat, WIRE_VERSION};
use std::collections::BTreeSet;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Captures `w` into a fresh buffer and returns the header and the bytes.
fn shoot(cam: &mut Camera, w: &messages::Waypoint) -> (messages::FrameHeader, Vec<u8>) {
    let mut buf = vec![0u8; cam.frame_bytes()];
    let h = cam.capture(w, &mut buf).expect("capture");
    (h, buf)
}

#[test]
fn same_cell_visit_and_seed_give_the_same_bytes_and_other_visits_differ() {
    let dir = TempDir::new("repro");
    sim_world(&dir);
    let m = mission(&dir, "t", sim_gray(), 42);
    let mut first = Camera::from_mission(&m).expect("camera");
    // A second camera from the same file is the camera after a restart.
    let mut restarted = Camera::from_mission(&m).expect("camera");
    let mut frames = BTreeSet::new();
    for visit in 0..16 {
        let w = waypoint(1 + u64::from(visit), 5, visit);
        let (_, a) = shoot(&mut first, &w);
        let (_, again) = shoot(&mut first, &w);
        let (_, b) = shoot(&mut restarted, &w);
        assert_eq!(a, again, "visit {visit} shot twice");
        assert_eq!(a, b, "visit {visit} after a restart");
        frames.insert(a);
    }
    assert!(frames.len() > 1, "16 visits all showed one frame");
    // Another seed shows other frames for at least one visit.
    let mut other = Camera::from_mission(&mission(&dir, "t", sim_gray(), 43)).expect("camera");
    let differs = (0..16).any(|visit| {
        let w = waypoint(1, 5, visit);
        shoot(&mut first, &w).1 != shoot(&mut other, &w).1
    });
    assert!(differs, "seeds 42 and 43 show the same frames");
}

#[test]
fn target_cell_shows_target_frames_and_others_empty_ground() {
    let dir = TempDir::new("target");
    sim_world(&dir);
    let mut cam = Camera::from_mission(&mission(&dir, "t", sim_gray(), 1)).expect("camera");
    for cell in 0..CELLS {
        for visit in 0..3 {
            let (h, bytes) = shoot(&mut cam, &waypoint(1, cell, visit));
            assert_eq!(h.cell, cell);
            let v = bytes[0];
            assert!(
                bytes.iter().all(|&b| b == v),
                "a frame is one constant value"
            );
            if cell == TARGET_CELL {
                assert!(v >= 250, "target cell {cell} showed {v}");
                assert!(cam.last_label().starts_with("target/"));
            } else {
                assert!(v <= 30, "cell {cell} showed target value {v}");
                assert!(cam.last_label().starts_with("empty/"));
            }
        }
    }
}

#[test]
fn header_carries_the_waypoint_pose_and_times() {
    let dir = TempDir::new("header");
    sim_world(&dir);
    let before = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock");
    let mut cam = Camera::from_mission(&mission(&dir, "t", sim_gray(), 1)).expect("camera");
    let w = waypoint(9, 4, 0);
    let (h, _) = shoot(&mut cam, &w);
    let (h2, _) = shoot(&mut cam, &w);
    assert_eq!(h.version, WIRE_VERSION);
    assert_eq!(h2.sequence, h.sequence + 1);
    assert!(
        h.sequence >= before.as_micros() as u64,
        "sequence starts at the clock in µs"
    );
    assert!(h.timestamp_ns >= before.as_nanos() as u64);
    assert_eq!(h.waypoint_sequence, 9);
    // Departs at 2 s, flies 50 m at 10 m/s and hovers 1 s.
    assert_eq!(h.mission_time_ns, 8_000_000_000);
    assert_eq!((h.x_m, h.y_m, h.altitude_m), (30.0, 40.0, 25.0));
    assert_eq!((h.latitude_deg, h.longitude_deg), (42.39, -72.52));
    assert_eq!((h.cell, h.camera_id), (4, 0));
}

#[test]
fn rgb_output_is_resized_with_the_right_header_stride_and_length() {
    let dir = TempDir::new("rgb");
    let m = mission(
        &dir,
        "t",
        testkit::mission::Camera {
            camera_id: Some(3),
            ..camera("sim", 20, 10, "rgb8")
        },
        1,
    );
    for sub in ["target", "empty"] {
        rgb_png(&dir.join(sub), "a.png", 8, 6, [200, 100, 50]);
    }
    let mut cam = Camera::from_mission(&m).expect("camera");
    assert_eq!(cam.frame_bytes(), 20 * 10 * 3);
    let (h, bytes) = shoot(&mut cam, &waypoint(1, 0, 0));
    assert_eq!((h.width, h.height, h.stride), (20, 10, 60));
    assert_eq!(h.format(), Ok(PixelFormat::Rgb8));
    assert_eq!(h.camera_id, 3);
    assert_eq!(bytes.len(), 600);
    let frame = FrameRef::new(h, &bytes).expect("header fits the bytes");
    assert!(frame.is_packed());
    for px in bytes.chunks(3) {
        assert_eq!(
            px,
            [200, 100, 50],
            "a constant image stays constant when resized"
        );
    }
}

#[test]
fn gray_output_converts_colour_and_keeps_a_same_size_image() {
    let dir = TempDir::new("gray");
    let colour = dir.sub("colour");
    rgb_png(&colour, "red.png", 8, 6, [255, 0, 0]);
    let spec = OutputSpec::new(8, 6, PixelFormat::Gray8).expect("spec");
    let set = FrameSet::load(&colour, spec).expect("load");
    // Rec. 709 luma of pure red: 0.2126 × 255.
    assert!(
        set.pixels(0).iter().all(|&v| v == 54),
        "{:?}",
        set.pixels(0)
    );
    assert_eq!(set.pixels(0).len(), 48);
    let big = OutputSpec::new(3840, 2160, PixelFormat::Rgb8).expect("4K");
    let set = FrameSet::load(&colour, big).expect("load 4K");
    assert_eq!(set.pixels(0).len(), 3840 * 2160 * 3);
}

#[test]
fn non_images_are_skipped_and_an_unreadable_image_is_named() {
    let dir = TempDir::new("files");
    let d = dir.sub("frames");
    gray_png(&d, "b.png", 4, 4, 7);
    gray_png(&d, "a.png", 4, 4, 3);
    std::fs::write(d.join("a.txt"), "0 0.5 0.5 0.1 0.1\n").expect("label");
    std::fs::write(d.join("classes.txt"), "Person\n").expect("classes");
    std::fs::create_dir_all(d.join("sub.png")).expect("a folder named like an image");
    let spec = OutputSpec::new(4, 4, PixelFormat::Gray8).expect("spec");
    let set = FrameSet::load(&d, spec).expect("labels are skipped");
    assert_eq!(set.len(), 2);
    assert_eq!(
        (set.name(0), set.pixels(0)[0]),
        ("a.png", 3),
        "sorted by name"
    );
    assert_eq!((set.name(1), set.pixels(1)[0]), ("b.png", 7));

    std::fs::write(d.join("broken.jpg"), b"not a jpeg at all").expect("write");
    let e = FrameSet::load(&d, spec).expect_err("broken image");
    assert!(matches!(e, CameraError::Image { .. }), "{e:?}");
    assert!(e.to_string().contains("broken.jpg"), "{e}");

    let empty = dir.sub("only-labels");
    std::fs::write(empty.join("x.txt"), "").expect("write");
    let e = FrameSet::load(&empty, spec).expect_err("no images");
    assert!(matches!(e, CameraError::NoImages { .. }), "{e:?}");
    assert!(e.to_string().contains("only-labels"), "{e}");
}

#[test]
fn folder_source_replays_in_name_order_and_wraps() {
    let dir = TempDir::new("folder");
    let m = mission(&dir, "t", camera("folder", 4, 4, "gray8"), 0);
    for (name, v) in [("c.png", 30), ("a.png", 10), ("b.png", 20)] {
        gray_png(&dir.join("folder"), name, 4, 4, v);
    }
    let mut cam = Camera::from_mission(&m).expect("camera");
    let shown: Vec<u8> = [1, 2, 3, 4, 4, 5]
        .into_iter()
        .map(|seq| shoot(&mut cam, &waypoint(seq, 0, 0)).1[0])
        .collect();
    assert_eq!(shown, [10, 20, 30, 10, 10, 20]);
}

#[test]
fn a_wrong_buffer_or_bad_waypoint_is_refused() {
    let dir = TempDir::new("refuse");
    sim_world(&dir);
    let mut cam = Camera::from_mission(&mission(&dir, "t", sim_gray(), 1)).expect("camera");
    let mut short = vec![0u8; cam.frame_bytes() - 1];
    let e = cam
        .capture(&waypoint(1, 0, 0), &mut short)
        .expect_err("short buffer");
    assert!(
        matches!(
            e,
            CameraError::BufferSize {
                got: 47,
                needed: 48
            }
        ),
        "{e:?}"
    );
    let mut buf = vec![0u8; cam.frame_bytes()];
    let mut w = waypoint(1, CELLS, 0);
    let e = cam
        .capture(&w, &mut buf)
        .expect_err("cell outside the grid");
    assert!(e.to_string().contains("outside the grid"), "{e}");
    w.cell = 0;
    w.speed_mps = -1.0;
    let e = cam.capture(&w, &mut buf).expect_err("negative speed");
    assert!(
        matches!(e, CameraError::BadWaypoint { sequence: 1, .. }),
        "{e:?}"
    );
}

#[test]
fn sim_waits_the_scaled_flight_time_and_stops_on_request() {
    let dir = TempDir::new("time");
    sim_world(&dir);
    // 5 s of flight and 1 s of hover at 100 times real time: 60 ms.
    let scaled = testkit::mission::Camera {
        time_scale: Some(100.0),
        ..sim_gray()
    };
    let mut cam = Camera::from_mission(&mission(&dir, "t", scaled, 1)).expect("camera");
    let t = Instant::now();
    shoot(&mut cam, &waypoint(1, 0, 0));
    let flown = t.elapsed();
    assert!(flown >= Duration::from_millis(60), "{flown:?}");
    let t = Instant::now();
    shoot(&mut cam, &waypoint(1, 0, 1));
    assert!(
        t.elapsed() < Duration::from_millis(30),
        "a resent waypoint is not flown again"
    );

    // In real time the flight takes 6 s; a stop request ends it at once.
    let real = testkit::mission::Camera {
        time_scale: Some(1.0),
        ..sim_gray()
    };
    let mut cam = Camera::from_mission(&mission(&dir, "t", real, 1)).expect("camera");
    let stop = Arc::new(AtomicBool::new(false));
    cam.set_stop_flag(stop.clone());
    let setter = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(100));
        stop.store(true, Ordering::SeqCst);
    });
    let mut buf = vec![0u8; cam.frame_bytes()];
    let t = Instant::now();
    let e = cam
        .capture(&waypoint(2, 0, 0), &mut buf)
        .expect_err("stopped");
    assert!(matches!(e, CameraError::Stopped { sequence: 2 }), "{e:?}");
    assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
    setter.join().expect("setter");
}
