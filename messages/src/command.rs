//! A ground command as the stages mean it, checked once: [`GroundCommand`].
//!
//! A command travels in three forms: the zenoh wire's JSON (`groundlink::wire::CommandMsg`,
//! which converts into a [`GroundCommand`] with `TryFrom`), the iceoryx2 [`Command`] that
//! telemetry hands the planner (built by [`Command::ground`], read back with
//! [`PlannerCommand::try_from`]), and the planner's journal record. Its numbers are checked in
//! one place, [`GroundCommand::check`]; what only the vehicle knows (which alerts are open, the
//! command's age) is checked where that knowledge is.

use crate::wire::{Command, CommandCode};
use crate::{CellId, WIRE_VERSION};
use serde::{Deserialize, Serialize};

/// What the ground team says of a positive detection.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    /// The target is there: the mission ends, found.
    Confirmed,
    /// A false alarm: the cell is ruled out and the search goes on.
    Rejected,
}

/// A new prior from the ground: one Gaussian bump plus a uniform share (local metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PriorUpdate {
    /// Mean east, metres.
    pub x_m: f64,
    /// Mean north, metres.
    pub y_m: f64,
    /// Standard deviation, metres.
    pub sigma_m: f64,
    /// Share of the mass spread evenly, in [0, 1).
    pub uniform_weight: f64,
}

/// The search area a command's numbers must fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandArea {
    /// Cells in the grid.
    pub cells: u32,
    /// Extent east, metres.
    pub width_m: f64,
    /// Extent north, metres.
    pub height_m: f64,
}

/// What a ground command asks of the mission (its id travels beside it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GroundCommand {
    /// The ground's verdict on the alert of `look` at `cell`.
    Verdict {
        /// The alert's look (counts from 1).
        look: u64,
        /// Its cell, checked against the look's.
        cell: CellId,
        /// The verdict.
        verdict: Verdict,
    },
    /// Stop the search: hold (`home` false) or fly back to the start.
    Stop {
        /// Fly back to the start.
        home: bool,
    },
    /// Replace the prior.
    NewPrior(PriorUpdate),
}

/// What a wire [`Command`] asks of the planner.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlannerCommand {
    /// A command from the ground.
    Ground(GroundCommand),
    /// Telemetry (re)joined: publish the whole map and every open alert again.
    Sync,
}

/// Why a command cannot be taken as it is; nothing changes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// The sender speaks another wire version.
    #[error("wire version {0} (expected {WIRE_VERSION})")]
    Version(u32),
    /// The kind is not one this version knows.
    #[error("unknown command kind {0}")]
    UnknownKind(u32),
    /// A field the kind needs is missing.
    #[error("{kind} needs `{fields}`")]
    Missing {
        /// The command's kind.
        kind: &'static str,
        /// The fields it needs.
        fields: &'static str,
    },
    /// A field the kind does not take is there.
    #[error("{kind} takes no `{fields}`")]
    Extra {
        /// The command's kind.
        kind: &'static str,
        /// The fields it does not take.
        fields: &'static str,
    },
    /// Looks count from 1.
    #[error("`look` counts from 1")]
    LookZero,
    /// The cell is not in the grid.
    #[error("cell {cell} is outside the grid of {cells} cells")]
    CellOutside {
        /// The cell named.
        cell: CellId,
        /// Cells in the grid.
        cells: u32,
    },
    /// The prior's centre is not a finite point.
    #[error("prior centre ({x_m}, {y_m}) m is not a finite point")]
    PriorNotFinite {
        /// Its east.
        x_m: f64,
        /// Its north.
        y_m: f64,
    },
    /// The prior's centre lies outside the area.
    #[error("prior centre ({x_m}, {y_m}) m lies outside the area of {width_m} m × {height_m} m")]
    PriorOutside {
        /// Its east.
        x_m: f64,
        /// Its north.
        y_m: f64,
        /// The area's extent east.
        width_m: f64,
        /// The area's extent north.
        height_m: f64,
    },
    /// The prior's spread is not a positive number.
    #[error("prior sigma_m must be positive, got {0}")]
    PriorSigma(f64),
    /// The prior's uniform share is outside [0, 1).
    #[error("prior uniform_weight must lie in [0, 1), got {0}")]
    PriorUniformWeight(f64),
}

impl PriorUpdate {
    /// Checks the values, and that the centre lies inside `area` when it is known.
    pub fn check(&self, area: Option<&CommandArea>) -> Result<(), CommandError> {
        if !(self.x_m.is_finite() && self.y_m.is_finite()) {
            return Err(CommandError::PriorNotFinite {
                x_m: self.x_m,
                y_m: self.y_m,
            });
        }
        if let Some(a) = area {
            let inside =
                (0.0..=a.width_m).contains(&self.x_m) && (0.0..=a.height_m).contains(&self.y_m);
            if !inside {
                return Err(CommandError::PriorOutside {
                    x_m: self.x_m,
                    y_m: self.y_m,
                    width_m: a.width_m,
                    height_m: a.height_m,
                });
            }
        }
        if !(self.sigma_m.is_finite() && self.sigma_m > 0.0) {
            return Err(CommandError::PriorSigma(self.sigma_m));
        }
        if !(0.0..1.0).contains(&self.uniform_weight) {
            return Err(CommandError::PriorUniformWeight(self.uniform_weight));
        }
        Ok(())
    }
}

impl GroundCommand {
    /// Checks the command's numbers: a look counts from 1, and, when `area` is known, the
    /// cell lies in the grid; a prior as [`PriorUpdate::check`] says.
    pub fn check(&self, area: Option<&CommandArea>) -> Result<(), CommandError> {
        match *self {
            GroundCommand::Verdict { look, cell, .. } => {
                if look == 0 {
                    return Err(CommandError::LookZero);
                }
                match area {
                    Some(a) if cell >= a.cells => Err(CommandError::CellOutside {
                        cell,
                        cells: a.cells,
                    }),
                    _ => Ok(()),
                }
            }
            GroundCommand::Stop { .. } => Ok(()),
            GroundCommand::NewPrior(p) => p.check(area),
        }
    }
}

impl Command {
    /// The wire form of `command` with the ground's `id` and issue time.
    pub fn ground(id: u64, issued_unix_ms: u64, command: &GroundCommand) -> Command {
        let mut out = Command {
            id,
            issued_unix_ms,
            version: WIRE_VERSION,
            ..Command::default()
        };
        let code = match *command {
            GroundCommand::Verdict {
                look,
                cell,
                verdict,
            } => {
                out.look = look;
                out.cell = cell;
                match verdict {
                    Verdict::Confirmed => CommandCode::Confirm,
                    Verdict::Rejected => CommandCode::Reject,
                }
            }
            GroundCommand::Stop { home: false } => CommandCode::Abort,
            GroundCommand::Stop { home: true } => CommandCode::ReturnHome,
            GroundCommand::NewPrior(p) => {
                out.prior_x_m = p.x_m;
                out.prior_y_m = p.y_m;
                out.prior_sigma_m = p.sigma_m;
                out.prior_uniform_weight = p.uniform_weight;
                CommandCode::NewPrior
            }
        };
        out.kind = code as u32;
        out
    }

    /// The request telemetry sends a (re)started planner for its whole state.
    pub fn sync() -> Command {
        Command {
            kind: CommandCode::Sync as u32,
            version: WIRE_VERSION,
            ..Command::default()
        }
    }
}

impl TryFrom<&Command> for PlannerCommand {
    type Error = CommandError;

    /// Reads a wire command: its version, its kind, and its numbers
    /// ([`GroundCommand::check`], without the area, which the planner checks on its grid).
    fn try_from(c: &Command) -> Result<PlannerCommand, CommandError> {
        if c.version != WIRE_VERSION {
            return Err(CommandError::Version(c.version));
        }
        let verdict = |verdict| GroundCommand::Verdict {
            look: c.look,
            cell: c.cell,
            verdict,
        };
        let command = match CommandCode::from_raw(c.kind) {
            None => return Err(CommandError::UnknownKind(c.kind)),
            Some(CommandCode::Sync) => return Ok(PlannerCommand::Sync),
            Some(CommandCode::Confirm) => verdict(Verdict::Confirmed),
            Some(CommandCode::Reject) => verdict(Verdict::Rejected),
            Some(CommandCode::Abort) => GroundCommand::Stop { home: false },
            Some(CommandCode::ReturnHome) => GroundCommand::Stop { home: true },
            Some(CommandCode::NewPrior) => GroundCommand::NewPrior(PriorUpdate {
                x_m: c.prior_x_m,
                y_m: c.prior_y_m,
                sigma_m: c.prior_sigma_m,
                uniform_weight: c.prior_uniform_weight,
            }),
        };
        command.check(None)?;
        Ok(PlannerCommand::Ground(command))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AREA: CommandArea = CommandArea {
        cells: 100,
        width_m: 300.0,
        height_m: 250.0,
    };

    fn prior(x_m: f64, sigma_m: f64, uniform_weight: f64) -> PriorUpdate {
        PriorUpdate {
            x_m,
            y_m: 100.0,
            sigma_m,
            uniform_weight,
        }
    }

    #[test]
    fn every_command_survives_the_wire_form() {
        let commands = [
            GroundCommand::Verdict {
                look: 7,
                cell: 42,
                verdict: Verdict::Confirmed,
            },
            GroundCommand::Verdict {
                look: 8,
                cell: 3,
                verdict: Verdict::Rejected,
            },
            GroundCommand::Stop { home: false },
            GroundCommand::Stop { home: true },
            GroundCommand::NewPrior(prior(120.0, 30.0, 0.2)),
        ];
        for c in commands {
            let wire = Command::ground(5, 1_000, &c);
            assert_eq!((wire.id, wire.issued_unix_ms), (5, 1_000));
            assert_eq!(
                PlannerCommand::try_from(&wire),
                Ok(PlannerCommand::Ground(c))
            );
        }
        assert_eq!(
            PlannerCommand::try_from(&Command::sync()),
            Ok(PlannerCommand::Sync)
        );
    }

    #[test]
    fn a_wire_command_of_another_version_or_kind_is_refused() {
        let mut c = Command::sync();
        c.version = WIRE_VERSION + 1;
        assert_eq!(
            PlannerCommand::try_from(&c),
            Err(CommandError::Version(WIRE_VERSION + 1))
        );
        let mut c = Command::sync();
        c.kind = 99;
        assert_eq!(
            PlannerCommand::try_from(&c),
            Err(CommandError::UnknownKind(99))
        );
    }

    #[test]
    fn the_numbers_are_checked_against_the_area_when_it_is_known() {
        let verdict = |look, cell| GroundCommand::Verdict {
            look,
            cell,
            verdict: Verdict::Rejected,
        };
        assert_eq!(verdict(0, 1).check(None), Err(CommandError::LookZero));
        assert_eq!(verdict(1, 100).check(None), Ok(()));
        assert_eq!(
            verdict(1, 100).check(Some(&AREA)),
            Err(CommandError::CellOutside {
                cell: 100,
                cells: 100
            })
        );
        assert_eq!(verdict(1, 99).check(Some(&AREA)), Ok(()));

        let new = |p| GroundCommand::NewPrior(p);
        assert_eq!(new(prior(301.0, 30.0, 0.0)).check(None), Ok(()));
        assert!(matches!(
            new(prior(301.0, 30.0, 0.0)).check(Some(&AREA)),
            Err(CommandError::PriorOutside { .. })
        ));
        assert!(matches!(
            new(prior(f64::NAN, 30.0, 0.0)).check(None),
            Err(CommandError::PriorNotFinite { .. })
        ));
        assert_eq!(
            new(prior(10.0, 0.0, 0.0)).check(None),
            Err(CommandError::PriorSigma(0.0))
        );
        assert_eq!(
            new(prior(10.0, 5.0, 1.0)).check(None),
            Err(CommandError::PriorUniformWeight(1.0))
        );
        assert_eq!(new(prior(10.0, 5.0, 0.99)).check(Some(&AREA)), Ok(()));
    }
}
