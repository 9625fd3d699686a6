//! Test fixtures: temporary folders of generated images and mission files that use them.

#![allow(dead_code)]

use image::{GrayImage, Luma, Rgb, RgbImage};
use messages::{WIRE_VERSION, Waypoint};
use mission::MissionFile;
use std::path::Path;
use testkit::mission::{Camera, Mission};

pub use testkit::TempDir;

/// Writes a `w × h` gray PNG of constant value `v`.
pub fn gray_png(dir: &Path, name: &str, w: u32, h: u32, v: u8) {
    GrayImage::from_pixel(w, h, Luma([v]))
        .save(dir.join(name))
        .expect("write png");
}

/// Writes a `w × h` RGB PNG of constant colour `rgb`.
pub fn rgb_png(dir: &Path, name: &str, w: u32, h: u32, rgb: [u8; 3]) {
    RgbImage::from_pixel(w, h, Rgb(rgb))
        .save(dir.join(name))
        .expect("write png");
}

/// The area of [`mission`]: 300 × 200 m at 25 m with a 70.6° × 55.9° camera gives 35.4 × 26.5 m
/// cells, 9 columns × 8 rows.
pub const CELLS: u32 = 72;
/// The target at (120, 90) m lies in column 3, row 3: cell 3 × 9 + 3.
pub const TARGET_CELL: u32 = 30;

/// A sim world in `dir`: `target/` holds white frames (values 250, 251), `empty/` dark ones
/// (values 0, 10, 20, 30), all 8 × 6 gray.
pub fn sim_world(dir: &TempDir) {
    let target = dir.sub("target");
    gray_png(&target, "t0.png", 8, 6, 250);
    gray_png(&target, "t1.png", 8, 6, 251);
    let empty = dir.sub("empty");
    for (i, v) in [0u8, 10, 20, 30].into_iter().enumerate() {
        gray_png(&empty, &format!("e{i}.png"), 8, 6, v);
    }
}

/// The `[camera]` table of [`mission`]: `source`, `width × height` frames of `format`, on the
/// frame folders `target`, `empty` and `folder`.
pub fn camera(source: &str, width: u32, height: u32, format: &str) -> Camera {
    Camera {
        source: source.into(),
        folder: Some("folder".into()),
        width,
        height,
        format: format.into(),
        ..Camera::sim("target", "empty")
    }
}

/// The simulated camera most tests use: 8 × 6 gray frames.
pub fn sim_gray() -> Camera {
    camera("sim", 8, 6, "gray8")
}

/// A valid mission file `dir/mission.toml` for vehicle `vehicle` with `camera` (whose frame
/// folders `dir/target`, `dir/empty` and `dir/folder` are made) and world seed `seed`: the
/// small test mission with a uniform prior.
pub fn mission(dir: &TempDir, vehicle: &str, camera: Camera, seed: u64) -> MissionFile {
    std::fs::write(dir.join("m.onnx"), b"x").expect("model");
    std::fs::write(dir.join("m.json"), b"{}").expect("card");
    for sub in ["target", "empty", "folder"] {
        dir.sub(sub);
    }
    let mut m = Mission::new(vehicle);
    m.world.seed = Some(seed);
    m.camera = camera;
    let path = dir.join("mission.toml");
    m.write(&path).expect("write mission file");
    MissionFile::load(&path).expect("valid mission")
}

/// A waypoint over `cell` on visit `visit`, 50 m from where the vehicle leaves (5 s at 10 m/s,
/// then 1 s hover), departing at 2 s.
pub fn waypoint(sequence: u64, cell: u32, visit: u32) -> Waypoint {
    Waypoint {
        sequence,
        depart_time_ns: 2_000_000_000,
        x_m: 30.0,
        y_m: 40.0,
        from_x_m: 0.0,
        from_y_m: 0.0,
        altitude_m: 25.0,
        latitude_deg: 42.39,
        longitude_deg: -72.52,
        speed_mps: 10.0,
        hover_s: 1.0,
        version: WIRE_VERSION,
        cell,
        visit,
        flags: 0,
    }
}
