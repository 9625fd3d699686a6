//! The camera's typed errors.

use std::path::PathBuf;

/// Why the camera cannot start or cannot take a frame.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// An image folder cannot be listed.
    #[error("cannot list image folder {dir}: {source}")]
    ReadDir {
        /// The folder.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// An image folder holds no image files.
    #[error("image folder {dir} holds no image files (PNG or JPEG)")]
    NoImages {
        /// The folder.
        dir: PathBuf,
    },
    /// An image file cannot be read or decoded.
    #[error("cannot read image {path}: {source}")]
    Image {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// An image cannot be resized to the output size.
    #[error("cannot resize image {path}: {message}")]
    Resize {
        /// The file.
        path: PathBuf,
        /// The resizer's error.
        message: String,
    },
    /// The camera part of the mission file cannot be used.
    #[error("camera configuration: {0}")]
    Config(String),
    /// The search area cannot be cut into cells (needed to find the target's cell).
    #[error("the search area cannot be cut into cells: {0}")]
    Grid(#[from] mission::grid::GridError),
    /// A waypoint that cannot be flown to; the camera refuses it and goes on.
    #[error("waypoint {sequence} refused: {reason}")]
    BadWaypoint {
        /// The waypoint's sequence.
        sequence: u64,
        /// Why.
        reason: String,
    },
    /// The output buffer is not exactly one frame long.
    #[error("frame buffer holds {got} bytes, but a frame is {needed} bytes")]
    BufferSize {
        /// Bytes given.
        got: usize,
        /// Bytes of one frame.
        needed: usize,
    },
    /// A running GStreamer pipeline failed mid-mission: it posted an error, its stream ended,
    /// or no frame came in time ([`crate::source::gstreamer::FRAME_TIMEOUT`]). A pipeline
    /// that cannot start is a [`CameraError::Config`] instead.
    #[error("GStreamer pipeline `{pipeline}`: {message}")]
    Stream {
        /// The mission's pipeline text.
        pipeline: String,
        /// What went wrong, with GStreamer's message.
        message: String,
    },
    /// The stop flag was set while the simulated vehicle was flying.
    #[error("stopped while flying to waypoint {sequence}")]
    Stopped {
        /// The waypoint being flown to.
        sequence: u64,
    },
}
