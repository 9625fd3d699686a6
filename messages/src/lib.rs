//! Message types that every stage of the search drone agrees on.
//!
//! The camera stage publishes frames as a [`FrameHeader`] followed by the pixel bytes (over
//! iceoryx2 shared memory, as a user header plus a `[u8]` payload). The header is `#[repr(C)]`,
//! has no implicit padding and holds only plain integers, so any bit pattern read from shared
//! memory is a valid value; the pixel format is kept as a raw `u32` and checked by
//! [`FrameHeader::format`], never transmuted into the enum.
//!
//! This crate is data only: how the types travel is the `transport` crate's (iceoryx2), what a
//! mission file says is the `mission` crate's. It takes from iceoryx2 only the marker trait
//! (and its derive) that a shared-memory type must implement.

#![warn(missing_docs)]

pub mod command;
pub mod wire;

pub use command::{CommandArea, CommandError, GroundCommand, PlannerCommand, PriorUpdate, Verdict};
pub use wire::{
    AUTOPILOT_ARMED, AUTOPILOT_HOLDING, AUTOPILOT_LINK_UP, AUTOPILOT_RETURNING, AlertEvent,
    AutopilotState, Command, CommandReply, Detection, FleetIn, FleetKind, FleetOut, FleetRecord,
    HEARTBEAT_PERIOD_MS, Heartbeat, MAX_CLAIM_CELLS, MAX_PERSONS, MapChange, MissionState,
    MissionStatus, PersonBox, SnapshotHeader, VEHICLE_ID_LEN, Waypoint,
};

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};
use std::fmt;

/// A vehicle id that cannot name the vehicle's services (`drone/<vehicle>/<topic>`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "vehicle id {0:?} is not valid: use 1 to 64 letters, digits, '-' or '_' (it names the shared-memory services)"
)]
pub struct VehicleIdError(pub String);

/// Checks that `id` may name a vehicle's services and zenoh keys.
pub fn validate_vehicle_id(id: &str) -> Result<(), VehicleIdError> {
    let ok = !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(VehicleIdError(id.to_owned()))
    }
}

/// Pixel formats a camera may send. The discriminant is the wire value in [`FrameHeader`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u32)]
pub enum PixelFormat {
    /// 8-bit gray (one byte per pixel), e.g. a thermal camera's output.
    Gray8 = 1,
    /// 8-bit red, green, blue (three bytes per pixel, in that order).
    Rgb8 = 2,
    /// 8-bit red, green, blue, alpha (four bytes per pixel, alpha ignored by the detector).
    Rgba8 = 3,
    /// 8-bit blue, green, red (three bytes per pixel, OpenCV's order).
    Bgr8 = 4,
}

impl PixelFormat {
    /// All formats, in wire-value order.
    pub const ALL: [PixelFormat; 4] = [Self::Gray8, Self::Rgb8, Self::Rgba8, Self::Bgr8];

    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Gray8 => 1,
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Rgba8 => 4,
        }
    }

    /// The wire value stored in [`FrameHeader::pixel_format`].
    pub const fn to_raw(self) -> u32 {
        self as u32
    }

    /// Parses a wire value.
    pub fn from_raw(raw: u32) -> Result<Self, FrameError> {
        Self::ALL
            .into_iter()
            .find(|f| f.to_raw() == raw)
            .ok_or(FrameError::UnknownPixelFormat(raw))
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Gray8 => "Gray8",
            Self::Rgb8 => "RGB8",
            Self::Rgba8 => "RGBA8",
            Self::Bgr8 => "BGR8",
        })
    }
}

/// Why a frame description does not fit its pixel buffer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The header's pixel format value is none of [`PixelFormat`].
    #[error("unknown pixel format value {0} in the frame header")]
    UnknownPixelFormat(u32),
    /// Width or height is zero.
    #[error("frame has an empty size {width}x{height}")]
    Empty {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The row stride is shorter than one row of pixels.
    #[error("row stride {stride} bytes is less than width {width} x {bpp} bytes per pixel")]
    StrideTooSmall {
        /// Stride in bytes.
        stride: u32,
        /// Width in pixels.
        width: u32,
        /// Bytes per pixel of the format.
        bpp: usize,
    },
    /// The buffer holds fewer bytes than the header describes.
    #[error(
        "frame buffer has {got} bytes, but {width}x{height} {format} with stride {stride} needs {needed}"
    )]
    BufferTooSmall {
        /// Bytes present.
        got: usize,
        /// Bytes needed.
        needed: usize,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Stride in bytes.
        stride: u32,
        /// Pixel format.
        format: PixelFormat,
    },
}

/// Version of the wire layout of every message in this crate; a receiver refuses others.
pub const WIRE_VERSION: u32 = 2;

/// The fixed-size header that precedes every camera frame (shared-memory friendly).
///
/// Layout: 120 bytes, 8-byte aligned, no padding; every field a plain integer or float, so any
/// bit pattern read from shared memory is a valid value.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ZeroCopySend)]
#[repr(C)]
pub struct FrameHeader {
    /// Frame counter of the camera, increasing by one per frame.
    pub sequence: u64,
    /// Capture time, nanoseconds since the Unix epoch (wall clock of the camera).
    pub timestamp_ns: u64,
    /// Sequence of the waypoint this frame was taken at (0: not taken at a waypoint).
    pub waypoint_sequence: u64,
    /// Capture time on the mission's clock (simulated or real), nanoseconds since the start.
    pub mission_time_ns: u64,
    /// East of the search area's origin, metres.
    pub x_m: f64,
    /// North of the search area's origin, metres.
    pub y_m: f64,
    /// Height above the take-off point, metres.
    pub altitude_m: f64,
    /// WGS84 latitude, degrees (NaN when the area has no geographic origin).
    pub latitude_deg: f64,
    /// WGS84 longitude, degrees (NaN when the area has no geographic origin).
    pub longitude_deg: f64,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// The cell the frame shows ([`CellId`] on the wire).
    pub cell: CellId,
    /// Which camera took it.
    pub camera_id: u32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes from the start of one row to the start of the next (≥ width × bytes per pixel).
    pub stride: u32,
    /// The [`PixelFormat`] wire value; read it with [`FrameHeader::format`].
    pub pixel_format: u32,
    /// The vehicle's heading at capture, degrees clockwise from north (NaN: unknown, read as
    /// 0, the image's top towards north).
    pub heading_deg: f32,
    /// The vehicle's pitch at capture, degrees, nose up positive (NaN: unknown, read as level).
    pub pitch_deg: f32,
    /// The vehicle's roll at capture, degrees, right wing down positive (NaN: unknown, level).
    pub roll_deg: f32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// A cell of the search grid on the wire (row-major index, see the `mission` crate's grid).
pub type CellId = u32;

impl FrameHeader {
    /// A header for a tightly packed frame (stride = width × bytes per pixel).
    pub fn packed(width: u32, height: u32, format: PixelFormat) -> Self {
        Self {
            version: WIRE_VERSION,
            width,
            height,
            stride: width.saturating_mul(format.bytes_per_pixel() as u32),
            pixel_format: format.to_raw(),
            latitude_deg: f64::NAN,
            longitude_deg: f64::NAN,
            ..Self::default()
        }
    }

    /// The pixel format, or an error for an unknown wire value.
    pub fn format(&self) -> Result<PixelFormat, FrameError> {
        PixelFormat::from_raw(self.pixel_format)
    }

    /// Bytes the pixel buffer must hold: `stride × (height − 1) + width × bpp`.
    pub fn required_len(&self) -> Result<usize, FrameError> {
        let format = self.format()?;
        if self.width == 0 || self.height == 0 {
            return Err(FrameError::Empty {
                width: self.width,
                height: self.height,
            });
        }
        let bpp = format.bytes_per_pixel();
        let row = self.width as usize * bpp;
        if (self.stride as usize) < row {
            return Err(FrameError::StrideTooSmall {
                stride: self.stride,
                width: self.width,
                bpp,
            });
        }
        Ok(self.stride as usize * (self.height as usize - 1) + row)
    }
}

/// A borrowed frame: a header and the pixel bytes it describes, checked to fit.
#[derive(Debug, Clone, Copy)]
pub struct FrameRef<'a> {
    header: FrameHeader,
    format: PixelFormat,
    data: &'a [u8],
}

impl<'a> FrameRef<'a> {
    /// Checks that `data` holds the frame `header` describes.
    pub fn new(header: FrameHeader, data: &'a [u8]) -> Result<Self, FrameError> {
        let needed = header.required_len()?;
        let format = header.format()?;
        if data.len() < needed {
            return Err(FrameError::BufferTooSmall {
                got: data.len(),
                needed,
                width: header.width,
                height: header.height,
                stride: header.stride,
                format,
            });
        }
        Ok(Self {
            header,
            format,
            data,
        })
    }

    /// A tightly packed frame of `width × height` pixels.
    pub fn packed(
        width: u32,
        height: u32,
        format: PixelFormat,
        data: &'a [u8],
    ) -> Result<Self, FrameError> {
        Self::new(FrameHeader::packed(width, height, format), data)
    }

    /// The header.
    pub fn header(&self) -> &FrameHeader {
        &self.header
    }

    /// The (checked) pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.header.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.header.height
    }

    /// Row stride in bytes.
    pub fn stride(&self) -> usize {
        self.header.stride as usize
    }

    /// The pixel bytes (at least [`FrameHeader::required_len`] of them).
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// True when rows follow each other with no gap.
    pub fn is_packed(&self) -> bool {
        self.stride() == self.width() as usize * self.format.bytes_per_pixel()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_has_no_padding() {
        assert_eq!(std::mem::size_of::<FrameHeader>(), 120);
        assert_eq!(std::mem::align_of::<FrameHeader>(), 8);
    }

    #[test]
    fn pixel_format_round_trips_and_rejects_unknown() {
        for f in PixelFormat::ALL {
            assert_eq!(PixelFormat::from_raw(f.to_raw()), Ok(f));
        }
        assert_eq!(
            PixelFormat::from_raw(0),
            Err(FrameError::UnknownPixelFormat(0))
        );
        assert_eq!(
            PixelFormat::from_raw(99),
            Err(FrameError::UnknownPixelFormat(99))
        );
    }

    #[test]
    fn frame_checks_buffer_size() {
        let data = vec![0u8; 4 * 3 * 3];
        let f = FrameRef::packed(4, 3, PixelFormat::Rgb8, &data).expect("fits");
        assert!(f.is_packed());
        assert_eq!(f.header().required_len(), Ok(36));
        let err = FrameRef::packed(4, 4, PixelFormat::Rgb8, &data).unwrap_err();
        assert!(matches!(
            err,
            FrameError::BufferTooSmall {
                got: 36,
                needed: 48,
                ..
            }
        ));
        assert!(err.to_string().contains("needs 48"));
    }

    #[test]
    fn strided_frame_needs_no_trailing_padding() {
        // 2 rows of 3 gray pixels with stride 8: 8 + 3 bytes.
        let data = vec![0u8; 11];
        let mut h = FrameHeader::packed(3, 2, PixelFormat::Gray8);
        h.stride = 8;
        let f = FrameRef::new(h, &data).expect("fits");
        assert!(!f.is_packed());
        h.stride = 2;
        assert!(matches!(
            FrameRef::new(h, &data),
            Err(FrameError::StrideTooSmall { .. })
        ));
    }

    #[test]
    fn empty_frame_is_refused() {
        assert!(matches!(
            FrameRef::packed(0, 5, PixelFormat::Gray8, &[]),
            Err(FrameError::Empty { .. })
        ));
    }

    #[test]
    fn header_serialises() {
        let mut h = FrameHeader::packed(640, 512, PixelFormat::Gray8);
        (h.latitude_deg, h.longitude_deg) = (42.39, -72.52);
        let s = serde_json::to_string(&h).expect("serialise");
        let back: FrameHeader = serde_json::from_str(&s).expect("parse");
        assert_eq!(back, h);
        assert_eq!(back.format(), Ok(PixelFormat::Gray8));
    }
}
