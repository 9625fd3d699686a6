//! The shipped thermal model (`models/sar.onnx` and its card `models/sar.json`) on one real
//! 640×512 HIT-UAV validation frame with a person in it (`data-sample/sar_frames_val/person`;
//! give another image as the argument: the card's e_d says about 4 in 10 such frames are missed),
//! classified as the detector stage does: overlapping 256×256 tiles at native resolution in one
//! batch, answered by the tile with the highest target probability and compared with the
//! card's threshold.
//!
//! Needs ONNX Runtime: run `. scripts/setup.sh` first (or set `ORT_DYLIB_PATH`); without it the
//! example says so and exits with status 2.
//!
//! `cargo run -p detector --example classify_frame [-- IMAGE]`

use detector::dataset::OwnedImage;
use detector::{Detector, DetectorOptions, runtime, tiling};
use std::path::{Path, PathBuf};

fn main() -> anyhow::Result<()> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let repo = manifest.parent().unwrap_or(manifest);
    let image = std::env::args().nth(1).map_or_else(
        || repo.join("data-sample/sar_frames_val/person/1_110_30_0_02536.jpg"),
        PathBuf::from,
    );
    match runtime::find_library() {
        Ok(lib) => println!("ONNX Runtime: {}", lib.display()),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
    let options = DetectorOptions {
        threads: Some(2),
        ..DetectorOptions::default()
    };
    let mut det = Detector::load_with(&repo.join("models/sar.onnx"), &options)?;
    let card = det.card();
    println!(
        "model {}: classes {:?}, threshold {}",
        card.name,
        card.classes,
        card.threshold()
    );

    let img = OwnedImage::open(&image)?;
    let frame = img.frame()?;
    let verdict = det.classify_frame(&frame, tiling::DEFAULT_OVERLAP)?;
    let t = verdict.tile;
    println!(
        "{}: {}x{} {}, {} tiles; best tile at ({}, {}) {}x{}",
        image.display(),
        frame.width(),
        frame.height(),
        frame.format(),
        verdict.tiles,
        t.x,
        t.y,
        t.width,
        t.height
    );
    println!(
        "score {:.3} (threshold {:.2}): {}",
        verdict.score,
        verdict.threshold,
        if verdict.positive {
            "TARGET"
        } else {
            "nothing"
        }
    );
    Ok(())
}
