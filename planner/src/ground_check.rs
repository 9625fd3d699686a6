//! Who answers a positive detection while the drone holds over it: the simulated ground team
//! (the simulated world's truth, at once) or the ground station (its Confirm or Reject comes as
//! a command; without a word within `planner.verdict_wait_ms` the drone searches on).
//!
//! The planner stage asks its [`GroundCheck`] what to do about the held look each time round
//! its loop; the answer's effect (a verdict or a deferral) is a journal record, so a restarted
//! planner replays it and never asks twice.

use crate::online::{PlannedLook, Verdict};
use mission::grid::CellId;
use mission::{GroundCheck as GroundCheckConfig, MissionFile};
use std::time::{Duration, Instant};

/// What to do about the positive look the drone holds over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Answer {
    /// The ground team's verdict, to apply now.
    Verdict(Verdict),
    /// Give up holding: the search goes on and the alert stays open for a late verdict.
    Defer,
    /// Keep holding for at most this long (a verdict may arrive as a command meanwhile).
    Wait(Duration),
}

/// Answers a held positive look.
pub trait GroundCheck {
    /// What to do about `look` now.
    fn answer(&mut self, look: &PlannedLook) -> Answer;
}

/// The simulated ground team: it knows where the target is and answers at once (the Δ_f of
/// the check is charged by the online mission).
#[derive(Clone, Copy, Debug)]
pub struct SimulatedTeam {
    /// The simulated world's target cell.
    pub target: CellId,
}

impl GroundCheck for SimulatedTeam {
    fn answer(&mut self, look: &PlannedLook) -> Answer {
        Answer::Verdict(if look.cell == self.target {
            Verdict::Confirmed
        } else {
            Verdict::Rejected
        })
    }
}

/// The ground station: its verdict comes as a command; the drone holds at most `wait` of wall
/// time per look, counted from the first time it is asked about that look.
#[derive(Clone, Copy, Debug)]
pub struct RemoteGround {
    wait: Duration,
    held: Option<(u64, Instant)>,
}

impl RemoteGround {
    /// A ground station whose word is waited for `wait` per look.
    pub fn new(wait: Duration) -> RemoteGround {
        RemoteGround { wait, held: None }
    }
}

impl GroundCheck for RemoteGround {
    fn answer(&mut self, look: &PlannedLook) -> Answer {
        let since = match self.held {
            Some((sequence, at)) if sequence == look.sequence => at,
            _ => {
                let now = Instant::now();
                self.held = Some((look.sequence, now));
                now
            }
        };
        let waited = since.elapsed();
        if waited >= self.wait {
            Answer::Defer
        } else {
            Answer::Wait(self.wait - waited)
        }
    }
}

/// The ground check the mission file names, with the simulated world's `target`.
pub fn for_mission(mission: &MissionFile, target: CellId) -> Box<dyn GroundCheck> {
    match mission.planner.ground {
        GroundCheckConfig::Simulated => Box::new(SimulatedTeam { target }),
        GroundCheckConfig::Remote => Box::new(RemoteGround::new(Duration::from_millis(
            mission.planner.verdict_wait_ms,
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn look(sequence: u64, cell: CellId) -> PlannedLook {
        PlannedLook {
            sequence,
            cell,
            from: 0,
            visit: 0,
            depart_time_s: 0.0,
        }
    }

    #[test]
    fn the_simulated_team_confirms_only_the_target_cell() {
        let mut team = SimulatedTeam { target: 7 };
        assert_eq!(
            team.answer(&look(1, 7)),
            Answer::Verdict(Verdict::Confirmed)
        );
        assert_eq!(team.answer(&look(2, 8)), Answer::Verdict(Verdict::Rejected));
    }

    #[test]
    fn the_remote_ground_waits_for_its_word_then_defers() {
        let hour = Duration::from_secs(3600);
        let mut patient = RemoteGround::new(hour);
        assert!(matches!(patient.answer(&look(3, 1)), Answer::Wait(left) if left <= hour));
        assert!(matches!(patient.answer(&look(4, 1)), Answer::Wait(_)));
        let mut no_wait = RemoteGround::new(Duration::ZERO);
        assert_eq!(no_wait.answer(&look(3, 1)), Answer::Defer);
    }
}
