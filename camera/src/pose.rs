//! Where the vehicle was when a frame was captured: the autopilot's recent states, and the
//! pose interpolated between the two that bracket a capture time.

use messages::AutopilotState;
use std::collections::VecDeque;

/// States kept: 20 s of a 20 Hz position stream.
const KEPT: usize = 400;

/// A pose at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// WGS84 latitude, degrees.
    pub latitude_deg: f64,
    /// WGS84 longitude, degrees.
    pub longitude_deg: f64,
    /// Height above the launch point, metres.
    pub altitude_m: f64,
    /// East of the area's origin, metres.
    pub x_m: f64,
    /// North of the area's origin, metres.
    pub y_m: f64,
}

/// A pose matched to a capture time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Matched {
    /// The pose.
    pub pose: Pose,
    /// Time from the capture to the nearest state used, nanoseconds: how far the pose had
    /// to be carried (0 when a state has the capture's own time).
    pub gap_ns: u64,
    /// True when two states bracket the capture and the pose lies between them.
    pub interpolated: bool,
}

/// The autopilot's recent states, in the order of their companion time.
#[derive(Debug, Default)]
pub struct PoseTrack {
    states: VecDeque<AutopilotState>,
}

impl PoseTrack {
    /// An empty track.
    pub fn new() -> PoseTrack {
        PoseTrack::default()
    }

    /// Adds a state with a position (others, and ones older than the newest, are dropped).
    pub fn push(&mut self, s: AutopilotState) {
        if !(s.latitude_deg.is_finite() && s.longitude_deg.is_finite()) {
            return;
        }
        if self
            .states
            .back()
            .is_some_and(|last| s.companion_time_ns <= last.companion_time_ns)
        {
            return;
        }
        if self.states.len() == KEPT {
            self.states.pop_front();
        }
        self.states.push_back(s);
    }

    /// Whether a state at or after `t_ns` has come (the capture can be bracketed).
    pub fn covers(&self, t_ns: u64) -> bool {
        self.states
            .back()
            .is_some_and(|s| s.companion_time_ns >= t_ns)
    }

    /// The pose at `t_ns`: linear between the two states that bracket it, else the nearest.
    pub fn at(&self, t_ns: u64) -> Option<Matched> {
        let after = self.states.partition_point(|s| s.companion_time_ns < t_ns);
        let gap = |s: &AutopilotState| s.companion_time_ns.abs_diff(t_ns);
        match (
            after.checked_sub(1).map(|i| &self.states[i]),
            self.states.get(after),
        ) {
            (Some(a), Some(b)) => {
                let span = (b.companion_time_ns - a.companion_time_ns) as f64;
                let f = if span > 0.0 {
                    (t_ns - a.companion_time_ns) as f64 / span
                } else {
                    0.0
                };
                let lerp = |u: f64, v: f64| u + (v - u) * f;
                Some(Matched {
                    pose: Pose {
                        latitude_deg: lerp(a.latitude_deg, b.latitude_deg),
                        longitude_deg: lerp(a.longitude_deg, b.longitude_deg),
                        altitude_m: lerp(a.altitude_m, b.altitude_m),
                        x_m: lerp(a.x_m, b.x_m),
                        y_m: lerp(a.y_m, b.y_m),
                    },
                    gap_ns: gap(a).min(gap(b)),
                    interpolated: true,
                })
            }
            (Some(s), None) | (None, Some(s)) => Some(Matched {
                pose: pose_of(s),
                gap_ns: gap(s),
                interpolated: false,
            }),
            (None, None) => None,
        }
    }
}

fn pose_of(s: &AutopilotState) -> Pose {
    Pose {
        latitude_deg: s.latitude_deg,
        longitude_deg: s.longitude_deg,
        altitude_m: s.altitude_m,
        x_m: s.x_m,
        y_m: s.y_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t_ns: u64, x_m: f64) -> AutopilotState {
        AutopilotState {
            companion_time_ns: t_ns,
            latitude_deg: 47.0 + x_m * 1e-5,
            longitude_deg: 8.0,
            altitude_m: 60.0,
            x_m,
            y_m: 10.0,
            ..AutopilotState::default()
        }
    }

    #[test]
    fn a_capture_between_two_states_gets_the_pose_between_them() {
        let mut track = PoseTrack::new();
        track.push(state(1_000, 0.0));
        track.push(state(2_000, 10.0));
        let m = track.at(1_250).expect("pose");
        assert!(m.interpolated);
        assert!((m.pose.x_m - 2.5).abs() < 1e-12, "{m:?}");
        assert_eq!(m.gap_ns, 250);
        assert!(track.covers(2_000) && !track.covers(2_001));
    }

    #[test]
    fn outside_the_track_the_nearest_state_is_taken_and_its_gap_reported() {
        let mut track = PoseTrack::new();
        assert!(track.at(5).is_none());
        track.push(state(1_000, 0.0));
        track.push(state(2_000, 10.0));
        let late = track.at(2_600).expect("pose");
        assert!(!late.interpolated);
        assert_eq!((late.pose.x_m, late.gap_ns), (10.0, 600));
        let early = track.at(100).expect("pose");
        assert_eq!((early.pose.x_m, early.gap_ns), (0.0, 900));
    }

    #[test]
    fn states_without_a_position_or_out_of_order_are_dropped() {
        let mut track = PoseTrack::new();
        track.push(state(2_000, 10.0));
        track.push(state(1_000, 0.0));
        let mut no_fix = state(3_000, 5.0);
        no_fix.latitude_deg = f64::NAN;
        track.push(no_fix);
        assert_eq!(track.at(3_000).expect("pose").pose.x_m, 10.0);
    }
}
