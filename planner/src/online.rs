//! A mission flown online: observations arrive one at a time from outside (the detector of a
//! real or simulated vehicle), instead of from the simulator's sensor in [`crate::sim`].
//!
//! [`OnlineMission`] holds the belief, the planner, the mission clock and energy, and the look
//! it waits for. The planner is asked for a cell exactly once per look ([`OnlineMission::pending`]
//! returns the same look until its observation is applied), so planners whose internal
//! counters assume one observation per call do not drift when a frame is lost, resent or
//! answered twice: a repeated observation of an applied look is recognised by its sequence
//! number and ignored.
//!
//! A look enters the map and may call a ground check as the mission's [`LookPolicy`] says:
//! the paper's (every positive detection is checked) or the posterior policy (every look enters
//! the map with its score's likelihood ratio, and the ground is called when the cell's
//! posterior reaches the check level). For a check the mission waits, hovering, for a
//! [`Verdict`]. Confirmed: the target is found (the clock stops at the look, as in
//! [`crate::sim`]). Rejected: the cell is ruled out ([`Belief::reject_false_alarm`]), the check's
//! Δ_f is charged at hover power, and the search goes on.
//!
//! Every state change is a [`LookRecord`]; replaying the records of a journal on a fresh mission
//! rebuilds the same state exactly (the planners are deterministic), which is how the planner
//! stage recovers after a restart. The planner is asked for the next look as soon as one may be
//! planned (at the start, and right after the record that frees the drone), never later, so
//! that a record that arrives while the drone flies (another vehicle's look, a late verdict)
//! enters the next decision, not the one already taken, live and in a replay alike.
//!
//! **In a fleet** ([`OnlineMission::with_fleet`]) the mission also keeps a
//! [`FleetState`]: each own look and verdict becomes an own [`Observation`] to share
//! ([`OnlineMission::take_unsent_observations`]), another vehicle's record is checked
//! ([`OnlineMission::fleet_record`]), journaled and applied once by its key (a look multiplies
//! its cell, a rejection rules it out, a confirmation ends this mission too, found by that
//! vehicle), the others' claims are left to them when the planner decides, and the own claim
//! is exposed after each decision ([`OnlineMission::take_claim`]).

use crate::belief::{Belief, SensorModel};
use crate::energy::FlightEnergy;
use crate::evidence::{LookPolicy, Reading, Step};
use crate::fleet::{self, FleetClaim, FleetRefused, FleetSpec, FleetState, Incoming, Observation};
use crate::planners::Kinematics;
use crate::planners::{Planner, PlannerError, PlannerKind, SearchState};
use crate::prior::{Gaussian2, MixtureSpec, Prior, PriorError};
use messages::{CommandArea, FleetRecord};
pub use messages::{GroundCommand, PriorUpdate, Verdict};
use mission::grid::{CellId, Grid};
pub use mission::result::MissionEnd;
pub use mission::result::PersonPoint;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// The parameters of a mission that are the same for every planner.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MissionParams {
    /// Cruise speed and hover time per photo.
    pub kinematics: Kinematics,
    /// Extra time per false alarm while the ground team checks the cell, seconds. The drone
    /// hovers meanwhile (charged at hover power).
    pub false_alarm_delay_s: f64,
    /// The mission is abandoned when its clock passes this, seconds.
    pub time_limit_s: f64,
    /// The mission is abandoned when the propulsion energy passes this, joules.
    pub energy_budget_j: f64,
    /// Power at cruise and in hover.
    pub energy: FlightEnergy,
}

/// The prior over `grid` of a ground's new prior: refused when the bump's centre lies outside
/// the area or a value is out of range ([`PriorUpdate::check`]).
pub fn prior_from_update(update: &PriorUpdate, grid: &Grid) -> Result<Prior, PriorError> {
    let area = CommandArea {
        cells: u32::try_from(grid.len()).unwrap_or(u32::MAX),
        width_m: grid.cols as f64 * grid.cell_w,
        height_m: grid.rows as f64 * grid.cell_h,
    };
    update.check(Some(&area))?;
    Prior::mixture(
        grid,
        &MixtureSpec {
            components: vec![Gaussian2 {
                mean_x: update.x_m,
                mean_y: update.y_m,
                sigma_x: update.sigma_m,
                sigma_y: update.sigma_m,
                rho: 0.0,
                weight: 1.0,
            }],
            uniform_weight: update.uniform_weight,
        },
    )
}

/// Why a ground command was refused; the mission is unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandRefused {
    /// Id 0 is reserved for commands that could not be read.
    #[error("command id 0 is reserved")]
    NoId,
    /// The mission is over.
    #[error("the mission has ended ({0:?})")]
    Ended(MissionEnd),
    /// No alert of that look waits for a verdict.
    #[error("look {look} has no open alert (open: {open:?})")]
    NoOpenAlert {
        /// The look named.
        look: u64,
        /// The looks whose alerts are open.
        open: Vec<u64>,
    },
    /// The cell does not match the alert's.
    #[error("look {look} photographed cell {expected}, the command names cell {got}")]
    WrongCell {
        /// The look.
        look: u64,
        /// Its cell.
        expected: CellId,
        /// The cell named.
        got: CellId,
    },
    /// The new prior cannot be built.
    #[error("new prior refused: {0}")]
    BadPrior(#[source] PriorError),
}

/// Why a new prior could not replace the old one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NewPriorError {
    /// The prior itself.
    #[error(transparent)]
    Prior(#[from] PriorError),
    /// The planner or its belief on the new prior.
    #[error(transparent)]
    Planner(#[from] PlannerError),
}

/// How an open alert stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AlertStatus {
    /// The drone holds over the cell for the ground's word.
    Open,
    /// No word came in time; the search went on.
    Deferred,
}

/// What the map holds from one look, so that a new prior can be combined with the evidence.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Evidence {
    Nothing,
    /// A look of the posterior policy, with its likelihood ratio.
    Ratio(f64),
    Unverified,
    RuledOut,
}

/// One entry of a mission's history, in the order applied.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LookRecord {
    /// The photo of look `sequence` at `cell` was classified: `detected` or not.
    Look {
        /// Look number, from 1.
        sequence: u64,
        /// The cell photographed.
        cell: CellId,
        /// Whether the detector reported the target.
        detected: bool,
        /// The detector's score (absent in journals written before scores were kept; the
        /// posterior policy needs it).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        score: Option<f64>,
        /// Where the detector's strongest person stood on the ground, when it gave one.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        person: Option<PersonPoint>,
    },
    /// The ground's answer to the positive detection of look `sequence`.
    Verdict {
        /// The look the verdict is about.
        sequence: u64,
        /// The answer.
        verdict: Verdict,
        /// The ground command that carried it (none from the simulated ground team).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        command: Option<u64>,
    },
    /// No verdict on the open check of look `sequence` came in time: the search goes on with
    /// the detection as unverified evidence, and the alert stays open.
    Deferred {
        /// The look.
        sequence: u64,
    },
    /// The ground stopped the search.
    Stop {
        /// The command.
        command: u64,
        /// Fly back to the start.
        home: bool,
    },
    /// The ground replaced the prior.
    NewPrior {
        /// The command.
        command: u64,
        /// The new prior.
        prior: PriorUpdate,
    },
    /// (fleet) Another vehicle's observation, applied once by its key (vehicle, sequence).
    Fleet(Observation),
    /// (fleet) Another vehicle's claim, heard at this mission's clock when applied.
    Claim(FleetClaim),
}

impl LookRecord {
    /// The ground command the record carries out, if any.
    pub fn command(&self) -> Option<u64> {
        match *self {
            LookRecord::Verdict { command, .. } => command,
            LookRecord::Stop { command, .. } | LookRecord::NewPrior { command, .. } => {
                Some(command)
            }
            LookRecord::Look { .. }
            | LookRecord::Deferred { .. }
            | LookRecord::Fleet(_)
            | LookRecord::Claim(_) => None,
        }
    }
}

/// A look the mission wants: fly from `from` to `cell` and photograph it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedLook {
    /// Look number, from 1.
    pub sequence: u64,
    /// The cell to photograph.
    pub cell: CellId,
    /// The cell the drone leaves from.
    pub from: CellId,
    /// Photos of `cell` taken before this one.
    pub visit: u32,
    /// Mission clock when the drone leaves, seconds.
    pub depart_time_s: f64,
}

/// What applying an observation did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Applied {
    /// Nothing seen: the map was updated (eq. `updateprob`); the cell's probability went from
    /// `p_before` to `p_after`.
    Updated {
        /// The cell's probability before.
        p_before: f64,
        /// The cell's probability after.
        p_after: f64,
    },
    /// A detection: the mission waits for the ground's verdict on this look.
    AwaitingVerdict,
    /// The observation was of a look already applied (a resent or replayed message): ignored.
    Duplicate,
}

/// Why an observation or verdict was refused; the mission is unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    /// Its sequence is ahead of the look the mission waits for.
    #[error("observation for look {got}, but the mission waits for look {expected}")]
    UnknownLook {
        /// The look the mission waits for.
        expected: u64,
        /// The look the observation names.
        got: u64,
    },
    /// It names another cell than the look's.
    #[error(
        "observation for look {sequence} names cell {got}, but that look photographs cell {expected}"
    )]
    WrongCell {
        /// The look.
        sequence: u64,
        /// The look's cell.
        expected: CellId,
        /// The cell named.
        got: CellId,
    },
    /// The cell does not exist.
    #[error("cell {cell} is outside the grid of {cells} cells")]
    UnknownCell {
        /// The cell named.
        cell: CellId,
        /// Cells in the grid.
        cells: usize,
    },
    /// A verdict for a look that is not waiting for one.
    #[error("verdict for look {got}, but {waiting}")]
    NoSuchCheck {
        /// The look named.
        got: u64,
        /// What the mission waits for instead.
        waiting: String,
    },
    /// The mission has already ended.
    #[error("the mission has ended ({0:?})")]
    Ended(MissionEnd),
    /// The posterior check policy was given a look without its score.
    #[error("look {sequence}: the posterior check policy needs the detector's score")]
    NoScore {
        /// The look.
        sequence: u64,
    },
    /// A journaled new prior does not build on this mission.
    #[error("journal record {record:?}: {source}")]
    NewPrior {
        /// The record.
        record: Box<LookRecord>,
        /// Why the prior did not build.
        source: Box<NewPriorError>,
    },
    /// A journaled record of the fleet does not apply on this mission.
    #[error("journal record {record:?}: {source}")]
    Fleet {
        /// The record.
        record: Box<LookRecord>,
        /// Why it does not apply.
        source: Box<FleetRefused>,
    },
    /// A journal record does not follow from the state (a journal of another mission, or a
    /// planner that is not deterministic).
    #[error("journal record {record:?} does not follow: {why}")]
    Diverged {
        /// The record.
        record: Box<LookRecord>,
        /// What the mission expected.
        why: String,
    },
}

/// Everything a mission is set up from.
pub struct MissionSpec {
    /// The cell grid.
    pub grid: Grid,
    /// The prior over cells.
    pub prior: Prior,
    /// The planner to fly.
    pub planner: PlannerKind,
    /// The detector's error rates the planner's update assumes (from the model card).
    pub sensor: SensorModel,
    /// How a look enters the map and when it calls the ground team.
    pub policy: LookPolicy,
    /// Kinematics, Δ_f, limits and energy model.
    pub params: MissionParams,
    /// The cell the drone starts over.
    pub start: CellId,
}

/// The mission clock and energy: what each flight, hover and ground check costs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MissionClock {
    /// Mission time, seconds.
    pub time_s: f64,
    /// Propulsion energy, joules.
    pub energy_j: f64,
}

impl MissionClock {
    /// Time (s) and energy (J) of a flight of `distance_m` at cruise speed and the hover for
    /// one photo.
    pub fn look_cost(distance_m: f64, params: &MissionParams) -> (f64, f64) {
        let kin = params.kinematics;
        (
            distance_m / kin.speed_mps + kin.hover_s,
            params.energy.cruise_j(distance_m) + params.energy.hover_j(kin.hover_s),
        )
    }

    /// Charges `time_s` and `energy_j`.
    pub fn charge(&mut self, time_s: f64, energy_j: f64) {
        self.time_s += time_s;
        self.energy_j += energy_j;
    }

    /// A flight of `distance_m` at cruise speed and the hover for one photo.
    pub fn fly_and_photograph(&mut self, distance_m: f64, params: &MissionParams) {
        let (t, e) = Self::look_cost(distance_m, params);
        self.charge(t, e);
    }

    /// A ground check of a false alarm: Δ_f of hover.
    pub fn ground_check(&mut self, params: &MissionParams) {
        let delay = params.false_alarm_delay_s;
        self.charge(delay, params.energy.hover_j(delay));
    }

    /// The limit passed, if any (energy first, as in [`crate::sim::run_mission`]).
    pub fn limit_passed(&self, params: &MissionParams) -> Option<MissionEnd> {
        if self.energy_j > params.energy_budget_j {
            Some(MissionEnd::EnergyBudget)
        } else if self.time_s > params.time_limit_s {
            Some(MissionEnd::TimeLimit)
        } else {
            None
        }
    }
}

/// A mission in flight, fed one observation at a time.
pub struct OnlineMission {
    grid: Grid,
    kind: PlannerKind,
    belief: Belief,
    policy: LookPolicy,
    planner: Box<dyn Planner>,
    start: CellId,
    deferred: Vec<PlannedLook>,
    evidence: Vec<(u64, CellId, Evidence)>,
    commands: BTreeSet<u64>,
    found_cell: Option<CellId>,
    home: bool,
    params: MissionParams,
    clock: MissionClock,
    current: CellId,
    visits: Vec<u32>,
    pending: Option<PlannedLook>,
    awaiting: Option<PlannedLook>,
    applied: u64,
    false_alarms: u32,
    end: Option<MissionEnd>,
    path: Vec<CellId>,
    undetected: f64,
    fleet: Option<FleetState>,
    found_by: Option<String>,
}

impl OnlineMission {
    /// A mission at its start, over `spec.start`, with the prior as belief; fails when the
    /// planner cannot be set up on this grid (e.g. a window larger than the grid).
    pub fn new(spec: MissionSpec) -> Result<OnlineMission, PlannerError> {
        let belief = spec.planner.belief(&spec.grid, &spec.prior, spec.sensor)?;
        let planner = spec.planner.build(&spec.grid, &belief, spec.start)?;
        let mut mission = OnlineMission {
            visits: vec![0; spec.grid.len()],
            grid: spec.grid,
            kind: spec.planner,
            belief,
            policy: spec.policy,
            planner,
            start: spec.start,
            deferred: Vec::new(),
            evidence: Vec::new(),
            commands: BTreeSet::new(),
            found_cell: None,
            home: false,
            params: spec.params,
            clock: MissionClock::default(),
            current: spec.start,
            pending: None,
            awaiting: None,
            applied: 0,
            false_alarms: 0,
            end: None,
            path: Vec::new(),
            undetected: 1.0,
            fleet: None,
            found_by: None,
        };
        mission.decide();
        Ok(mission)
    }

    /// The same mission flown as one vehicle of a fleet: it shares its looks and verdicts,
    /// takes the others' and leaves their claims to them. Call it before any record is
    /// applied; the first look, already planned, is the first claim.
    pub fn with_fleet(mut self, spec: FleetSpec) -> OnlineMission {
        let mut state = FleetState::new(spec);
        if let Some(look) = self.pending {
            state.decided(self.planner.plan(), look.cell);
        }
        self.fleet = Some(state);
        self
    }

    /// The look the mission waits for: the planner is asked once per look and the same look
    /// is returned until its observation is applied; `None` while a verdict is awaited or once
    /// the mission has ended.
    pub fn pending(&mut self) -> Option<PlannedLook> {
        if self.end.is_some() || self.awaiting.is_some() {
            return None;
        }
        self.decide();
        self.pending
    }

    /// Asks the planner for the next look when one may be planned and none is: with the
    /// cells the other vehicles of a fleet claim now left to them, and the planner's plan
    /// kept as the own claim.
    fn decide(&mut self) {
        if self.end.is_some() || self.awaiting.is_some() || self.pending.is_some() {
            return;
        }
        let claimed = self
            .fleet
            .as_ref()
            .map_or_else(Vec::new, |f| f.claimed(self.clock.time_s));
        let cell = self.planner.next_cell(&SearchState {
            claimed: &claimed,
            grid: &self.grid,
            belief: &self.belief,
            current: self.current,
            kinematics: self.params.kinematics,
        });
        if let Some(f) = &mut self.fleet {
            f.decided(self.planner.plan(), cell);
        }
        self.pending = Some(PlannedLook {
            sequence: self.applied + 1,
            cell,
            from: self.current,
            visit: self.visits[cell],
            depart_time_s: self.clock.time_s,
        });
    }

    /// Shares an own observation with the fleet (nothing alone).
    fn share(&mut self, cell: CellId, evidence: fleet::Evidence) {
        if let Some(f) = &mut self.fleet {
            f.share(cell, evidence);
        }
    }

    /// Checks an observation of look `sequence` at `cell` without applying it: `Ok(true)` when
    /// it is the pending look's, `Ok(false)` for a look already applied (a resent or replayed
    /// message, to be ignored), an error for anything else. The planner stage journals an
    /// observation between this check and [`OnlineMission::observe`].
    pub fn check(&mut self, sequence: u64, cell: CellId) -> Result<bool, ObservationError> {
        if cell >= self.grid.len() {
            return Err(ObservationError::UnknownCell {
                cell,
                cells: self.grid.len(),
            });
        }
        if sequence <= self.applied {
            return Ok(false);
        }
        if let Some(end) = self.end {
            return Err(ObservationError::Ended(end));
        }
        let look = match self.pending() {
            Some(look) => look,
            None => {
                return Err(ObservationError::UnknownLook {
                    expected: self.applied,
                    got: sequence,
                });
            }
        };
        if sequence != look.sequence {
            return Err(ObservationError::UnknownLook {
                expected: look.sequence,
                got: sequence,
            });
        }
        if cell != look.cell {
            return Err(ObservationError::WrongCell {
                sequence,
                expected: look.cell,
                got: cell,
            });
        }
        Ok(true)
    }

    /// Applies the detector's yes/no for look `sequence` at `cell` (no score: the paper's
    /// policy only); see [`OnlineMission::observe_reading`].
    pub fn observe(
        &mut self,
        sequence: u64,
        cell: CellId,
        detected: bool,
    ) -> Result<Applied, ObservationError> {
        let reading = Reading {
            positive: detected,
            score: None,
        };
        self.observe_reading(sequence, cell, reading)
    }

    /// Applies the detector's answer for look `sequence` at `cell` through the mission's
    /// [`LookPolicy`]: the map takes the look, or the mission waits for the ground's verdict.
    /// A look already applied is a [`Applied::Duplicate`]; anything else that does not match
    /// the pending look is refused (see [`OnlineMission::check`]), as is a look without a
    /// score under the posterior policy, and changes nothing.
    pub fn observe_reading(
        &mut self,
        sequence: u64,
        cell: CellId,
        reading: Reading,
    ) -> Result<Applied, ObservationError> {
        if !self.check(sequence, cell)? {
            return Ok(Applied::Duplicate);
        }
        let Some(look) = self.pending else {
            return Ok(Applied::Duplicate);
        };
        let posterior = matches!(self.policy, LookPolicy::Posterior { .. });
        if posterior && reading.score.is_none() {
            return Err(ObservationError::NoScore { sequence });
        }
        self.pending = None;
        self.applied = sequence;
        let distance = self.grid.distance(self.current, cell);
        self.clock.fly_and_photograph(distance, &self.params);
        self.current = cell;
        self.visits[cell] += 1;
        self.path.push(cell);
        let p_before = self.belief.p(cell);
        let step = self
            .policy
            .apply(&mut self.belief, cell, reading)
            .map_err(|_| ObservationError::NoScore { sequence })?;
        let evidence = |ratio| {
            if posterior {
                Evidence::Ratio(ratio)
            } else {
                Evidence::Nothing
            }
        };
        let (Step::Check { ratio } | Step::Updated { ratio }) = step;
        self.share(cell, fleet::Evidence::Look { ratio });
        match step {
            Step::Check { ratio } => {
                if posterior {
                    self.evidence.push((sequence, cell, evidence(ratio)));
                }
                self.awaiting = Some(look);
                Ok(Applied::AwaitingVerdict)
            }
            Step::Updated { ratio } => {
                self.undetected *= 1.0 - (1.0 - self.belief.sensor().e_d) * p_before;
                self.evidence.push((sequence, cell, evidence(ratio)));
                self.end = self.clock.limit_passed(&self.params);
                self.decide();
                Ok(Applied::Updated {
                    p_before,
                    p_after: self.belief.p(cell),
                })
            }
        }
    }

    /// Applies the ground's verdict on the positive detection of look `sequence`: the open
    /// check the drone holds for, or a deferred one (a late verdict). Confirmed ends the
    /// mission, found at the alert's cell. Rejected rules the cell out; Δ_f is charged when the
    /// drone held for this check now (a deferred check paid it when it was deferred).
    pub fn verdict(
        &mut self,
        sequence: u64,
        verdict: Verdict,
    ) -> Result<Applied, ObservationError> {
        let held = self.awaiting.filter(|l| l.sequence == sequence);
        let deferred = self.deferred.iter().position(|l| l.sequence == sequence);
        let look = match (held, deferred) {
            (Some(look), _) => look,
            (None, Some(i)) => self.deferred[i],
            (None, None) => {
                if sequence <= self.applied && self.end.is_none() && self.awaiting.is_none() {
                    return Ok(Applied::Duplicate);
                }
                return Err(ObservationError::NoSuchCheck {
                    got: sequence,
                    waiting: match (self.end, self.awaiting) {
                        (Some(end), _) => format!("the mission has ended ({end:?})"),
                        (None, Some(l)) => {
                            format!("the open ground check is for look {}", l.sequence)
                        }
                        (None, None) => "no ground check is open".into(),
                    },
                });
            }
        };
        if let Some(end) = self.end {
            return Err(ObservationError::Ended(end));
        }
        if held.is_some() {
            self.awaiting = None;
        } else if let Some(i) = deferred {
            self.deferred.remove(i);
        }
        let cell = look.cell;
        let p_before = self.belief.p(cell);
        self.share(cell, fleet::Evidence::Verdict(verdict));
        match verdict {
            Verdict::Confirmed => {
                self.end = Some(MissionEnd::Found);
                self.found_cell = Some(cell);
                Ok(Applied::Updated {
                    p_before,
                    p_after: p_before,
                })
            }
            Verdict::Rejected => {
                self.false_alarms += 1;
                if held.is_some() {
                    self.clock.ground_check(&self.params);
                    self.undetected *= 1.0 - p_before;
                    self.evidence.push((sequence, cell, Evidence::RuledOut));
                } else if let Some(e) = self.evidence.iter_mut().find(|e| e.0 == sequence) {
                    e.2 = Evidence::RuledOut;
                }
                // A look already asked for stays as planned: the planner is asked once per look.
                self.belief.reject_false_alarm(cell);
                self.end = self.clock.limit_passed(&self.params);
                self.decide();
                Ok(Applied::Updated {
                    p_before,
                    p_after: self.belief.p(cell),
                })
            }
        }
    }

    /// Gives up holding for the open check of look `sequence`: Δ_f of hover is charged, the
    /// detection enters the map as unverified evidence ([`Belief::observe_detection`]; under
    /// the posterior policy the look's evidence is in the map already), the alert stays open
    /// for a late verdict, and the search goes on.
    pub fn defer(&mut self, sequence: u64) -> Result<Applied, ObservationError> {
        let Some(look) = self.awaiting.filter(|l| l.sequence == sequence) else {
            return Err(ObservationError::NoSuchCheck {
                got: sequence,
                waiting: "no ground check is open for that look".into(),
            });
        };
        self.awaiting = None;
        self.deferred.push(look);
        self.clock.ground_check(&self.params);
        let p_before = self.belief.p(look.cell);
        if self.policy == LookPolicy::EveryPositive {
            self.belief.observe_detection(look.cell);
            self.evidence
                .push((sequence, look.cell, Evidence::Unverified));
        }
        self.end = self.clock.limit_passed(&self.params);
        self.decide();
        Ok(Applied::Updated {
            p_before,
            p_after: self.belief.p(look.cell),
        })
    }

    /// Checks a ground command against the mission: `Ok(Some(record))` is the journal record
    /// that carries it out, `Ok(None)` a command already applied (a resent one), an error a
    /// refusal with the reason. Nothing changes until the record is applied with
    /// [`OnlineMission::replay`].
    pub fn command_record(
        &self,
        id: u64,
        command: &GroundCommand,
    ) -> Result<Option<LookRecord>, CommandRefused> {
        if id == 0 {
            return Err(CommandRefused::NoId);
        }
        if self.commands.contains(&id) {
            return Ok(None);
        }
        if let Some(end) = self.end {
            return Err(CommandRefused::Ended(end));
        }
        Ok(Some(match *command {
            GroundCommand::Verdict {
                look,
                cell,
                verdict,
            } => {
                let Some((alert, _)) = self
                    .open_alerts()
                    .into_iter()
                    .find(|a| a.0.sequence == look)
                else {
                    return Err(CommandRefused::NoOpenAlert {
                        look,
                        open: self.open_alerts().iter().map(|a| a.0.sequence).collect(),
                    });
                };
                if alert.cell != cell as CellId {
                    return Err(CommandRefused::WrongCell {
                        look,
                        expected: alert.cell,
                        got: cell as CellId,
                    });
                }
                LookRecord::Verdict {
                    sequence: look,
                    verdict,
                    command: Some(id),
                }
            }
            GroundCommand::Stop { home } => LookRecord::Stop { command: id, home },
            GroundCommand::NewPrior(prior) => {
                prior_from_update(&prior, &self.grid).map_err(CommandRefused::BadPrior)?;
                LookRecord::NewPrior { command: id, prior }
            }
        }))
    }

    /// Replaces the prior and combines it with every look's evidence so far (each look's
    /// factor of eq. `updateprob`, ruled-out cells at zero), then sets the planner up anew on
    /// the new map from where the drone is. A look already asked for is planned again.
    ///
    /// In a fleet the evidence is every observation applied, the own and the others' (and
    /// the own unverified detections of deferred alerts, which are not shared): vehicles that
    /// have the same observations and get the same new prior hold the same map.
    fn new_prior(&mut self, update: &PriorUpdate) -> Result<(), NewPriorError> {
        let prior = prior_from_update(update, &self.grid)?;
        let mut belief = self.kind.belief(&self.grid, &prior, self.belief.sensor())?;
        if let Some(f) = &self.fleet {
            f.apply_all(&mut belief);
        }
        let shared = self.fleet.is_some();
        for &(_, cell, evidence) in &self.evidence {
            match evidence {
                // This vehicle's alone, in a fleet too.
                Evidence::Unverified => belief.observe_detection(cell),
                // In a fleet, among the observations applied above.
                _ if shared => continue,
                Evidence::Nothing => belief.observe_nothing(cell),
                Evidence::Ratio(ratio) => belief.observe_ratio(cell, ratio),
                Evidence::RuledOut => belief.reject_false_alarm(cell),
            };
        }
        self.planner = self.kind.build(&self.grid, &belief, self.current)?;
        self.belief = belief;
        self.pending = None;
        self.decide();
        Ok(())
    }

    /// Applies one journal record, checking that it follows from the state.
    pub fn replay(&mut self, record: &LookRecord) -> Result<(), ObservationError> {
        let diverged = |why: String| ObservationError::Diverged {
            record: Box::new(record.clone()),
            why,
        };
        match *record {
            LookRecord::Look {
                sequence,
                cell,
                detected,
                score,
                ..
            } => match self.pending() {
                Some(look) if look.sequence == sequence && look.cell == cell => {
                    let reading = Reading {
                        positive: detected,
                        score,
                    };
                    self.observe_reading(sequence, cell, reading).map(drop)
                }
                Some(look) => Err(diverged(format!(
                    "the planner chose look {} at cell {}",
                    look.sequence, look.cell
                ))),
                None => Err(diverged("no look is pending".into())),
            },
            LookRecord::Verdict {
                sequence, verdict, ..
            } => {
                if !self.open_alerts().iter().any(|a| a.0.sequence == sequence) {
                    return Err(diverged("no ground check is open for that look".into()));
                }
                self.verdict(sequence, verdict).map(drop)?;
                self.commands.extend(record.command());
                Ok(())
            }
            LookRecord::Deferred { sequence } => match self.awaiting {
                Some(look) if look.sequence == sequence => self.defer(sequence).map(drop),
                _ => Err(diverged("no ground check is open for that look".into())),
            },
            LookRecord::Stop { command, home } => {
                if let Some(end) = self.end {
                    return Err(diverged(format!("the mission has ended ({end:?})")));
                }
                self.end = Some(MissionEnd::Aborted);
                self.home = home;
                self.commands.insert(command);
                Ok(())
            }
            LookRecord::NewPrior { command, prior } => {
                if let Some(end) = self.end {
                    return Err(diverged(format!("the mission has ended ({end:?})")));
                }
                self.new_prior(&prior)
                    .map_err(|source| ObservationError::NewPrior {
                        record: Box::new(record.clone()),
                        source: Box::new(source),
                    })?;
                self.commands.insert(command);
                Ok(())
            }
            LookRecord::Fleet(ref obs) => {
                self.apply_fleet(obs)
                    .map_err(|source| ObservationError::Fleet {
                        record: Box::new(record.clone()),
                        source: Box::new(source),
                    })
            }
            LookRecord::Claim(ref claim) => {
                self.apply_claim(claim)
                    .map_err(|source| ObservationError::Fleet {
                        record: Box::new(record.clone()),
                        source: Box::new(source),
                    })
            }
        }
    }

    /// Checks another vehicle's `record` against this mission: `Ok(Some(record))` is the
    /// journal record that applies it, `Ok(None)` an observation applied before (a resend, a
    /// catch-up), an error a refusal that names what is wrong and where (vehicle#sequence).
    /// Nothing changes until the record is applied with [`OnlineMission::replay`].
    pub fn fleet_record(&self, record: &FleetRecord) -> Result<Option<LookRecord>, FleetRefused> {
        let Some(fleet) = &self.fleet else {
            return Err(FleetRefused::Alone {
                vehicle: record.vehicle(),
                seq: record.sequence,
            });
        };
        let Some(incoming) = fleet.incoming(record, self.grid.len())? else {
            return Ok(None);
        };
        if let Some(end) = self.end {
            return Err(FleetRefused::Ended {
                vehicle: record.vehicle(),
                seq: record.sequence,
                end,
            });
        }
        Ok(Some(match incoming {
            Incoming::Observation(obs) => LookRecord::Fleet(obs),
            Incoming::Claim(claim) => LookRecord::Claim(claim),
        }))
    }

    /// Why a fleet record of `vehicle`#`seq` cannot apply now: alone, or the mission is over.
    fn fleet_closed(&self, vehicle: &str, seq: u64) -> Option<FleetRefused> {
        let vehicle = vehicle.to_owned();
        match (&self.fleet, self.end) {
            (None, _) => Some(FleetRefused::Alone { vehicle, seq }),
            (Some(_), Some(end)) => Some(FleetRefused::Ended { vehicle, seq, end }),
            (Some(_), None) => None,
        }
    }

    /// Applies another vehicle's observation (once by its key): a confirmation ends this
    /// mission too, found at its cell by that vehicle.
    fn apply_fleet(&mut self, obs: &Observation) -> Result<(), FleetRefused> {
        if let Some(refused) = self.fleet_closed(&obs.vehicle, obs.seq) {
            return Err(refused);
        }
        let now_s = self.clock.time_s;
        let Some(fleet) = self.fleet.as_mut() else {
            return Ok(());
        };
        let p_before = self.belief.p(obs.cell);
        match fleet.apply(&mut self.belief, obs, now_s)? {
            fleet::Outcome::Found => {
                self.end = Some(MissionEnd::Found);
                self.found_cell = Some(obs.cell);
                self.found_by = Some(obs.vehicle.clone());
            }
            fleet::Outcome::Applied => {
                self.undetected *=
                    fleet_miss_factor(&obs.evidence, self.belief.sensor().e_d, p_before)
            }
            fleet::Outcome::Repeat => {}
        }
        Ok(())
    }

    /// Takes another vehicle's claim, heard now on this mission's clock.
    fn apply_claim(&mut self, claim: &FleetClaim) -> Result<(), FleetRefused> {
        if let Some(refused) = self.fleet_closed(&claim.vehicle, 0) {
            return Err(refused);
        }
        let (now_s, cells) = (self.clock.time_s, self.grid.len());
        let Some(fleet) = self.fleet.as_mut() else {
            return Ok(());
        };
        if claim.vehicle == fleet.spec().vehicle {
            return Err(FleetRefused::Own {
                vehicle: claim.vehicle.clone(),
                seq: 0,
            });
        }
        if let Some(&cell) = claim.cells.iter().find(|&&c| c >= cells) {
            return Err(FleetRefused::ClaimOffGrid {
                vehicle: claim.vehicle.clone(),
                cell,
                cells,
            });
        }
        fleet.apply_claim(claim, now_s);
        Ok(())
    }

    /// The fleet state (`None` alone): ledger, claims, every observation applied.
    pub fn fleet(&self) -> Option<&FleetState> {
        self.fleet.as_ref()
    }

    /// The own observations (looks and verdicts) not handed out yet, oldest first, for the
    /// node to share; empty alone.
    pub fn take_unsent_observations(&mut self) -> Vec<Observation> {
        self.fleet
            .as_mut()
            .map_or_else(Vec::new, FleetState::take_unsent)
    }

    /// The own observations from sequence `seq` on, to send again (empty alone).
    pub fn own_observations_from(&self, seq: u64) -> &[Observation] {
        self.fleet.as_ref().map_or(&[], |f| f.own_from(seq))
    }

    /// The own claim now: the planned looks (the pending one first), the held cell while a
    /// verdict is awaited, nothing once the mission has ended (which releases the cells) or
    /// alone.
    pub fn claim(&self) -> Vec<CellId> {
        match (&self.fleet, self.end, self.awaiting) {
            (None, _, _) | (Some(_), Some(_), _) => Vec::new(),
            (Some(_), None, Some(look)) => vec![look.cell],
            (Some(f), None, None) => f.plan().to_vec(),
        }
    }

    /// The own claim when it changed since it was last taken (`None` alone), for the node to
    /// publish.
    pub fn take_claim(&mut self) -> Option<Vec<CellId>> {
        let current = self.claim();
        self.fleet.as_mut()?.take_claim(current)
    }

    /// The wire record of own observation `obs` at the mission's clock (`None` alone).
    pub fn observation_record(&self, obs: &Observation) -> Option<FleetRecord> {
        let f = self.fleet.as_ref()?;
        Some(f.observation_record(obs, self.clock.time_s))
    }

    /// The wire record of the own claim `cells` at the mission's clock (`None` alone).
    pub fn claim_record(&self, cells: &[CellId]) -> Option<FleetRecord> {
        let f = self.fleet.as_ref()?;
        Some(f.claim_record(cells, self.clock.time_s))
    }

    /// The other vehicle whose confirmed look ended this mission (`None` when this vehicle
    /// found the target, or not found).
    pub fn found_by(&self) -> Option<&str> {
        self.found_by.as_deref()
    }

    /// Alerts the ground has not answered, oldest first: deferred ones, then the open check.
    pub fn open_alerts(&self) -> Vec<(PlannedLook, AlertStatus)> {
        self.deferred
            .iter()
            .map(|l| (*l, AlertStatus::Deferred))
            .chain(self.awaiting.map(|l| (l, AlertStatus::Open)))
            .collect()
    }

    /// Where the target was found, once found.
    pub fn found_cell(&self) -> Option<CellId> {
        self.found_cell
    }

    /// Whether the ground sent the drone home (the mission ended by a return-home command).
    pub fn returns_home(&self) -> bool {
        self.home
    }

    /// The cell the mission started over (home).
    pub fn start(&self) -> CellId {
        self.start
    }

    /// How the mission ended, or `None` while it runs.
    pub fn end(&self) -> Option<MissionEnd> {
        self.end
    }

    /// The look whose positive detection waits for a verdict.
    pub fn awaiting_verdict(&self) -> Option<PlannedLook> {
        self.awaiting
    }

    /// Time and energy so far.
    pub fn clock(&self) -> MissionClock {
        self.clock
    }

    /// The mission's limits, kinematics and energy model.
    pub fn params(&self) -> &MissionParams {
        &self.params
    }

    /// Looks applied so far.
    pub fn looks(&self) -> u64 {
        self.applied
    }

    /// False alarms rejected so far.
    pub fn false_alarms(&self) -> u32 {
        self.false_alarms
    }

    /// The cell the drone is over.
    pub fn current(&self) -> CellId {
        self.current
    }

    /// Every cell photographed, in order.
    pub fn path(&self) -> &[CellId] {
        &self.path
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The current belief.
    pub fn belief(&self) -> &Belief {
        &self.belief
    }

    /// Probability that the search would have detected the target by now under the planner's
    /// sensor model: `1 − Π (1 − (1−e_d)·p_k)` over the looks (in a fleet, the other vehicles'
    /// looks that moved the map too, weighed with this vehicle's `e_d`), with a ruled-out cell's
    /// whole probability for a rejected false alarm.
    pub fn searched(&self) -> f64 {
        1.0 - self.undetected
    }

    /// How a look enters the map and when it calls the ground team.
    pub fn policy(&self) -> &LookPolicy {
        &self.policy
    }

    /// The planner's name.
    pub fn planner_name(&self) -> &str {
        self.planner.name()
    }
}

/// The factor another vehicle's applied observation puts on the probability that the search
/// has not yet detected the target (see [`OnlineMission::searched`]): a look that moved the map
/// (a ratio other than 1) as if this vehicle had taken it, a rejection the cell's whole
/// probability `p_before`; a look held for its verdict, and a confirmation, nothing.
fn fleet_miss_factor(evidence: &fleet::Evidence, e_d: f64, p_before: f64) -> f64 {
    match evidence {
        fleet::Evidence::Look { ratio } if *ratio != 1.0 => 1.0 - (1.0 - e_d) * p_before,
        fleet::Evidence::Verdict(Verdict::Rejected) => 1.0 - p_before,
        fleet::Evidence::Look { .. } | fleet::Evidence::Verdict(_) => 1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::energy::{FlightEnergy, PowerModel};
    use crate::planners::Kinematics;
    use mission::result::MissionEnd;

    fn spec(kind: PlannerKind) -> MissionSpec {
        let grid = Grid::new(6, 5, 30.0, 20.0);
        let weights = (0..grid.len()).map(|i| 1.0 + (i % 7) as f64).collect();
        let prior = Prior::from_weights(&grid, weights, "test").expect("prior");
        let kinematics = Kinematics {
            speed_mps: 10.0,
            hover_s: 2.0,
        };
        MissionSpec {
            grid,
            prior,
            planner: kind,
            sensor: SensorModel::new(0.2, 0.05).expect("sensor"),
            policy: LookPolicy::EveryPositive,
            params: MissionParams {
                kinematics,
                false_alarm_delay_s: 30.0,
                time_limit_s: 1e6,
                energy_budget_j: 1e9,
                energy: FlightEnergy::new(&PowerModel::zeng_table1(), kinematics.speed_mps),
            },
            start: 0,
        }
    }

    #[test]
    fn pending_asks_the_planner_once_per_look() {
        let mut m = OnlineMission::new(spec(PlannerKind::Windowing { w: 2 })).expect("set up");
        let a = m.pending().expect("look");
        assert_eq!(m.pending(), Some(a), "asking again gives the same look");
        assert_eq!(a.sequence, 1);
        m.observe(1, a.cell, false).expect("applied");
        let b = m.pending().expect("next look");
        assert_eq!(b.sequence, 2);
        assert_eq!(b.from, a.cell);
        assert_eq!(
            m.observe(1, a.cell, false),
            Ok(Applied::Duplicate),
            "a resent observation counts once"
        );
        assert_eq!(m.looks(), 1);
    }

    #[test]
    fn refuses_observations_that_do_not_match_and_changes_nothing() {
        let mut m = OnlineMission::new(spec(PlannerKind::gain_rate())).expect("set up");
        let a = m.pending().expect("look");
        let other = (a.cell + 1) % m.grid().len();
        assert!(matches!(
            m.observe(1, other, false),
            Err(ObservationError::WrongCell { .. })
        ));
        assert!(matches!(
            m.observe(5, a.cell, false),
            Err(ObservationError::UnknownLook {
                expected: 1,
                got: 5
            })
        ));
        assert!(matches!(
            m.observe(1, 999, false),
            Err(ObservationError::UnknownCell { .. })
        ));
        assert_eq!(m.looks(), 0);
        assert_eq!(m.pending(), Some(a));
    }

    #[test]
    fn ground_checks_charge_delta_f_or_end_the_mission() {
        let mut m = OnlineMission::new(spec(PlannerKind::gain_rate())).expect("set up");
        let a = m.pending().expect("look");
        assert_eq!(m.observe(1, a.cell, true), Ok(Applied::AwaitingVerdict));
        assert_eq!(m.pending(), None, "no new look while the ground checks");
        let before = m.clock().time_s;
        m.verdict(1, Verdict::Rejected).expect("rejected");
        assert_eq!(m.clock().time_s, before + 30.0);
        assert_eq!(m.belief().p(a.cell), 0.0, "a rejected cell is ruled out");
        assert_eq!(m.false_alarms(), 1);
        let b = m.pending().expect("search goes on");
        m.observe(2, b.cell, true).expect("detected");
        let at_look = m.clock().time_s;
        m.verdict(2, Verdict::Confirmed).expect("confirmed");
        assert_eq!(m.end(), Some(MissionEnd::Found));
        assert_eq!(m.clock().time_s, at_look, "time to find stops at the look");
        assert!(m.verdict(2, Verdict::Confirmed).is_err());
    }

    #[test]
    fn replaying_the_records_rebuilds_the_same_state() {
        let mut live = OnlineMission::new(spec(PlannerKind::gain_rate())).expect("set up");
        let mut records = Vec::new();
        for k in 0..25u64 {
            let look = live.pending().expect("look");
            let detected = k % 6 == 5;
            live.observe(look.sequence, look.cell, detected)
                .expect("applied");
            records.push(LookRecord::Look {
                sequence: look.sequence,
                cell: look.cell,
                detected,
                score: None,
                person: None,
            });
            if detected {
                live.verdict(look.sequence, Verdict::Rejected)
                    .expect("verdict");
                records.push(LookRecord::Verdict {
                    sequence: look.sequence,
                    verdict: Verdict::Rejected,
                    command: None,
                });
            }
        }
        let mut rebuilt = OnlineMission::new(spec(PlannerKind::gain_rate())).expect("set up");
        for r in &records {
            rebuilt.replay(r).expect("replays");
        }
        assert_eq!(rebuilt.path(), live.path());
        assert_eq!(rebuilt.clock(), live.clock());
        assert_eq!(
            rebuilt.belief().probabilities(),
            live.belief().probabilities()
        );
        assert_eq!(rebuilt.pending(), live.pending());
    }

    #[test]
    fn replay_refuses_a_record_that_does_not_follow() {
        let mut m = OnlineMission::new(spec(PlannerKind::Zigzag)).expect("set up");
        let a = m.pending().expect("look");
        let wrong = LookRecord::Look {
            sequence: 1,
            cell: (a.cell + 1) % m.grid().len(),
            detected: false,
            score: None,
            person: None,
        };
        assert!(matches!(
            m.replay(&wrong),
            Err(ObservationError::Diverged { .. })
        ));
        let verdict = LookRecord::Verdict {
            sequence: 1,
            verdict: Verdict::Rejected,
            command: None,
        };
        assert!(matches!(
            m.replay(&verdict),
            Err(ObservationError::Diverged { .. })
        ));
    }

    #[test]
    fn a_deferred_alert_searches_on_and_takes_a_late_verdict() {
        let mut m = OnlineMission::new(spec(PlannerKind::gain_rate())).expect("set up");
        let a = m.pending().expect("look");
        m.observe(1, a.cell, true).expect("detected");
        let p_seen = m.belief().p(a.cell);
        let before = m.clock().time_s;
        m.replay(&LookRecord::Deferred { sequence: 1 })
            .expect("deferred");
        assert_eq!(m.clock().time_s, before + 30.0, "the hold costs Δ_f");
        assert!(
            m.belief().p(a.cell) > p_seen,
            "an unverified detection raises the cell"
        );
        assert_eq!(m.open_alerts(), vec![(a, AlertStatus::Deferred)]);
        let b = m.pending().expect("the search goes on");
        m.observe(2, b.cell, false).expect("applied");
        let late_reject = m
            .command_record(
                11,
                &GroundCommand::Verdict {
                    look: 1,
                    cell: a.cell as u32,
                    verdict: Verdict::Rejected,
                },
            )
            .expect("accepted")
            .expect("a record");
        let t = m.clock().time_s;
        m.replay(&late_reject).expect("applied");
        assert_eq!(m.belief().p(a.cell), 0.0);
        assert_eq!(m.clock().time_s, t, "Δ_f was paid when deferred");
        assert_eq!(m.false_alarms(), 1);
        assert!(m.open_alerts().is_empty());
        assert_eq!(
            m.command_record(
                11,
                &GroundCommand::Verdict {
                    look: 1,
                    cell: a.cell as u32,
                    verdict: Verdict::Rejected
                }
            ),
            Ok(None),
            "a resent command is recognised by its id"
        );
        // A second detection, deferred, then confirmed late: found at its cell, not where
        // the drone is now.
        let c = m.pending().expect("look");
        m.observe(3, c.cell, true).expect("detected");
        m.defer(3).expect("deferred");
        let d = m.pending().expect("look");
        m.observe(4, d.cell, false).expect("applied");
        let confirm = m
            .command_record(
                12,
                &GroundCommand::Verdict {
                    look: 3,
                    cell: c.cell as u32,
                    verdict: Verdict::Confirmed,
                },
            )
            .expect("accepted")
            .expect("a record");
        m.replay(&confirm).expect("applied");
        assert_eq!(m.end(), Some(MissionEnd::Found));
        assert_eq!(m.found_cell(), Some(c.cell));
    }

    #[test]
    fn commands_that_do_not_fit_are_refused_with_the_reason() {
        let mut m = OnlineMission::new(spec(PlannerKind::gain_rate())).expect("set up");
        let a = m.pending().expect("look");
        let verdict = |look, cell: CellId| GroundCommand::Verdict {
            look,
            cell: cell as u32,
            verdict: Verdict::Confirmed,
        };
        assert_eq!(
            m.command_record(0, &verdict(1, a.cell)),
            Err(CommandRefused::NoId)
        );
        assert!(matches!(
            m.command_record(5, &verdict(1, a.cell)),
            Err(CommandRefused::NoOpenAlert { look: 1, .. })
        ));
        m.observe(1, a.cell, true).expect("detected");
        let other = (a.cell + 1) % m.grid().len();
        assert!(matches!(
            m.command_record(5, &verdict(1, other)),
            Err(CommandRefused::WrongCell { .. })
        ));
        let outside = PriorUpdate {
            x_m: -10.0,
            y_m: 5.0,
            sigma_m: 20.0,
            uniform_weight: 0.0,
        };
        assert!(matches!(
            m.command_record(6, &GroundCommand::NewPrior(outside)),
            Err(CommandRefused::BadPrior(_))
        ));
        let flat = PriorUpdate {
            x_m: 10.0,
            y_m: 5.0,
            sigma_m: 0.0,
            uniform_weight: 0.0,
        };
        assert!(matches!(
            m.command_record(6, &GroundCommand::NewPrior(flat)),
            Err(CommandRefused::BadPrior(_))
        ));
        let stop = m
            .command_record(7, &GroundCommand::Stop { home: true })
            .expect("accepted")
            .expect("record");
        m.replay(&stop).expect("applied");
        assert_eq!(m.end(), Some(MissionEnd::Aborted));
        assert!(m.returns_home());
        assert_eq!(
            m.command_record(8, &verdict(1, a.cell)),
            Err(CommandRefused::Ended(MissionEnd::Aborted))
        );
    }

    #[test]
    fn a_new_prior_keeps_the_evidence_of_the_looks_so_far() {
        let mut m = OnlineMission::new(spec(PlannerKind::gain_rate())).expect("set up");
        let mut seen = Vec::new();
        for k in 1..=4u64 {
            let look = m.pending().expect("look");
            m.observe(k, look.cell, false).expect("applied");
            seen.push(look.cell);
        }
        let update = PriorUpdate {
            x_m: 150.0,
            y_m: 80.0,
            sigma_m: 40.0,
            uniform_weight: 0.2,
        };
        let record = m
            .command_record(9, &GroundCommand::NewPrior(update))
            .expect("accepted")
            .expect("record");
        m.replay(&record).expect("applied");
        // The expected map: the new prior times e_d/(1−e_f) once per look at a cell.
        let prior = prior_from_update(&update, m.grid()).expect("prior");
        let ratio = m.belief().sensor().miss_ratio();
        let mut w: Vec<f64> = prior.probabilities().to_vec();
        for &c in &seen {
            w[c] *= ratio;
        }
        let total: f64 = w.iter().sum();
        for (cell, wc) in w.iter().enumerate() {
            assert!(
                (m.belief().p(cell) - wc / total).abs() < 1e-12,
                "cell {cell}"
            );
        }
        let next = m.pending().expect("planned anew");
        assert_eq!(next.sequence, 5);
        assert_eq!(next.from, *seen.last().expect("looks"));
    }

    fn posterior_spec(level: f64) -> MissionSpec {
        // A score at or above 0.5 has LR (9.5/11)/(1.5/11) ≈ 6.3, one below 1.5/9.5 ≈ 0.16.
        let model = crate::evidence::ScoreModel::from_histograms(
            &[0.0, 0.5, 1.0],
            &[1.0, 9.0],
            &[9.0, 1.0],
        )
        .expect("model");
        MissionSpec {
            policy: LookPolicy::Posterior { model, level },
            ..spec(PlannerKind::gain_rate())
        }
    }

    fn scored(positive: bool, score: f64) -> Reading {
        Reading {
            positive,
            score: Some(score),
        }
    }

    #[test]
    fn under_the_posterior_policy_a_positive_below_the_level_does_not_hold_the_drone() {
        let level = 0.5;
        let mut m = OnlineMission::new(posterior_spec(level)).expect("set up");
        let a = m.pending().expect("look");
        let p0 = m.belief().p(a.cell);
        let applied = m.observe_reading(1, a.cell, scored(true, 0.9));
        assert!(
            matches!(applied, Ok(Applied::Updated { p_after, .. }) if p_after > p0 && p_after < level),
            "{applied:?}"
        );
        assert_eq!(m.awaiting_verdict(), None, "no hold below the level");
        // Positive looks until one pushes its cell past the level: that one calls the check.
        for k in 2..200u64 {
            let look = m.pending().expect("the search goes on");
            match m
                .observe_reading(k, look.cell, scored(true, 0.9))
                .expect("applied")
            {
                Applied::Updated { p_after, .. } => assert!(p_after < level),
                Applied::AwaitingVerdict => {
                    assert!(m.belief().p(look.cell) >= level);
                    assert_eq!(m.awaiting_verdict(), Some(look));
                    let before = m.clock().time_s;
                    m.verdict(k, Verdict::Rejected).expect("rejected");
                    assert_eq!(m.clock().time_s, before + 30.0, "Δ_f charged");
                    assert_eq!(m.belief().p(look.cell), 0.0, "ruled out");
                    return;
                }
                Applied::Duplicate => panic!("not a duplicate"),
            }
        }
        panic!("no look reached the check level");
    }

    #[test]
    fn the_posterior_policy_refuses_a_look_without_its_score() {
        let mut m = OnlineMission::new(posterior_spec(0.5)).expect("set up");
        let a = m.pending().expect("look");
        assert_eq!(
            m.observe(1, a.cell, true),
            Err(ObservationError::NoScore { sequence: 1 })
        );
        assert_eq!(m.looks(), 0);
        assert_eq!(m.pending(), Some(a), "nothing changed");
    }

    #[test]
    fn replaying_a_journal_with_scores_rebuilds_the_same_state() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut live = OnlineMission::new(posterior_spec(0.3)).expect("set up");
        let mut lines = Vec::new();
        let mut checks = 0;
        for _ in 0..60 {
            if let Some(look) = live.awaiting_verdict() {
                let record = LookRecord::Verdict {
                    sequence: look.sequence,
                    verdict: Verdict::Rejected,
                    command: None,
                };
                live.replay(&record).expect("verdict");
                lines.push(serde_json::to_string(&record).expect("line"));
                checks += 1;
                continue;
            }
            let look = live.pending().expect("look");
            let score: f64 = rng.r#gen::<f32>().into();
            let record = LookRecord::Look {
                sequence: look.sequence,
                cell: look.cell,
                detected: score >= 0.5,
                score: Some(score),
                person: None,
            };
            live.replay(&record).expect("applied");
            lines.push(serde_json::to_string(&record).expect("line"));
        }
        assert!(checks > 0, "the test should exercise a ground check");
        let mut rebuilt = OnlineMission::new(posterior_spec(0.3)).expect("set up");
        for line in &lines {
            let record: LookRecord = serde_json::from_str(line).expect("record");
            rebuilt.replay(&record).expect("replays");
        }
        assert_eq!(rebuilt.path(), live.path());
        assert_eq!(rebuilt.clock(), live.clock());
        assert_eq!(rebuilt.false_alarms(), live.false_alarms());
        assert_eq!(
            rebuilt.belief().probabilities(),
            live.belief().probabilities()
        );
        assert_eq!(rebuilt.pending(), live.pending());
    }
}
