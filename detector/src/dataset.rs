//! Class-folder datasets (`DIR/<class>/*.jpg`) and image decoding into frames.

use messages::{FrameError, FrameRef, PixelFormat};
use std::path::{Path, PathBuf};

/// Why a dataset or image could not be read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A directory could not be listed.
    #[error("cannot list {path}: {source}")]
    Io {
        /// The directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A sub-folder is not one of the model's classes.
    #[error("{path} is a folder for class {name:?}, but the model's classes are {classes:?}")]
    UnknownClass {
        /// The folder.
        path: PathBuf,
        /// Its name.
        name: String,
        /// The model's classes.
        classes: Vec<String>,
    },
    /// No images were found.
    #[error("no images (*.jpg, *.jpeg, *.png) in class folders {classes:?} under {path}")]
    Empty {
        /// The dataset root.
        path: PathBuf,
        /// The classes looked for.
        classes: Vec<String>,
    },
    /// An image could not be decoded.
    #[error("cannot decode image {path}: {source}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// The decoded image does not make a valid frame.
    #[error("image {path}: {source}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: FrameError,
    },
}

/// One labelled image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sample {
    /// The file.
    pub path: PathBuf,
    /// Index of its class (the folder name) in the model's classes.
    pub class_index: usize,
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
}

/// Lists `root/<class>/*.{jpg,jpeg,png}` for the given classes, sorted by path.
///
/// A missing class folder is allowed (no images of that class); a folder whose name is not a
/// class is an error, so a mislabelled dataset is not silently half-evaluated.
pub fn list_class_folders(root: &Path, classes: &[String]) -> Result<Vec<Sample>, DatasetError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| DatasetError::Io { path, source }
    };
    let mut samples = Vec::new();
    let mut entries: Vec<_> = std::fs::read_dir(root)
        .map_err(io(root))?
        .collect::<Result<_, _>>()
        .map_err(io(root))?;
    entries.sort_by_key(|e| e.path());
    for e in entries {
        let path = e.path();
        if !path.is_dir() {
            continue;
        }
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(class_index) = classes.iter().position(|c| *c == name) else {
            return Err(DatasetError::UnknownClass {
                path,
                name,
                classes: classes.to_vec(),
            });
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(&path)
            .map_err(io(&path))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(io(&path))?
            .into_iter()
            .map(|e| e.path())
            .filter(|p| p.is_file() && is_image(p))
            .collect();
        files.sort();
        samples.extend(files.into_iter().map(|path| Sample { path, class_index }));
    }
    if samples.is_empty() {
        return Err(DatasetError::Empty {
            path: root.to_owned(),
            classes: classes.to_vec(),
        });
    }
    Ok(samples)
}

/// A decoded image that owns its pixels (Gray8 for gray files, RGB8 otherwise).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OwnedImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel format of `pixels`.
    pub format: PixelFormat,
    /// Packed pixels.
    pub pixels: Vec<u8>,
}

impl OwnedImage {
    /// Decodes a JPEG or PNG file: gray files stay Gray8, everything else becomes RGB8.
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        let img = image::open(path).map_err(|source| DatasetError::Decode {
            path: path.to_owned(),
            source,
        })?;
        let (width, height) = (img.width(), img.height());
        Ok(match img {
            image::DynamicImage::ImageLuma8(g) => Self {
                width,
                height,
                format: PixelFormat::Gray8,
                pixels: g.into_raw(),
            },
            other => Self {
                width,
                height,
                format: PixelFormat::Rgb8,
                pixels: other.into_rgb8().into_raw(),
            },
        })
    }

    /// A frame view of the pixels.
    pub fn frame(&self) -> Result<FrameRef<'_>, FrameError> {
        FrameRef::packed(self.width, self.height, self.format, &self.pixels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("detector-ds-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn lists_class_folders_and_refuses_unknown_ones() {
        let d = tmp("list");
        let classes = vec!["person".to_string(), "spare".to_string()];
        std::fs::create_dir_all(d.join("person")).unwrap();
        std::fs::create_dir_all(d.join("spare")).unwrap();
        image::GrayImage::new(4, 4)
            .save(d.join("person/a.png"))
            .unwrap();
        image::GrayImage::new(4, 4)
            .save(d.join("spare/b.png"))
            .unwrap();
        std::fs::write(d.join("spare/readme.txt"), "x").unwrap();
        let s = list_class_folders(&d, &classes).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].class_index, s[1].class_index), (0, 1));
        let img = OwnedImage::open(&s[0].path).unwrap();
        assert_eq!(img.format, PixelFormat::Gray8);
        std::fs::create_dir_all(d.join("dog")).unwrap();
        let e = list_class_folders(&d, &classes).unwrap_err();
        assert!(e.to_string().contains("\"dog\""), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn empty_and_missing_dirs_are_errors() {
        let d = tmp("empty");
        let classes = vec!["spare".to_string()];
        assert!(matches!(
            list_class_folders(&d, &classes),
            Err(DatasetError::Empty { .. })
        ));
        let e = list_class_folders(&d.join("nope"), &classes).unwrap_err();
        assert!(e.to_string().contains("nope"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn corrupt_image_names_the_file() {
        let d = tmp("corrupt");
        let f = d.join("bad.jpg");
        std::fs::write(&f, b"not a jpeg").unwrap();
        let e = OwnedImage::open(&f).unwrap_err();
        assert!(e.to_string().contains("bad.jpg"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
