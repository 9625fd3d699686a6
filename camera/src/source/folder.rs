//! Replay of a folder of images, one per waypoint.

use super::{FlightWatch, FrameSet, FrameSource, OutputSpec, Shot, arrival_time_ns};
use crate::CameraError;
use messages::Waypoint;

/// Replays a folder's images in name order: waypoint sequence `s` (from 1) shows image
/// `(s − 1) mod n`. Waypoint sequences are look numbers, so this is the k-th image for the
/// k-th distinct waypoint, wrapping around; a resent waypoint shows its image again, also
/// after a restart. It does not wait for the flight.
#[derive(Debug)]
pub struct FolderSource {
    frames: FrameSet,
}

impl FolderSource {
    /// Replays `frames`.
    pub fn new(frames: FrameSet) -> FolderSource {
        FolderSource { frames }
    }

    /// The image shown at waypoint sequence `sequence`.
    pub fn index(&self, sequence: u64) -> usize {
        (sequence.saturating_sub(1) % self.frames.len() as u64) as usize
    }
}

impl FrameSource for FolderSource {
    fn spec(&self) -> OutputSpec {
        self.frames.spec()
    }

    fn capture(
        &mut self,
        w: &Waypoint,
        out: &mut [u8],
        _watch: &mut FlightWatch<'_>,
    ) -> Result<Shot, CameraError> {
        let index = self.index(w.sequence);
        self.frames.write(index, out);
        Ok(Shot {
            mission_time_ns: arrival_time_ns(w),
            label: self.frames.name(index).to_owned(),
            captured_unix_ns: None,
        })
    }
}
