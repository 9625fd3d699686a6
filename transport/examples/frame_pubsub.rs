//! One frame over iceoryx2 shared memory in one process: a camera node publishes a 640×512
//! Gray8 frame written in place into its loan (`FrameOutbox::send_with`), a detector node
//! sleeps on the frame event and receives it without a copy (`FrameInbox`). The vehicle id is
//! derived from the process id, so runs never collide; when both nodes are dropped iceoryx2
//! removes the services, and the example checks no node of its vehicle is left.
//!
//! `cargo run -p transport --example frame_pubsub`

use messages::{FrameHeader, FrameRef, PixelFormat};
use std::time::Duration;
use transport::{Link, live_nodes, service_name};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let vehicle = format!("example-{}", std::process::id());
    let (width, height) = (640, 512);
    let bytes = width as usize * height as usize;
    {
        // Two nodes of one vehicle, as two stage processes would open them.
        let camera = Link::open(&vehicle, "camera")?;
        let detector = Link::open(&vehicle, "detector")?;
        // The receiver first: a topic keeps no history, so only present subscribers get a frame.
        let inbox = detector.frame_inbox()?;
        let outbox = camera.frame_outbox(bytes)?;
        println!(
            "service: {}",
            service_name(&vehicle, transport::FRAMES_TOPIC)
        );

        // The closure fills the loaned shared memory and returns the header to send with it.
        outbox.send_with(bytes, |pixels| {
            for (i, p) in pixels.iter_mut().enumerate() {
                *p = (i % 251) as u8;
            }
            let mut header = FrameHeader::packed(width, height, PixelFormat::Gray8);
            header.sequence = 1;
            Ok::<_, std::convert::Infallible>(header)
        })??; // the outer `?`: iceoryx2 failed; the inner: the closure did
        println!("sent frame 1: {width}x{height} Gray8, {bytes} bytes");

        // Sleep on the event (no polling), then take the frame: header and pixels in shm.
        inbox.wait(Duration::from_secs(2))?;
        let sample = inbox.receive()?.ok_or("no frame arrived within 2 s")?;
        let frame = FrameRef::new(*sample.user_header(), sample.payload())?;
        let ok = frame
            .data()
            .iter()
            .enumerate()
            .all(|(i, p)| *p == (i % 251) as u8);
        println!(
            "received frame {}: {}x{} {}, pixels intact: {ok}",
            frame.header().sequence,
            frame.width(),
            frame.height(),
            frame.format()
        );
        if !ok {
            return Err("pixels changed on the way".into());
        }
        // `sample`, the ports and the nodes are dropped here, in that order.
    }
    let left = live_nodes(&vehicle)?;
    println!("nodes of {vehicle} left: {}", left.len());
    if !left.is_empty() {
        return Err(format!("nodes left behind: {left:?}").into());
    }
    Ok(())
}
