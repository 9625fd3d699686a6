//! The messages every stage agrees on, as a newcomer first meets them: a frame header and the
//! pixels it describes, a detection, the fixed sizes that make them safe in shared memory, and
//! the checks a receiver runs (wire version, pixel format, buffer size, vehicle id).
//!
//! `cargo run -p messages --example frame_header`

use messages::{
    Detection, FrameHeader, FrameRef, PixelFormat, WIRE_VERSION, Waypoint, validate_vehicle_id,
};
use std::mem::{align_of, size_of};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // A 640×512 thermal frame: the header says size, stride and format; the pixels follow.
    let mut header = FrameHeader::packed(640, 512, PixelFormat::Gray8);
    header.sequence = 1;
    header.cell = 42;
    let pixels = vec![0u8; header.required_len()?];
    let frame = FrameRef::new(header, &pixels)?;
    println!(
        "frame: {}x{} {}, stride {} bytes, {} pixel bytes, packed: {}",
        frame.width(),
        frame.height(),
        frame.format(),
        frame.stride(),
        frame.data().len(),
        frame.is_packed()
    );

    // Fixed-size #[repr(C)] types: no pointers, no padding, the same bytes in every process.
    println!(
        "sizes: FrameHeader {} bytes (align {}), Detection {} bytes, Waypoint {} bytes",
        size_of::<FrameHeader>(),
        align_of::<FrameHeader>(),
        size_of::<Detection>(),
        size_of::<Waypoint>()
    );

    // A receiver refuses a message of another wire version.
    let mut future = header;
    future.version = WIRE_VERSION + 1;
    for h in [header, future] {
        let verdict = if h.version == WIRE_VERSION {
            "accepted"
        } else {
            "refused"
        };
        println!(
            "wire version {} (we speak {WIRE_VERSION}): {verdict}",
            h.version
        );
    }

    // Bad headers are errors with a reason, never undefined behaviour.
    let mut odd = header;
    odd.pixel_format = 99;
    if let Err(e) = odd.format() {
        println!("bad format: {e}");
    }
    if let Err(e) = FrameRef::new(header, &pixels[..1000]) {
        println!("short buffer: {e}");
    }

    // The detector's answer for that frame.
    let mut detection = Detection {
        frame_sequence: header.sequence,
        cell: header.cell,
        score: 0.93,
        threshold: 0.9,
        positive: 1,
        ..Detection::default()
    };
    detection.set_model_id("sar");
    println!(
        "detection: cell {}, score {:.2} vs threshold {:.2}, positive: {}, model {:?}, version {}",
        detection.cell,
        detection.score,
        detection.threshold,
        detection.is_positive(),
        detection.model_id(),
        detection.version
    );

    // A vehicle id names the shared-memory services, so it is checked too.
    for id in ["uav1", "uav 1/x"] {
        match validate_vehicle_id(id) {
            Ok(()) => println!("vehicle id {id:?}: ok"),
            Err(e) => println!("vehicle id {id:?}: {e}"),
        }
    }
    Ok(())
}
