//! A camera without any IPC: a folder of real thermal frames (`data-sample/sar_frames_val/person`)
//! decoded once and converted to the output size and format (`FrameSet`), replayed one image
//! per waypoint (`FolderSource`), and `Camera::capture` writing one frame into a plain buffer,
//! as it writes into an iceoryx2 loan in flight, with the header every frame carries.
//!
//! `cargo run -p camera --example folder_frame [-- FOLDER]`

use camera::Camera;
use camera::source::{FolderSource, FrameSet, OutputSpec};
use messages::{FrameRef, PixelFormat, WIRE_VERSION, Waypoint};
use std::path::{Path, PathBuf};

fn main() -> anyhow::Result<()> {
    let dir = std::env::args().nth(1).map_or_else(
        || repo().join("data-sample/sar_frames_val/person"),
        PathBuf::from,
    );
    // Every frame comes out 640×512 Gray8, whatever size and format the files have.
    let spec = OutputSpec::new(640, 512, PixelFormat::Gray8)?;
    let frames = FrameSet::load(&dir, spec)?;
    println!("{}: {} images", dir.display(), frames.len());
    let mut camera = Camera::new(Box::new(FolderSource::new(frames)), 1);

    // The waypoint the planner would send: fly 100 m east at 20 m/s, hover 3 s, photograph.
    let waypoint = Waypoint {
        sequence: 1,
        x_m: 100.0,
        altitude_m: 60.0,
        latitude_deg: f64::NAN,
        longitude_deg: f64::NAN,
        speed_mps: 20.0,
        hover_s: 3.0,
        cell: 3,
        version: WIRE_VERSION,
        ..Waypoint::default()
    };
    let mut buffer = vec![0u8; camera.frame_bytes()];
    let header = camera.capture(&waypoint, &mut buffer)?;
    let frame = FrameRef::new(header, &buffer)?;
    let mean = frame.data().iter().map(|&p| f64::from(p)).sum::<f64>() / buffer.len() as f64;
    println!(
        "frame {} of waypoint {}: {}x{} {}, {} bytes, image {}, mean gray {mean:.1}",
        header.sequence,
        header.waypoint_sequence,
        frame.width(),
        frame.height(),
        frame.format(),
        frame.data().len(),
        camera.last_label()
    );
    println!(
        "taken over cell {} at ({} m, {} m, {} m), mission time {:.1} s",
        header.cell,
        header.x_m,
        header.y_m,
        header.altitude_m,
        header.mission_time_ns as f64 * 1e-9
    );

    // A waypoint of another wire version is refused with the reason.
    let old = Waypoint {
        version: WIRE_VERSION + 1,
        ..waypoint
    };
    if let Err(e) = camera.capture(&old, &mut buffer) {
        println!("refused: {e}");
    }
    Ok(())
}

/// The workspace root (the folder above this crate).
fn repo() -> &'static Path {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest)
}
