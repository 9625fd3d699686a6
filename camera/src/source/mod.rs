//! Where frames come from: every source writes a whole frame in place into a buffer it is given.
//!
//! - [`SimSource`]: the simulated vehicle and world. It flies to the waypoint (really waiting
//!   when the mission's `camera.time_scale` is positive) and shows a real frame, a target frame
//!   over the target's cell and an empty-ground frame elsewhere, chosen reproducibly from
//!   (seed, cell, visit).
//! - [`FolderSource`]: replays a folder's images in name order, one per waypoint.
//! - [`GstSource`]: a live camera (or any video) through a GStreamer pipeline, the mission's
//!   `camera.pipeline` converted and scaled to the output; each capture takes the first frame
//!   captured after the call and reports its capture time on the wall clock.

mod folder;
pub(crate) mod frames;
pub mod gstreamer;
mod sim;

pub use folder::FolderSource;
pub use frames::FrameSet;
pub use gstreamer::GstSource;
pub use sim::{SimSource, frame_choice};

use crate::CameraError;
use messages::{PixelFormat, WIRE_VERSION, Waypoint};
use mission::CameraConfig;
use std::sync::atomic::AtomicBool;

/// Largest output width, pixels.
pub const MAX_WIDTH: u32 = 3840;
/// Largest output height, pixels.
pub const MAX_HEIGHT: u32 = 2160;

/// The size and pixel format of every frame a source writes (tightly packed rows).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputSpec {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Gray8 or Rgb8.
    pub format: PixelFormat,
}

impl OutputSpec {
    /// Checks a size of 1..=3840 × 1..=2160 pixels in Gray8 or Rgb8.
    pub fn new(width: u32, height: u32, format: PixelFormat) -> Result<OutputSpec, CameraError> {
        if width == 0 || width > MAX_WIDTH || height == 0 || height > MAX_HEIGHT {
            return Err(CameraError::Config(format!(
                "output size {width}x{height} must lie within 1..={MAX_WIDTH} x 1..={MAX_HEIGHT}"
            )));
        }
        if !matches!(format, PixelFormat::Gray8 | PixelFormat::Rgb8) {
            return Err(CameraError::Config(format!(
                "output format {format} is not supported: use Gray8 or RGB8"
            )));
        }
        Ok(OutputSpec {
            width,
            height,
            format,
        })
    }

    /// The output the mission file's camera section asks for.
    pub fn from_config(c: &CameraConfig) -> Result<OutputSpec, CameraError> {
        OutputSpec::new(c.width, c.height, c.format.pixel_format())
    }

    /// Bytes from one row to the next.
    pub fn stride(&self) -> u32 {
        self.width * self.format.bytes_per_pixel() as u32
    }

    /// Bytes of one frame.
    pub fn frame_bytes(&self) -> usize {
        self.stride() as usize * self.height as usize
    }
}

/// What a source reports about one frame it wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Shot {
    /// Capture time on the mission clock, nanoseconds.
    pub mission_time_ns: u64,
    /// Which image was shown, for logs (e.g. `target/0_100_30_0_08067.jpg`).
    pub label: String,
    /// When a real camera took the frame, on the wall clock: nanoseconds since the Unix epoch
    /// ([`GstSource`]); `None` for the simulated and replayed sources. [`crate::Camera`] puts it
    /// in the frame header's `timestamp_ns`, which is matched to the autopilot's poses by time.
    pub captured_unix_ns: Option<u64>,
}

/// A camera's source of frames.
pub trait FrameSource: Send {
    /// The size and format of every frame.
    fn spec(&self) -> OutputSpec;

    /// Takes the vehicle to `waypoint` and writes the frame seen there into `out`, every one
    /// of its [`OutputSpec::frame_bytes`] bytes. A source that really waits for the flight
    /// asks `watch` whether to go on while it waits, and returns [`CameraError::Stopped`] as
    /// soon as it says no.
    fn capture(
        &mut self,
        waypoint: &Waypoint,
        out: &mut [u8],
        watch: &mut FlightWatch<'_>,
    ) -> Result<Shot, CameraError>;
}

/// What a source minds while it waits for a flight: the stop flag, and the sign of life it
/// gives meanwhile (the stage's heartbeat, so launch does not take a long leg for a hang).
pub struct FlightWatch<'a> {
    /// Set when the process is asked to stop.
    pub stop: &'a AtomicBool,
    /// Called every time the source looks at the stop flag.
    pub alive: &'a mut dyn FnMut(),
}

impl FlightWatch<'_> {
    /// Gives the sign of life, then says whether to keep flying (the stop flag is not set).
    pub fn keep_flying(&mut self) -> bool {
        (self.alive)();
        !self.stop.load(std::sync::atomic::Ordering::SeqCst)
    }
}

/// Refuses a waypoint no vehicle can fly to: another wire version, a position that is not a
/// finite number, a speed that is not positive, or a hover time that is negative.
pub fn check_waypoint(w: &Waypoint) -> Result<(), CameraError> {
    let bad = |reason: String| {
        Err(CameraError::BadWaypoint {
            sequence: w.sequence,
            reason,
        })
    };
    if w.version != WIRE_VERSION {
        return bad(format!(
            "wire version {} (this camera speaks {WIRE_VERSION})",
            w.version
        ));
    }
    let position = [
        ("x_m", w.x_m),
        ("y_m", w.y_m),
        ("from_x_m", w.from_x_m),
        ("from_y_m", w.from_y_m),
        ("altitude_m", w.altitude_m),
    ];
    if let Some((name, v)) = position.iter().find(|(_, v)| !v.is_finite()) {
        return bad(format!("{name} is {v}, not a finite number"));
    }
    if !(w.speed_mps.is_finite() && w.speed_mps > 0.0) {
        return bad(format!("speed {} m/s is not positive", w.speed_mps));
    }
    if !(w.hover_s.is_finite() && w.hover_s >= 0.0) {
        return bad(format!("hover time {} s is negative", w.hover_s));
    }
    Ok(())
}

/// Mission time of the photo at `w`: departure + distance / speed + hover, nanoseconds
/// (saturating at `u64::MAX`). Call it on a checked waypoint.
pub fn arrival_time_ns(w: &Waypoint) -> u64 {
    let flight_ns = w.flight_s() * 1e9;
    // `as` saturates for floats; the flight time is finite and non-negative on a checked waypoint.
    w.depart_time_ns.saturating_add(flight_ns as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn waypoint() -> Waypoint {
        Waypoint {
            sequence: 1,
            depart_time_ns: 5_000_000_000,
            x_m: 30.0,
            y_m: 40.0,
            altitude_m: 25.0,
            speed_mps: 10.0,
            hover_s: 2.0,
            version: WIRE_VERSION,
            latitude_deg: f64::NAN,
            longitude_deg: f64::NAN,
            ..Waypoint::default()
        }
    }

    #[test]
    fn arrival_is_departure_plus_flight_plus_hover() {
        // 50 m at 10 m/s = 5 s, plus 2 s hover, after departing at 5 s.
        assert_eq!(arrival_time_ns(&waypoint()), 12_000_000_000);
    }

    #[test]
    fn refuses_bad_waypoints_with_a_reason() {
        assert!(check_waypoint(&waypoint()).is_ok());
        type Spoil = fn(&mut Waypoint);
        let cases: [(Spoil, &str); 4] = [
            (|w| w.version = 7, "wire version 7"),
            (|w| w.y_m = f64::NAN, "y_m is NaN"),
            (|w| w.speed_mps = 0.0, "speed 0 m/s"),
            (|w| w.from_x_m = f64::INFINITY, "from_x_m is inf"),
        ];
        for (spoil, reason) in cases {
            let mut w = waypoint();
            spoil(&mut w);
            let e = check_waypoint(&w).expect_err(reason).to_string();
            assert!(e.contains(reason), "{e}");
        }
    }

    #[test]
    fn output_spec_checks_size_and_format() {
        let s = OutputSpec::new(3840, 2160, PixelFormat::Rgb8).expect("4K RGB");
        assert_eq!((s.stride(), s.frame_bytes()), (11_520, 24_883_200));
        assert!(OutputSpec::new(3841, 2160, PixelFormat::Rgb8).is_err());
        assert!(OutputSpec::new(0, 10, PixelFormat::Gray8).is_err());
        assert!(OutputSpec::new(64, 64, PixelFormat::Bgr8).is_err());
    }
}
