//! The live GStreamer source: exact pixels after conversion, a JPEG against the `image`
//! crate, frames captured after the call, start and stream errors, the stop flag, and the
//! mission's `gstreamer` camera end to end through `Camera`.

mod common;

use camera::source::gstreamer::FRAME_TIMEOUT;
use camera::source::{FlightWatch, FrameSet, FrameSource, GstSource, OutputSpec, Shot};
use camera::{Camera, CameraError, check_frames};
use common::{TempDir, mission, waypoint};
use messages::PixelFormat;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use testkit::mission::Camera as CameraTable;

/// A JPEG of the sample with an odd width (297 × 170), so that GStreamer's rows, padded to 4
/// bytes (300 gray, 892 RGB), differ from the output's tightly packed ones.
const JPEG: &str = "data-sample/fire/fire/kunge_7ef5157ad3bb.jpg";

fn jpeg() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(JPEG)
}

fn spec(width: u32, height: u32, format: PixelFormat) -> OutputSpec {
    OutputSpec::new(width, height, format).expect("output spec")
}

fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("after 1970")
        .as_nanos() as u64
}

/// One capture with a stop flag that is never set.
fn shoot(source: &mut GstSource) -> (Shot, Vec<u8>) {
    let mut out = vec![0u8; source.spec().frame_bytes()];
    let stop = AtomicBool::new(false);
    let mut watch = FlightWatch {
        stop: &stop,
        alive: &mut || {},
    };
    let shot = source
        .capture(&waypoint(1, 0, 0), &mut out, &mut watch)
        .expect("capture");
    (shot, out)
}

/// The message of a [`CameraError::Config`]; panics on another result.
fn config_message<T: std::fmt::Debug>(r: Result<T, CameraError>) -> String {
    match r {
        Err(CameraError::Config(m)) => m,
        other => panic!("expected a configuration error, got {other:?}"),
    }
}

/// A mission whose camera is the GStreamer `pipeline`, `width × height` of `format`.
fn gst_mission(
    dir: &TempDir,
    pipeline: &str,
    width: u32,
    height: u32,
    format: &str,
) -> mission::MissionFile {
    let table = CameraTable {
        width,
        height,
        format: format.into(),
        ..CameraTable::gstreamer(pipeline)
    };
    mission(dir, "gst", table, 1)
}

/// videotestsrc paints in limited-range YUV and GRAY8 is its Y copied as it is, so white is
/// 235 and black 16 in gray (a full-range source such as a JPEG gives 0..=255: see the JPEG
/// test); in RGB, white is 255 and a solid colour is exactly the colour asked for.
#[test]
fn test_patterns_give_exact_pixel_values_in_gray_and_full_hd_rgb() {
    for (pattern, value) in [("white", 235), ("black", 16)] {
        let mut source = GstSource::new(
            &format!("videotestsrc pattern={pattern}"),
            spec(64, 48, PixelFormat::Gray8),
        )
        .expect("test pattern");
        assert!(!source.is_live());
        let (shot, gray) = shoot(&mut source);
        let wrong = gray.iter().position(|&v| v != value);
        assert_eq!(wrong, None, "{pattern}: first pixel that is not {value}");
        assert_eq!(shot.label, "gstreamer/1");
        assert!(shot.captured_unix_ns.is_some());
    }

    // 0xAARRGGBB; 1920 × 1080 RGB is 6 220 800 bytes.
    for (pipeline, rgb) in [
        (
            "videotestsrc pattern=solid-color foreground-color=0xff2060a0",
            [0x20, 0x60, 0xa0],
        ),
        ("videotestsrc pattern=white", [255, 255, 255]),
    ] {
        let mut source =
            GstSource::new(pipeline, spec(1920, 1080, PixelFormat::Rgb8)).expect("RGB source");
        let (_, frame) = shoot(&mut source);
        assert_eq!(frame.len(), 1920 * 1080 * 3);
        let wrong = frame.chunks_exact(3).position(|p| p != rgb);
        assert_eq!(wrong, None, "{pipeline}: first pixel that is not {rgb:?}");
    }
}

/// GStreamer decodes the JPEG (libjpeg-turbo) to I420 and videoconvert turns that into the
/// output; `FrameSet` decodes it with the `image` crate to RGB and, for gray, takes the
/// luma of that RGB with the BT.709 weights. Same size, so no scaling on either side. The
/// differences: gray from GStreamer is the JPEG's own Y (BT.601 weights, computed by the
/// encoder before chroma subsampling), against BT.709 luma of RGB that went through 4:2:0
/// chroma; RGB differs by each decoder's chroma upsampling (libjpeg-turbo's fancy upsampling
/// inside `image` vs videoconvert's from I420) and IDCT rounding. Both are largest at sharp
/// colour edges, so the bound is on the mean and on the 99th percentile, with a loose
/// maximum. Measured: gray mean 1.3, p99 6, max 11; RGB mean 1.8, p99 9, max 41; scaled gray
/// mean 2.7, p99 22, max 56. A stride mistake (rows shifted by 3 bytes more each row) or a
/// letterbox gives means of tens.
#[test]
fn a_jpeg_file_matches_the_image_crate_converted_as_frame_set_does() {
    let dir = TempDir::new("gst-jpeg");
    let folder = dir.sub("one");
    std::fs::copy(jpeg(), folder.join("frame.jpg")).expect("copy the sample JPEG");
    let pipeline = format!(
        "filesrc location={} ! decodebin ! imagefreeze",
        jpeg().display()
    );
    // (format, width, height, mean, 99th percentile and largest difference allowed)
    let cases = [
        (PixelFormat::Gray8, 297, 170, 2.5, 10, 24),
        (PixelFormat::Rgb8, 297, 170, 3.0, 16, 80),
        // Scaled, and to another aspect ratio: both stretch the whole picture (a letterbox
        // would differ by a mean of 30 and more); the two bilinear scalers differ at edges.
        (PixelFormat::Gray8, 640, 512, 4.0, 32, 96),
    ];
    for (format, width, height, mean_max, p99_max, max_max) in cases {
        let spec = spec(width, height, format);
        let expected = FrameSet::load(&folder, spec).expect("decode with the image crate");
        let mut source = GstSource::new(&pipeline, spec).expect("JPEG pipeline");
        let (_, got) = shoot(&mut source);
        let want = expected.pixels(0);
        assert_eq!(got.len(), want.len());
        let mut diffs: Vec<u8> = got.iter().zip(want).map(|(a, b)| a.abs_diff(*b)).collect();
        let mean = diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / diffs.len() as f64;
        diffs.sort_unstable();
        let p99 = diffs[diffs.len() * 99 / 100];
        let max = diffs[diffs.len() - 1];
        let case = format!("{format} {width}x{height}");
        eprintln!("{case}: mean |diff| {mean:.2}, p99 {p99}, max {max}");
        assert!(
            mean <= mean_max,
            "{case}: mean difference {mean:.2} > {mean_max}"
        );
        assert!(p99 <= p99_max, "{case}: 99th percentile {p99} > {p99_max}");
        assert!(
            max <= max_max,
            "{case}: largest difference {max} > {max_max}"
        );
    }
}

#[test]
fn a_capture_takes_a_frame_captured_after_the_call_not_the_queued_one() {
    // Live at 5 fps: while the test sleeps a frame waits in the sink, up to 200 ms old.
    let mut source = GstSource::new(
        "videotestsrc is-live=true pattern=ball ! video/x-raw,framerate=5/1",
        spec(160, 120, PixelFormat::Gray8),
    )
    .expect("live source");
    assert!(source.is_live());
    let mut previous = 0;
    for round in 0..3 {
        std::thread::sleep(Duration::from_millis(450));
        let called = unix_now_ns();
        let (shot, _) = shoot(&mut source);
        let returned = unix_now_ns();
        let captured = shot.captured_unix_ns.expect("a live frame's capture time");
        // 1 ms for the clock conversion (it is good to microseconds).
        assert!(
            captured + 1_000_000 >= called,
            "round {round}: frame captured {} ms before the call",
            (called - captured) as f64 * 1e-6
        );
        assert!(
            captured <= returned + 1_000_000,
            "round {round}: captured after the return"
        );
        assert!(
            captured > previous,
            "round {round}: capture times do not increase"
        );
        previous = captured;
    }
}

#[test]
fn the_frame_header_carries_the_capture_time_of_a_gstreamer_mission() {
    let dir = TempDir::new("gst-mission");
    let m = gst_mission(
        &dir,
        "videotestsrc is-live=true pattern=white ! video/x-raw,framerate=20/1",
        32,
        24,
        "gray8",
    );
    let mut cam = Camera::from_mission(&m).expect("gstreamer camera");
    let mut out = vec![0u8; cam.frame_bytes()];
    let called = unix_now_ns();
    let h = cam.capture(&waypoint(3, 0, 0), &mut out).expect("capture");
    let returned = unix_now_ns();
    assert!(out.iter().all(|&v| v == 235));
    assert!(h.timestamp_ns + 1_000_000 >= called && h.timestamp_ns <= returned);
    assert_eq!((h.width, h.height, h.waypoint_sequence), (32, 24, 3));
    // It does not fly: the mission time is the waypoint's arrival (2 s + 5 s + 1 s).
    assert_eq!(h.mission_time_ns, 8_000_000_000);
    assert_eq!(cam.last_label(), "gstreamer/1");
    assert_eq!(check_frames(&m).expect("check a good pipeline"), 2);
}

#[test]
fn bad_pipelines_are_configuration_errors_naming_the_pipeline() {
    let missing = "filesrc location=/nonexistent/frame.jpg ! decodebin";
    let cases = [
        ("nosuchelement_for_the_camera_test", "no element"),
        ("videotestsrc ! ! videoconvert", "does not parse"),
        (missing, "cannot start"),
    ];
    let dir = TempDir::new("gst-bad");
    for (pipeline, why) in cases {
        let e = config_message(GstSource::new(pipeline, spec(64, 48, PixelFormat::Gray8)));
        assert!(e.contains(pipeline), "{e}");
        assert!(e.to_lowercase().contains(why), "{pipeline}: {e}");
        let m = gst_mission(&dir, pipeline, 64, 48, "gray8");
        let e = config_message(check_frames(&m));
        assert!(e.contains(pipeline), "check_frames: {e}");
        let e = config_message(Camera::from_mission(&m));
        assert!(e.contains(pipeline), "from_mission: {e}");
    }
    let e = config_message(GstSource::new(missing, spec(64, 48, PixelFormat::Gray8)));
    assert!(
        e.contains("/nonexistent/frame.jpg"),
        "GStreamer's message: {e}"
    );
}

#[test]
fn a_still_image_without_imagefreeze_ends_with_a_clear_error() {
    let pipeline = format!("filesrc location={} ! decodebin", jpeg().display());
    let mut source = GstSource::new(&pipeline, spec(64, 48, PixelFormat::Gray8)).expect("starts");
    let mut out = vec![0u8; source.spec().frame_bytes()];
    let stop = AtomicBool::new(false);
    let mut watch = FlightWatch {
        stop: &stop,
        alive: &mut || {},
    };
    let started = Instant::now();
    // The one frame is stale when it was decoded before the capture asked (and is not taken),
    // fresh when the capture came first (a loaded machine): then the next capture meets the end.
    let e = match source.capture(&waypoint(1, 0, 0), &mut out, &mut watch) {
        Err(e) => e,
        Ok(_) => source
            .capture(&waypoint(2, 0, 0), &mut out, &mut watch)
            .expect_err("one frame, then the end"),
    };
    assert!(matches!(e, CameraError::Stream { .. }), "{e:?}");
    let e = e.to_string();
    assert!(
        e.contains("stream ended") && e.contains("imagefreeze"),
        "{e}"
    );
    assert!(
        started.elapsed() < FRAME_TIMEOUT,
        "the end of stream waited for the timeout"
    );
    let dir = TempDir::new("gst-eos");
    let e = config_message(check_frames(&gst_mission(&dir, &pipeline, 64, 48, "gray8")));
    assert!(e.contains("imagefreeze") && e.contains(&pipeline), "{e}");
}

#[test]
fn the_stop_flag_ends_a_capture_that_waits_on_a_source_that_does_not_produce() {
    // One frame every 10 s: the first comes at once, the next long after the test.
    let mut source = GstSource::new(
        "videotestsrc is-live=true ! video/x-raw,framerate=1/10",
        spec(64, 48, PixelFormat::Gray8),
    )
    .expect("slow live source");
    let stop = Arc::new(AtomicBool::new(false));
    let setter = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            stop.store(true, Ordering::SeqCst);
        })
    };
    let mut beats: Vec<Instant> = Vec::new();
    let mut alive = || beats.push(Instant::now());
    let mut watch = FlightWatch {
        stop: &stop,
        alive: &mut alive,
    };
    let mut out = vec![0u8; source.spec().frame_bytes()];
    let started = Instant::now();
    let r = source.capture(&waypoint(9, 0, 0), &mut out, &mut watch);
    let took = started.elapsed();
    setter.join().expect("setter thread");
    assert!(
        matches!(r, Err(CameraError::Stopped { sequence: 9 })),
        "{r:?}"
    );
    assert!(took < Duration::from_secs(2), "stopping took {took:?}");
    assert!(
        beats.len() >= 4,
        "{} signs of life in {took:?}",
        beats.len()
    );
    let longest = beats
        .windows(2)
        .map(|w| w[1] - w[0])
        .max()
        .unwrap_or_default();
    // 50 ms asked; slack for a loaded 2-core CI machine.
    assert!(
        longest < Duration::from_millis(100),
        "{longest:?} between signs of life"
    );
}

#[test]
fn a_source_that_does_not_produce_times_out_naming_the_pipeline() {
    let pipeline = "videotestsrc is-live=true ! video/x-raw,framerate=1/10";
    let mut source = GstSource::new(pipeline, spec(64, 48, PixelFormat::Gray8)).expect("starts");
    let mut out = vec![0u8; source.spec().frame_bytes()];
    let stop = AtomicBool::new(false);
    let mut watch = FlightWatch {
        stop: &stop,
        alive: &mut || {},
    };
    let started = Instant::now();
    let e = source
        .capture(&waypoint(4, 0, 0), &mut out, &mut watch)
        .expect_err("no frame within the timeout");
    let took = started.elapsed();
    assert!(
        took >= FRAME_TIMEOUT && took < FRAME_TIMEOUT + Duration::from_secs(2),
        "{took:?}"
    );
    assert!(matches!(e, CameraError::Stream { .. }), "{e:?}");
    let e = e.to_string();
    assert!(e.contains(pipeline) && e.contains("no frame"), "{e}");
}

#[test]
fn with_an_autopilot_the_sim_source_does_not_fly_itself() {
    let dir = TempDir::new("gst-autopilot");
    common::sim_world(&dir);
    let mut m = testkit::mission::Mission::new("ap");
    m.world.seed = Some(1);
    m.area.origin = Some((42.39, -72.52));
    m.camera = CameraTable {
        time_scale: Some(1.0),
        ..common::sim_gray()
    };
    m.autopilot = Some(testkit::mission::Autopilot::at("udpin:127.0.0.1:14550"));
    m.set_stage(testkit::mission::Stage::new("autopilot", "autopilot-stage"));
    std::fs::write(dir.join("m.onnx"), b"x").expect("model");
    std::fs::write(dir.join("m.json"), b"{}").expect("card");
    let path = dir.join("mission.toml");
    m.write(&path).expect("write mission file");
    let file = mission::MissionFile::load(&path).expect("valid mission with an autopilot");
    let mut cam = Camera::from_mission(&file).expect("sim camera");
    let mut out = vec![0u8; cam.frame_bytes()];
    let started = Instant::now();
    // 50 m at 10 m/s and 1 s of hover: 6 s at time scale 1, were the camera to fly.
    let h = cam.capture(&waypoint(1, 5, 0), &mut out).expect("capture");
    assert!(
        started.elapsed() < Duration::from_secs(1),
        "{:?}",
        started.elapsed()
    );
    assert_eq!(h.mission_time_ns, 8_000_000_000);
}
