//! The simulated vehicle and world: flies to each waypoint and shows a real frame there.

use super::{FlightWatch, FrameSet, FrameSource, OutputSpec, Shot, arrival_time_ns};
use crate::CameraError;
use messages::{CellId, Waypoint};
use mission::mix64;
use std::time::{Duration, Instant};

/// Longest single sleep while flying, so that a stop request is seen within this time.
const STOP_CHECK: Duration = Duration::from_millis(50);

/// Which of `n` frames is shown on visit `visit` of cell `cell` in the world of seed `seed`:
/// a pure function of its inputs, so a restarted camera shows the same frame again.
pub fn frame_choice(seed: u64, cell: CellId, visit: u32, n: usize) -> usize {
    let h = mix64(mix64(mix64(seed) ^ u64::from(cell)) ^ u64::from(visit));
    // Multiply-shift maps the hash onto 0..n without the bias of a remainder.
    ((u128::from(h) * n as u128) >> 64) as usize
}

/// The simulated vehicle over the simulated world.
#[derive(Debug)]
pub struct SimSource {
    target_frames: FrameSet,
    empty_frames: FrameSet,
    target_cell: CellId,
    cells: usize,
    seed: u64,
    time_scale: f64,
    /// Sequence of the waypoint the vehicle is over (a resent waypoint is not flown again).
    at: Option<u64>,
}

impl SimSource {
    /// A world with the target in `target_cell` of a grid of `cells` cells; frames are chosen
    /// with `seed`. With `time_scale > 0` each flight really takes flight time / time_scale.
    pub fn new(
        target_frames: FrameSet,
        empty_frames: FrameSet,
        target_cell: CellId,
        cells: usize,
        seed: u64,
        time_scale: f64,
    ) -> Result<SimSource, CameraError> {
        if target_frames.spec() != empty_frames.spec() {
            return Err(CameraError::Config(
                "target and empty frames were prepared for different outputs".into(),
            ));
        }
        if !(time_scale.is_finite() && time_scale >= 0.0) {
            return Err(CameraError::Config(format!(
                "time scale must be 0 or positive, got {time_scale}"
            )));
        }
        Ok(SimSource {
            target_frames,
            empty_frames,
            target_cell,
            cells,
            seed,
            time_scale,
            at: None,
        })
    }

    /// The cell that holds the target.
    pub fn target_cell(&self) -> CellId {
        self.target_cell
    }

    /// Waits the flight's real time; false when `watch` said to stop meanwhile.
    fn fly(&self, w: &Waypoint, watch: &mut FlightWatch<'_>) -> bool {
        let wait = w.flight_wall_time(self.time_scale);
        if wait.is_zero() {
            return true;
        }
        let until = Instant::now() + wait;
        loop {
            if !watch.keep_flying() {
                return false;
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return true;
            }
            std::thread::sleep(left.min(STOP_CHECK));
        }
    }
}

impl FrameSource for SimSource {
    fn spec(&self) -> OutputSpec {
        self.target_frames.spec()
    }

    fn capture(
        &mut self,
        w: &Waypoint,
        out: &mut [u8],
        watch: &mut FlightWatch<'_>,
    ) -> Result<Shot, CameraError> {
        if w.cell as usize >= self.cells {
            return Err(CameraError::BadWaypoint {
                sequence: w.sequence,
                reason: format!(
                    "cell {} is outside the grid of {} cells",
                    w.cell, self.cells
                ),
            });
        }
        if self.at != Some(w.sequence) {
            if !self.fly(w, watch) {
                return Err(CameraError::Stopped {
                    sequence: w.sequence,
                });
            }
            self.at = Some(w.sequence);
        }
        let (set, kind) = if w.cell == self.target_cell {
            (&self.target_frames, "target")
        } else {
            (&self.empty_frames, "empty")
        };
        let index = frame_choice(self.seed, w.cell, w.visit, set.len());
        set.write(index, out);
        Ok(Shot {
            mission_time_ns: arrival_time_ns(w),
            label: format!("{kind}/{}", set.name(index)),
            captured_unix_ns: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_choice_is_reproducible_and_spread() {
        assert_eq!(frame_choice(7, 12, 0, 40), frame_choice(7, 12, 0, 40));
        let mut seen = [0usize; 8];
        for visit in 0..800 {
            let k = frame_choice(7, 12, visit, 8);
            assert!(k < 8);
            seen[k] += 1;
        }
        assert!(seen.iter().all(|&c| c > 60), "{seen:?}");
        let other_seed = (0..32).any(|v| frame_choice(7, 12, v, 8) != frame_choice(8, 12, v, 8));
        assert!(other_seed);
    }
}
