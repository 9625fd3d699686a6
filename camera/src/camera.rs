//! The camera: a frame source plus the frame header every frame carries.

use crate::CameraError;
use crate::source::{
    FlightWatch, FolderSource, FrameSet, FrameSource, OutputSpec, SimSource, check_waypoint,
};
use messages::{CellId, FrameHeader, WIRE_VERSION, Waypoint};
use mission::{CameraSource, MissionFile};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{SystemTime, UNIX_EPOCH};

/// A camera that a test, an in-process loop or the stage's node calls, with no IPC.
///
/// Frame sequence numbers start at the wall clock in microseconds since the Unix epoch when
/// the camera is made, and go up by one per frame, so they keep increasing across a restart of
/// the camera as long as it takes fewer than a million frames a second on average.
pub struct Camera {
    source: Box<dyn FrameSource>,
    camera_id: u32,
    next_sequence: u64,
    stop: Arc<AtomicBool>,
    last_label: String,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera")
            .field("spec", &self.source.spec())
            .field("camera_id", &self.camera_id)
            .field("next_sequence", &self.next_sequence)
            .finish_non_exhaustive()
    }
}

/// Checks, without decoding anything, that every image folder the mission's camera source
/// shows holds image files; returns how many there are in all.
pub fn check_frames(m: &MissionFile) -> Result<usize, CameraError> {
    let c = &m.camera;
    let folders: Vec<(&str, &Option<std::path::PathBuf>)> = match c.source {
        CameraSource::Sim => vec![
            ("target_frames", &c.target_frames),
            ("empty_frames", &c.empty_frames),
        ],
        CameraSource::Folder => vec![("folder", &c.folder)],
    };
    let mut images = 0;
    for (key, dir) in folders {
        let dir = dir
            .as_deref()
            .ok_or_else(|| CameraError::Config(format!("camera.{key} is not given")))?;
        images += crate::source::frames::image_paths(dir)?.len();
    }
    Ok(images)
}

impl Camera {
    /// The camera the mission file describes: the `sim` source (target frames over the
    /// target's cell of the mission's grid) or the `folder` source, with images decoded and
    /// converted to the output size and format now.
    pub fn from_mission(m: &MissionFile) -> Result<Camera, CameraError> {
        let c = &m.camera;
        let spec = OutputSpec::from_config(c)?;
        let folder = |key: &str, p: &Option<std::path::PathBuf>| -> Result<FrameSet, CameraError> {
            let dir: &Path = p
                .as_deref()
                .ok_or_else(|| CameraError::Config(format!("camera.{key} is not given")))?;
            FrameSet::load(dir, spec)
        };
        let source: Box<dyn FrameSource> = match c.source {
            CameraSource::Sim => {
                // The mission's grid, the one the planner flies, so the target's cell is the planner's.
                let grid = m.grid()?;
                let target = grid.cell_at(m.world.target_x_m, m.world.target_y_m);
                let target = CellId::try_from(target).map_err(|_| {
                    CameraError::Config(format!("target cell {target} does not fit a cell id"))
                })?;
                Box::new(SimSource::new(
                    folder("target_frames", &c.target_frames)?,
                    folder("empty_frames", &c.empty_frames)?,
                    target,
                    grid.len(),
                    m.world.seed,
                    c.time_scale,
                )?)
            }
            CameraSource::Folder => Box::new(FolderSource::new(folder("folder", &c.folder)?)),
        };
        Ok(Camera::new(source, c.camera_id))
    }

    /// A camera over any source.
    pub fn new(source: Box<dyn FrameSource>, camera_id: u32) -> Camera {
        let now_us = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        Camera {
            source,
            camera_id,
            next_sequence: now_us.max(1),
            stop: Arc::new(AtomicBool::new(false)),
            last_label: String::new(),
        }
    }

    /// Makes a simulated flight end early (with [`CameraError::Stopped`]) when `stop` is set.
    pub fn set_stop_flag(&mut self, stop: Arc<AtomicBool>) {
        self.stop = stop;
    }

    /// The size and format of every frame.
    pub fn spec(&self) -> OutputSpec {
        self.source.spec()
    }

    /// Bytes of one frame; `capture` needs a buffer of exactly this length.
    pub fn frame_bytes(&self) -> usize {
        self.source.spec().frame_bytes()
    }

    /// The sequence the next frame will carry.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence
    }

    /// Which image the last frame showed, for logs (empty before the first frame).
    pub fn last_label(&self) -> &str {
        &self.last_label
    }

    /// Flies to `waypoint`, writes the frame seen there into `out` (every byte) and returns
    /// its header. A bad waypoint is refused with [`CameraError::BadWaypoint`].
    pub fn capture(
        &mut self,
        waypoint: &Waypoint,
        out: &mut [u8],
    ) -> Result<FrameHeader, CameraError> {
        self.capture_with(waypoint, out, &mut || {})
    }

    /// [`Camera::capture`], calling `alive` while the flight is waited for (the stage's
    /// heartbeat).
    pub fn capture_with(
        &mut self,
        waypoint: &Waypoint,
        out: &mut [u8],
        alive: &mut dyn FnMut(),
    ) -> Result<FrameHeader, CameraError> {
        let spec = self.source.spec();
        if out.len() != spec.frame_bytes() {
            return Err(CameraError::BufferSize {
                got: out.len(),
                needed: spec.frame_bytes(),
            });
        }
        check_waypoint(waypoint)?;
        let mut watch = FlightWatch {
            stop: &self.stop,
            alive,
        };
        let shot = self.source.capture(waypoint, out, &mut watch)?;
        let timestamp_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let header = FrameHeader {
            sequence: self.next_sequence,
            timestamp_ns,
            waypoint_sequence: waypoint.sequence,
            mission_time_ns: shot.mission_time_ns,
            x_m: waypoint.x_m,
            y_m: waypoint.y_m,
            altitude_m: waypoint.altitude_m,
            latitude_deg: waypoint.latitude_deg,
            longitude_deg: waypoint.longitude_deg,
            version: WIRE_VERSION,
            cell: waypoint.cell,
            camera_id: self.camera_id,
            width: spec.width,
            height: spec.height,
            stride: spec.stride(),
            pixel_format: spec.format.to_raw(),
            reserved: 0,
        };
        self.next_sequence += 1;
        self.last_label = shot.label;
        Ok(header)
    }
}
