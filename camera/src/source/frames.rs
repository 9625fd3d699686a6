//! A folder of images, decoded once and converted to the output size and format.

use super::OutputSpec;
use crate::CameraError;
use fast_image_resize::images::Image;
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
use image::{DynamicImage, ImageFormat, ImageReader};
use messages::PixelFormat;
use std::path::{Path, PathBuf};

/// The image files of `dir` (by extension), in file-name order; an error when it cannot be
/// listed or holds none. Launch calls it (through [`crate::check_frames`]) before anything
/// starts, so an empty folder is refused at once.
pub fn image_paths(dir: &Path) -> Result<Vec<PathBuf>, CameraError> {
    let read_dir = |source| CameraError::ReadDir {
        dir: dir.to_owned(),
        source,
    };
    let mut paths: Vec<PathBuf> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(read_dir)? {
        let path = entry.map_err(read_dir)?.path();
        if path.is_file() && ImageFormat::from_path(&path).is_ok() {
            paths.push(path);
        }
    }
    paths.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    if paths.is_empty() {
        return Err(CameraError::NoImages {
            dir: dir.to_owned(),
        });
    }
    Ok(paths)
}

/// Images ready to show, in file-name order, each exactly one output frame long.
///
/// Memory: one output frame per image (80 images at 3840×2160 RGB8 take 2 GB), since frames
/// are converted once at start and then only copied.
#[derive(Debug, Clone)]
pub struct FrameSet {
    names: Vec<String>,
    pixels: Vec<Vec<u8>>,
    spec: OutputSpec,
}

impl FrameSet {
    /// Decodes every image in `dir` (by extension: PNG or JPEG; other files such as `.txt`
    /// labels are skipped), converts it to `spec`'s format and resizes it to `spec`'s size
    /// (bilinear, aspect ratio not kept). An image that cannot be decoded is an error naming
    /// it; a folder with no images is an error.
    pub fn load(dir: &Path, spec: OutputSpec) -> Result<FrameSet, CameraError> {
        let paths = image_paths(dir)?;
        let mut set = FrameSet {
            names: Vec::with_capacity(paths.len()),
            pixels: Vec::with_capacity(paths.len()),
            spec,
        };
        let mut resizer = Resizer::new();
        for path in paths {
            let image = decode(&path)?;
            set.pixels.push(prepare(image, spec, &mut resizer, &path)?);
            let name = path.file_name().unwrap_or_default().to_string_lossy();
            set.names.push(name.into_owned());
        }
        Ok(set)
    }

    /// Number of images (at least one).
    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    /// Always false: a loaded set holds at least one image.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// The size and format of every frame.
    pub fn spec(&self) -> OutputSpec {
        self.spec
    }

    /// File name of image `index`.
    pub fn name(&self, index: usize) -> &str {
        &self.names[index]
    }

    /// The pixels of image `index`, tightly packed.
    pub fn pixels(&self, index: usize) -> &[u8] {
        &self.pixels[index]
    }

    /// Copies image `index` into `out`, which must be one frame long.
    pub(crate) fn write(&self, index: usize, out: &mut [u8]) {
        out.copy_from_slice(&self.pixels[index]);
    }
}

fn decode(path: &Path) -> Result<DynamicImage, CameraError> {
    let err = |source| CameraError::Image {
        path: path.to_owned(),
        source,
    };
    ImageReader::open(path)
        .map_err(|e| err(image::ImageError::IoError(e)))?
        .with_guessed_format()
        .map_err(|e| err(image::ImageError::IoError(e)))?
        .decode()
        .map_err(err)
}

fn prepare(
    image: DynamicImage,
    spec: OutputSpec,
    resizer: &mut Resizer,
    path: &Path,
) -> Result<Vec<u8>, CameraError> {
    let (width, height) = (image.width(), image.height());
    let (pixel_type, raw) = match spec.format {
        PixelFormat::Rgb8 => (PixelType::U8x3, image.into_rgb8().into_raw()),
        _ => (PixelType::U8, image.into_luma8().into_raw()),
    };
    if (width, height) == (spec.width, spec.height) {
        return Ok(raw);
    }
    let resize_err = |message: String| CameraError::Resize {
        path: path.to_owned(),
        message,
    };
    let src = Image::from_vec_u8(width, height, raw, pixel_type)
        .map_err(|e| resize_err(e.to_string()))?;
    let mut dst = Image::new(spec.width, spec.height, pixel_type);
    let options = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear));
    resizer
        .resize(&src, &mut dst, &options)
        .map_err(|e| resize_err(e.to_string()))?;
    Ok(dst.into_vec())
}
