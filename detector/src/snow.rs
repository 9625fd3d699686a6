//! Synthetic falling snow, superimposed on an image for the paper's robustness test.
//!
//! Two layers of flakes (many small far ones, fewer large near ones), each drawn as a short,
//! slanted motion streak with a soft edge and alpha-blended towards white, plus a light haze.
//! Flake sizes scale with the image, so the effect looks the same at any resolution. The same
//! seed gives the same snow.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How much snow to draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnowParams {
    /// Flakes per 10 000 pixels of a 256-pixel-high image (scaled with the area).
    pub density: f32,
    /// Haze: blend every pixel towards white by this share.
    pub haze: f32,
    /// Largest flake radius in pixels for a 256-pixel-high image.
    pub max_radius: f32,
    /// Range of flake intensities (0–255).
    pub flake_level: (f32, f32),
    /// Level the haze blends towards (0–255).
    pub haze_level: u8,
}

impl SnowParams {
    /// White flakes and a white haze: snow as an RGB camera sees it (the paper's test).
    pub fn white() -> Self {
        Self::default()
    }

    /// Snow as a long-wave thermal camera sees it: flakes at air temperature, i.e. colder
    /// (darker) than sun-warmed ground and far colder than a person, and a haze that lowers the
    /// contrast towards a mid level. White flakes on a thermal image would instead look like
    /// small warm bodies, which is not what the sensor sees.
    pub fn thermal() -> Self {
        Self {
            flake_level: (30.0, 80.0),
            haze_level: 128,
            ..Self::default()
        }
    }
}

impl Default for SnowParams {
    fn default() -> Self {
        Self {
            density: 60.0,
            haze: 0.10,
            max_radius: 3.0,
            flake_level: (215.0, 255.0),
            haze_level: 255,
        }
    }
}

/// Draws snow into an interleaved 8-bit image (`channels` bytes per pixel, packed rows).
pub fn add_snow(
    pixels: &mut [u8],
    width: usize,
    height: usize,
    channels: usize,
    seed: u64,
    p: &SnowParams,
) {
    if width == 0 || height == 0 || channels == 0 || pixels.len() < width * height * channels {
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Haze first.
    if p.haze > 0.0 {
        let k = (p.haze.clamp(0.0, 1.0) * 256.0) as u32;
        let level = p.haze_level as u32;
        for v in pixels.iter_mut() {
            *v = ((*v as u32 * (256 - k) + level * k) >> 8) as u8;
        }
    }
    let scale = height.min(width) as f32 / 256.0;
    let area = (width * height) as f32 / (scale * scale);
    let n = (p.density * area / 10_000.0) as usize;
    // Wind: one slant for the whole image, as in a real snowfall.
    let slant: f32 = rng.gen_range(-0.4..0.4);
    for i in 0..n {
        let near = i % 8 == 0;
        let r = if near {
            rng.gen_range(0.5 * p.max_radius..p.max_radius)
        } else {
            rng.gen_range(0.6..0.45 * p.max_radius)
        } * scale;
        let len = r * rng.gen_range(1.5..4.0);
        let alpha = if near {
            rng.gen_range(0.6..0.95)
        } else {
            rng.gen_range(0.35..0.8)
        };
        let bright: f32 = rng.gen_range(p.flake_level.0..p.flake_level.1);
        let cx = rng.gen_range(0.0..width as f32);
        let cy = rng.gen_range(0.0..height as f32);
        // Streak from (cx, cy) to (cx + slant*len, cy + len).
        let (dx, dy) = (slant * len, len);
        let seg2 = dx * dx + dy * dy;
        let x0 = ((cx.min(cx + dx) - r - 1.0).floor().max(0.0)) as usize;
        let x1 = ((cx.max(cx + dx) + r + 1.0).ceil() as usize).min(width - 1);
        let y0 = ((cy - r - 1.0).floor().max(0.0)) as usize;
        let y1 = ((cy + dy + r + 1.0).ceil() as usize).min(height - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
                let t = ((px * dx + py * dy) / seg2).clamp(0.0, 1.0);
                let (ex, ey) = (px - t * dx, py - t * dy);
                let d = (ex * ex + ey * ey).sqrt();
                if d >= r + 0.5 {
                    continue;
                }
                // Soft edge; the streak fades towards its tail (t = 1).
                let edge = ((r + 0.5 - d) / 1.0).min(1.0);
                let a = alpha * edge * (1.0 - 0.5 * t);
                let o = (y * width + x) * channels;
                for v in &mut pixels[o..o + channels] {
                    *v = (*v as f32 * (1.0 - a) + bright * a) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snow_brightens_and_is_deterministic() {
        let (w, h) = (320, 256);
        let img = vec![40u8; w * h * 3];
        let mut a = img.clone();
        let mut b = img.clone();
        add_snow(&mut a, w, h, 3, 7, &SnowParams::default());
        add_snow(&mut b, w, h, 3, 7, &SnowParams::default());
        assert_eq!(a, b);
        let mean = |v: &[u8]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        assert!(mean(&a) > mean(&img) + 20.0, "{}", mean(&a));
        // Some pixels are near-white flakes.
        assert!(a.iter().filter(|&&v| v > 180).count() > 1000);
        let mut c = img.clone();
        add_snow(&mut c, w, h, 3, 8, &SnowParams::default());
        assert_ne!(a, c);
    }

    #[test]
    fn thermal_snow_darkens_a_warm_scene() {
        let (w, h) = (256, 256);
        let img = vec![200u8; w * h];
        let mut a = img.clone();
        add_snow(&mut a, w, h, 1, 3, &SnowParams::thermal());
        assert!(a.iter().all(|&v| v <= 200));
        assert!(a.iter().filter(|&&v| v < 120).count() > 500);
    }

    #[test]
    fn tiny_or_bad_images_do_not_panic() {
        let mut one = vec![0u8; 1];
        add_snow(&mut one, 1, 1, 1, 0, &SnowParams::default());
        let mut short = vec![0u8; 3];
        add_snow(&mut short, 10, 10, 3, 0, &SnowParams::default());
        assert_eq!(short, vec![0u8; 3]);
    }
}
