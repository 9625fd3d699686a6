//! How fast the live GStreamer source gives frames, through the real path: `GstSource::new`
//! and `FrameSource::capture` into a buffer of the frame's size, as the camera stage does.
//!
//! `cargo run --release -p camera --example pipeline_rate -- [--width W --height H
//! --format gray8|rgb8 --frames N --pipeline '...' --live]`
//!
//! Without `--pipeline` it runs the standard cases: `videotestsrc` (not live: the pipeline
//! waits for the camera, so captures back to back measure the pipeline's throughput) at
//! 640×512 gray8 and 1920×1080 rgb8, the same with a camera-like 1280×720 YUY2 input that
//! must be converted and scaled, and a live 30 fps `videotestsrc` at 640×512 gray8, whose
//! latency is the time from the call to the first frame captured after it (called at random
//! moments, as waypoint arrivals are: about half a frame interval on average, at most one).
//! Each line: captures per second (back to back) and the per-capture latency p50 / p99.

use camera::source::{FlightWatch, FrameSource, GstSource, OutputSpec};
use clap::Parser;
use messages::{PixelFormat, WIRE_VERSION, Waypoint};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// Command line.
#[derive(Debug, Parser)]
#[command(about = "Frames per second and capture latency of the camera's GStreamer source")]
struct Args {
    /// Output width (with --pipeline).
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Output height (with --pipeline).
    #[arg(long, default_value_t = 512)]
    height: u32,
    /// Output format, gray8 or rgb8 (with --pipeline).
    #[arg(long, default_value = "gray8")]
    format: String,
    /// Captures per case.
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// One pipeline to measure (gst-launch-1.0 syntax up to the raw video) instead of the
    /// standard cases.
    #[arg(long)]
    pipeline: Option<String>,
    /// With --pipeline: call at random moments (a live source's latency) instead of back to
    /// back.
    #[arg(long)]
    live: bool,
}

/// One case's result.
struct Rate {
    fps: f64,
    p50_ms: f64,
    p99_ms: f64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    anyhow::ensure!(args.frames > 0, "--frames must be at least 1");
    let format = match args.format.as_str() {
        "gray8" => PixelFormat::Gray8,
        "rgb8" => PixelFormat::Rgb8,
        other => anyhow::bail!("--format {other}: use gray8 or rgb8"),
    };
    let cases: Vec<(String, OutputSpec, bool)> = match &args.pipeline {
        Some(p) => vec![(
            p.clone(),
            OutputSpec::new(args.width, args.height, format)?,
            args.live,
        )],
        None => {
            let gray = OutputSpec::new(640, 512, PixelFormat::Gray8)?;
            let rgb = OutputSpec::new(1920, 1080, PixelFormat::Rgb8)?;
            let yuy2 = "videotestsrc ! video/x-raw,format=YUY2,width=1280,height=720";
            vec![
                ("videotestsrc".into(), gray, false),
                ("videotestsrc".into(), rgb, false),
                (yuy2.into(), gray, false),
                (yuy2.into(), rgb, false),
                (
                    "videotestsrc is-live=true ! video/x-raw,framerate=30/1".into(),
                    gray,
                    true,
                ),
            ]
        }
    };
    println!(
        "{} cores; {} captures per case",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        args.frames
    );
    for (pipeline, spec, live) in cases {
        let r = measure(&pipeline, spec, args.frames, live)?;
        println!(
            "{:>4}x{:<4} {:<5} {:>7.1} captures/s  latency p50 {:>6.2} ms  p99 {:>6.2} ms  {}{pipeline}",
            spec.width,
            spec.height,
            spec.format.to_string(),
            r.fps,
            r.p50_ms,
            r.p99_ms,
            if live { "(random call times) " } else { "" },
        );
    }
    Ok(())
}

/// Captures `frames` frames of `pipeline` at `spec`; with `random_calls`, after a random
/// pause of 0..40 ms each (the rate is then that of the calls, not of the pipeline).
fn measure(
    pipeline: &str,
    spec: OutputSpec,
    frames: usize,
    random_calls: bool,
) -> anyhow::Result<Rate> {
    let mut source = GstSource::new(pipeline, spec)?;
    let mut out = vec![0u8; spec.frame_bytes()];
    let stop = AtomicBool::new(false);
    let mut watch = FlightWatch {
        stop: &stop,
        alive: &mut || {},
    };
    let waypoint = Waypoint {
        version: WIRE_VERSION,
        speed_mps: 1.0,
        ..Waypoint::default()
    };
    // Warm-up: caps negotiated, buffers allocated.
    for _ in 0..3 {
        source.capture(&waypoint, &mut out, &mut watch)?;
    }
    let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut latencies = Vec::with_capacity(frames);
    let started = Instant::now();
    for _ in 0..frames {
        if random_calls {
            // xorshift: a pause of 0..40 ms, so the call falls anywhere in a frame interval.
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            std::thread::sleep(Duration::from_micros(seed % 40_000));
        }
        let t = Instant::now();
        source.capture(&waypoint, &mut out, &mut watch)?;
        latencies.push(t.elapsed());
    }
    let total = started.elapsed();
    latencies.sort_unstable();
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    Ok(Rate {
        fps: frames as f64 / total.as_secs_f64(),
        p50_ms: at(0.50).as_secs_f64() * 1e3,
        p99_ms: at(0.99).as_secs_f64() * 1e3,
    })
}
