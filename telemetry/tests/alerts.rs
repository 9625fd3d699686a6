//! The telemetry stage as a process, between a fake vehicle on iceoryx2 and a zenoh
//! subscriber standing in for the ground: an alert the planner opens on a look whose
//! detection was below the detector's threshold (the posterior check does this) still goes
//! out with that look's detection, its persons, the seen point and a photo with the person's
//! box outlined.

use base64::Engine;
use groundlink::keys::{Topic, key};
use groundlink::session::open_session;
use groundlink::wire::AlertMsg;
use messages::wire::AlertCode;
use messages::{
    AlertEvent, Detection, FrameHeader, MissionStatus, PersonBox, PixelFormat, WIRE_VERSION,
};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use testkit::mission::{Area, Camera, Mission, Telemetry};
use testkit::{Signal, TempDir};
use transport::Link;
use zenoh::Wait;

const PREFIX: &str = "telemetry-test";
const W: u32 = 64;
const H: u32 = 48;

/// The stage's process, stopped (SIGTERM, then SIGKILL) when dropped.
struct Stage(Child);

impl Drop for Stage {
    fn drop(&mut self) {
        let _ = testkit::signal(self.0.id(), Signal::SIGTERM);
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(3) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_owned)
        .unwrap_or_default()
}

/// A mission with a telemetry section listening on `endpoint`.
fn write_mission(dir: &Path, vehicle: &str, endpoint: &str) -> PathBuf {
    let frames = repo().join("data-sample/sar_frames_val");
    let mut m = Mission::new(vehicle);
    m.area = Area::thermal(400.0, 300.0);
    m.camera = Camera::sim(frames.join("person"), frames.join("none"));
    m.detector.model = repo().join("models/sar.onnx");
    m.output_dir = dir.join("out");
    m.telemetry = Some(Telemetry {
        connect: Vec::new(),
        prefix: Some(PREFIX.into()),
        listen: vec![endpoint.to_owned()],
        map_rate_hz: None,
        tls: None,
    });
    let path = dir.join("mission.toml");
    m.write(&path).expect("write the mission");
    path
}

/// A detection of `look` below the threshold, with one person of box centre (20, 16), 10 × 14
/// pixels, standing at (41.5 m E, 52.25 m N).
fn below_threshold(look: u64, frame: u64, cell: u32) -> Detection {
    let mut d = Detection {
        frame_sequence: frame,
        waypoint_sequence: look,
        score: 0.3,
        threshold: 0.5,
        cell,
        positive: 0,
        tile_width: W,
        tile_height: H,
        tiles: 1,
        person_count: 1,
        ..Detection::default()
    };
    d.persons[0] = PersonBox {
        east_m: 41.5,
        north_m: 52.25,
        centre_x_px: 20.0,
        centre_y_px: 16.0,
        width_px: 10.0,
        height_px: 14.0,
        score: 0.3,
        ..PersonBox::default()
    };
    d.set_model_id("test");
    d
}

/// Waits for a message on `rx` that `want` accepts.
fn wait_for<T>(rx: &mpsc::Receiver<Vec<u8>>, want: impl Fn(&[u8]) -> Option<T>) -> T {
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        if let Ok(bytes) = rx.recv_timeout(Duration::from_millis(100)) {
            if let Some(t) = want(&bytes) {
                return t;
            }
        }
    }
    panic!("the awaited message never came");
}

#[test]
fn an_alert_on_a_look_below_the_threshold_goes_out_with_its_detection_and_photo() {
    let dir = TempDir::new("telemetry-alerts");
    let vehicle = format!("telalert{}", std::process::id());
    let endpoint = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let mission = write_mission(dir.path(), &vehicle, &endpoint);
    let _stage = Stage(
        Command::new(env!("CARGO_BIN_EXE_telemetry-stage"))
            .arg("--mission")
            .arg(&mission)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start telemetry-stage"),
    );
    let session = open_session("peer", &[], &[endpoint], None, None).expect("zenoh session");
    let subscribe = |topic: Topic| {
        let (tx, rx) = mpsc::channel();
        let s = session
            .declare_subscriber(key(PREFIX, &vehicle, topic))
            .callback(move |sample| {
                let _ = tx.send(sample.payload().to_bytes().into_owned());
            })
            .wait()
            .expect("subscribe");
        (s, rx)
    };
    let (_status_sub, status_rx) = subscribe(Topic::Status);
    let (_alert_sub, alert_rx) = subscribe(Topic::Alert);

    let link = Link::open(&vehicle, "planner").expect("link");
    let frames = link.frame_outbox((W * H) as usize).expect("frames");
    let detections = link.outbox::<Detection>().expect("detections");
    let alerts = link.outbox::<AlertEvent>().expect("alert events");
    let statuses = link.outbox::<MissionStatus>().expect("statuses");
    // The stage is up and subscribed once a status reaches the ground.
    let t = Instant::now();
    while status_rx.try_recv().is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "telemetry never came up"
        );
        statuses.send(MissionStatus::default()).expect("status");
        std::thread::sleep(Duration::from_millis(100));
    }
    let send_frame = |look: u64, sequence: u64, cell: u32| {
        frames
            .send_with((W * H) as usize, |buf| {
                buf.fill(90);
                Ok::<_, std::convert::Infallible>(FrameHeader {
                    sequence,
                    waypoint_sequence: look,
                    cell,
                    ..FrameHeader::packed(W, H, PixelFormat::Gray8)
                })
            })
            .expect("send a frame")
            .expect("frame written");
    };

    // Look 1: its frame and its detection, below the threshold; telemetry makes no photo.
    send_frame(1, 11, 3);
    detections
        .send(below_threshold(1, 11, 3))
        .expect("detection");
    std::thread::sleep(Duration::from_millis(300));
    // The planner opens an alert on look 1 (its posterior reached the level), then sends the
    // next waypoint, whose frame follows at once.
    let open = AlertEvent {
        look: 1,
        time_s: 7.0,
        version: WIRE_VERSION,
        state: AlertCode::Open as u32,
        cell: 3,
        reserved: 0,
    };
    alerts.send(open).expect("alert event");
    send_frame(2, 12, 4);

    let alert = wait_for(&alert_rx, |b| {
        serde_json::from_slice::<AlertMsg>(b)
            .ok()
            .filter(|a| a.look == 1)
    });
    assert_eq!((alert.score, alert.frame_sequence), (0.3, 11), "{alert:?}");
    assert_eq!(alert.persons.len(), 1);
    let seen = alert.seen.expect("the person's ground point");
    assert_eq!((seen.east_m, seen.north_m), (41.5, 52.25));
    let jpeg = base64::engine::general_purpose::STANDARD
        .decode(alert.jpeg_base64.as_deref().expect("a photo"))
        .expect("base64");
    let img = image::load_from_memory(&jpeg).expect("a JPEG").to_rgb8();
    assert_eq!(img.dimensions(), (W, H));
    // The box spans x 15..25, y 9..23: its left edge is red, the frame elsewhere grey.
    let left = img.get_pixel(15, 16);
    assert!(left[0] > 180 && left[1] < 90, "the box outlined: {left:?}");
    let away = img.get_pixel(50, 40);
    assert!((away[0] as i32 - 90).abs() < 20, "grey elsewhere: {away:?}");
}
