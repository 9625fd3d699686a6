//! Whole-frame tiling on the shipped `sar` model (through ONNX Runtime) and the `data-sample/`
//! tiles. Needs the runtime library: run `. scripts/setup.sh` first.

use detector::dataset::OwnedImage;
use detector::tiling::{Tile, tile_plan, tile_view};
use detector::{Detector, DetectorOptions, MAX_BATCH};
use messages::{FrameHeader, FrameRef, PixelFormat};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("crate lies in the workspace")
        .to_path_buf()
}

fn sar() -> Detector {
    Detector::load_with(
        &repo().join("models/sar.onnx"),
        &DetectorOptions {
            card: None,
            threads: Some(2),
        },
    )
    .expect("load the sar model")
}

/// The sample's 256×256 gray tiles of one class, sorted by name.
fn tiles(class: &str) -> Vec<OwnedImage> {
    let dir = repo().join("data-sample/sar").join(class);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("list data-sample")
        .map(|e| e.expect("entry").path())
        .collect();
    files.sort();
    files
        .iter()
        .map(|p| OwnedImage::open(p).expect("decode"))
        .inspect(|i| {
            assert_eq!(
                (i.width, i.height, i.format),
                (256, 256, PixelFormat::Gray8)
            )
        })
        .collect()
}

/// A `w × h` Gray8 frame of a 256×256 tile mirrored at its edges (no seams).
fn mirrored_background(tile: &OwnedImage, w: usize, h: usize) -> Vec<u8> {
    let fold = |v: usize| {
        let m = v % 512;
        if m < 256 { m } else { 511 - m }
    };
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = tile.pixels[fold(y) * 256 + fold(x)];
        }
    }
    out
}

fn paste(frame: &mut [u8], frame_w: usize, tile: &OwnedImage, x0: usize, y0: usize) {
    for y in 0..256 {
        frame[(y0 + y) * frame_w + x0..][..256].copy_from_slice(&tile.pixels[y * 256..][..256]);
    }
}

/// Picks, in name order, the first person tile the model calls person with probability
/// ≥ 0.9 and the first spare tile with person probability ≤ 0.05: the test is about tiling,
/// so it starts from tiles the model itself classifies clearly.
fn clear_tiles(det: &mut Detector) -> (OwnedImage, OwnedImage) {
    let mut score = |img: &OwnedImage| {
        let c = det
            .classify(&img.frame().expect("frame"))
            .expect("classify");
        det.target_score(&c.probabilities)
    };
    let person = tiles("person")
        .into_iter()
        .find(|t| score(t) >= 0.9)
        .expect("a clear person tile in the sample");
    let spare = tiles("spare")
        .into_iter()
        .find(|t| score(t) <= 0.05)
        .expect("a clear spare tile in the sample");
    (person, spare)
}

#[test]
fn the_shipped_sar_model_takes_a_whole_frame_in_one_batch() {
    let det = sar();
    // The export has a dynamic batch dimension, so 9 tiles go in one run.
    assert_eq!(det.max_batch(), MAX_BATCH);
    assert!(det.tile_plan(640, 512, 0.25).expect("plan").len() <= det.max_batch());
}

#[test]
fn a_pasted_person_is_found_in_the_tile_that_covers_it() {
    let mut det = sar();
    let (person, spare) = clear_tiles(&mut det);
    let (w, h) = (640usize, 512usize);
    let background = mirrored_background(&spare, w, h);
    let empty = det
        .classify_frame(
            &FrameRef::packed(w as u32, h as u32, PixelFormat::Gray8, &background).expect("frame"),
            0.25,
        )
        .expect("classify empty frame");
    assert_eq!(empty.tiles, 9);
    assert!(
        !empty.positive,
        "background alone scored {:.3}",
        empty.score
    );
    // On the tile grid (centre tile, bottom-right tile) and off it.
    for (x0, y0) in [(192usize, 128usize), (384, 256), (100, 40)] {
        let mut frame = background.clone();
        paste(&mut frame, w, &person, x0, y0);
        let f = FrameRef::packed(w as u32, h as u32, PixelFormat::Gray8, &frame).expect("frame");
        let v = det.classify_frame(&f, 0.25).expect("classify");
        eprintln!(
            "person at ({x0}, {y0}): best tile {:?} score {:.3}; empty frame {:.3}",
            v.tile, v.score, empty.score
        );
        assert!(v.score > empty.score, "{v:?} vs {empty:?}");
        // Person is the tile's most probable class; whether that is reported depends on the
        // card's operating threshold (chosen by the study, 0.9 for the shipped card).
        assert!(v.class_index == 0 && v.score > 0.5, "{v:?}");
        assert_eq!(v.positive, v.score >= v.threshold, "{v:?}");
        // The best tile overlaps the pasted one (where in the 256×256 tile the person stands
        // is not recorded, so off the grid any overlapping tile may hold all of them).
        let ox = (v.tile.x + 256)
            .min(x0 as u32 + 256)
            .saturating_sub(v.tile.x.max(x0 as u32));
        let oy = (v.tile.y + 256)
            .min(y0 as u32 + 256)
            .saturating_sub(v.tile.y.max(y0 as u32));
        assert!(
            ox * oy > 0,
            "best tile {:?} for a paste at ({x0}, {y0})",
            v.tile
        );
        if (x0, y0) != (100, 40) {
            // Pasted exactly on a grid tile: that tile is the best.
            assert_eq!((v.tile.x, v.tile.y), (x0 as u32, y0 as u32));
        }
    }
}

/// Copies `tile` out of `frame` into a packed buffer.
fn crop(frame: &FrameRef<'_>, tile: &Tile) -> Vec<u8> {
    let bpp = frame.format().bytes_per_pixel();
    let row = tile.width as usize * bpp;
    let mut out = Vec::with_capacity(row * tile.height as usize);
    for y in tile.y as usize..(tile.y + tile.height) as usize {
        let start = y * frame.stride() + tile.x as usize * bpp;
        out.extend_from_slice(&frame.data()[start..start + row]);
    }
    out
}

fn assert_batch_equals_single_runs(det: &mut Detector, frame: &FrameRef<'_>, overlap: f64) {
    let plan = det
        .tile_plan(frame.width(), frame.height(), overlap)
        .expect("plan");
    let batch = det.classify_tiles(frame, &plan).expect("batch");
    assert_eq!(batch.len(), plan.len());
    let mut best = (0usize, f32::NEG_INFINITY);
    for (k, (tile, b)) in plan.iter().zip(&batch).enumerate() {
        let px = crop(frame, tile);
        let single = det
            .classify(
                &FrameRef::packed(tile.width, tile.height, frame.format(), &px).expect("crop"),
            )
            .expect("classify crop");
        for (a, s) in b.probabilities.iter().zip(&single.probabilities) {
            assert!((a - s).abs() < 1e-4, "tile {tile:?}: {b:?} vs {single:?}");
        }
        assert_eq!(b.class_index, single.class_index);
        let s = det.target_score(&single.probabilities);
        if s > best.1 {
            best = (k, s);
        }
    }
    let v = det.classify_frame(frame, overlap).expect("classify_frame");
    assert_eq!(v.tiles, plan.len());
    assert_eq!(v.tile, plan[best.0]);
    assert!((v.score - best.1).abs() < 1e-4);
}

#[test]
fn batched_tiles_equal_single_runs_on_each_crop() {
    let mut det = sar();
    let (person, spare) = clear_tiles(&mut det);
    let mut px = mirrored_background(&spare, 640, 512);
    paste(&mut px, 640, &person, 300, 200);
    // Packed, and with a row gap (the views then skip the gap).
    let packed = FrameRef::packed(640, 512, PixelFormat::Gray8, &px).expect("frame");
    assert_batch_equals_single_runs(&mut det, &packed, 0.25);
    assert_batch_equals_single_runs(&mut det, &packed, 0.0);
    let stride = 700usize;
    let mut strided = vec![255u8; stride * 512];
    for y in 0..512 {
        strided[y * stride..][..640].copy_from_slice(&px[y * 640..][..640]);
    }
    let mut hdr = FrameHeader::packed(640, 512, PixelFormat::Gray8);
    hdr.stride = stride as u32;
    let f = FrameRef::new(hdr, &strided).expect("strided frame");
    assert_batch_equals_single_runs(&mut det, &f, 0.25);
    // More tiles than one batch holds (60 at 1920x1080): several runs, same answers.
    let big = detector::bench::synthetic_frame(1920, 1080, PixelFormat::Gray8, 5);
    let f = FrameRef::packed(1920, 1080, PixelFormat::Gray8, &big).expect("frame");
    assert!(tile_plan(1920, 1080, 256, 256, 0.25).expect("plan").len() > MAX_BATCH);
    assert_batch_equals_single_runs(&mut det, &f, 0.25);
}

#[test]
fn a_frame_smaller_than_a_tile_is_classified_whole() {
    let mut det = sar();
    let px = detector::bench::synthetic_frame(200, 600, PixelFormat::Gray8, 9);
    let f = FrameRef::packed(200, 600, PixelFormat::Gray8, &px).expect("frame");
    let v = det.classify_frame(&f, 0.25).expect("classify_frame");
    let whole = det.classify(&f).expect("classify");
    assert_eq!(v.tiles, 1);
    assert_eq!(
        v.tile,
        Tile {
            x: 0,
            y: 0,
            width: 200,
            height: 600
        }
    );
    for (a, b) in v.probabilities.iter().zip(&whole.probabilities) {
        assert!((a - b).abs() < 1e-5, "{v:?} vs {whole:?}");
    }
}

#[test]
fn a_tile_view_classifies_like_its_copy() {
    // The view reads the frame's bytes through the stride; no pixel is copied.
    let mut det = sar();
    let (person, spare) = clear_tiles(&mut det);
    let mut px = mirrored_background(&spare, 640, 512);
    paste(&mut px, 640, &person, 384, 0);
    let f = FrameRef::packed(640, 512, PixelFormat::Gray8, &px).expect("frame");
    let t = Tile {
        x: 384,
        y: 0,
        width: 256,
        height: 256,
    };
    let view = tile_view(&f, &t).expect("view");
    assert!(std::ptr::eq(view.data(), &px[384..]));
    let a = det.classify(&view).expect("view");
    let b = det.classify(&person.frame().expect("frame")).expect("tile");
    assert_eq!(a.probabilities, b.probabilities);
}
