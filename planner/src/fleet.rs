//! One search, several vehicles: the observations the vehicles of a fleet share on one
//! probability map, each applied once and in any order ([`Ledger`]), and the cells each
//! vehicle has claimed for its next looks ([`Claims`]), which the gain-rate planner's fleet
//! form leaves to their owner ([`crate::planners::SearchState::claimed`]).
//!
//! **Why the order of arrival does not change the map.** The paper's update (eq.
//! `updateprob`) multiplies the looked-at cell's weight by the look's likelihood ratio and
//! renormalises by the running total; a ground team's rejection sets the cell's weight to 0.
//! Products commute and a zero stays zero, so the map after a set of observations is the prior
//! times, for each cell, the product of its looks' ratios (0 if any was rejected), normalised:
//! the same whichever vehicle's look arrived first. Floating point rounds every product, so two
//! orders agree to about 1e-15 relative, not bit for bit. A repeat (a resent message, a
//! catch-up after a partition, a journal replay) is recognised by its key (vehicle, sequence)
//! and applied no second time, which is what keeps "any order" from becoming "any count".

use crate::belief::Belief;
use messages::{
    FleetKind, FleetRecord, MAX_CLAIM_CELLS, Verdict, WIRE_VERSION, validate_vehicle_id,
};
use mission::grid::CellId;
use mission::result::MissionEnd;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use thiserror::Error;

/// What one observation says about its cell.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Evidence {
    /// A look with this likelihood ratio `P(look | target in cell) / P(look | elsewhere)`, as
    /// the observing vehicle's own card and policy gave it ([`crate::evidence::Step`]); each
    /// vehicle weighs its own detector, so the others need not know its card.
    Look {
        /// The factor the cell's weight is multiplied by.
        ratio: f64,
    },
    /// The ground team's verdict on a detection in the cell.
    Verdict(Verdict),
}

/// One observation as the fleet shares it: which vehicle made it, its place in that vehicle's
/// sequence of shared observations, the cell and the evidence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// The observing vehicle's id.
    pub vehicle: String,
    /// Its sequence number in that vehicle's stream of shared observations (1, 2, …); with
    /// the vehicle, the key that makes it apply once.
    pub seq: u64,
    /// The cell.
    pub cell: CellId,
    /// What it says.
    pub evidence: Evidence,
}

/// Why an observation from another vehicle is refused; the map is unchanged.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FleetError {
    /// The vehicle id cannot name a vehicle.
    #[error(transparent)]
    Vehicle(#[from] messages::VehicleIdError),
    /// Sequence numbers start at 1.
    #[error("observation {vehicle}#0: sequence numbers start at 1")]
    ZeroSequence {
        /// The vehicle.
        vehicle: String,
    },
    /// The cell is not on this search's grid.
    #[error("observation {vehicle}#{seq}: cell {cell} is not on the grid of {cells} cells")]
    CellOffGrid {
        /// The vehicle.
        vehicle: String,
        /// Its sequence.
        seq: u64,
        /// The cell given.
        cell: CellId,
        /// Cells of the grid.
        cells: usize,
    },
    /// The likelihood ratio is not a finite non-negative number.
    #[error("observation {vehicle}#{seq}: likelihood ratio {ratio} must be finite and ≥ 0")]
    BadRatio {
        /// The vehicle.
        vehicle: String,
        /// Its sequence.
        seq: u64,
        /// The ratio given.
        ratio: f64,
    },
}

/// What applying an observation did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// The map took it.
    Applied,
    /// Its key was applied before: ignored.
    Repeat,
    /// A confirmed target: the search is over for the whole fleet.
    Found,
}

/// The keys of the observations applied to one map, per vehicle: what makes each observation
/// apply exactly once, and what a vehicle that rejoins asks the others for.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Ledger {
    applied: BTreeMap<String, BTreeSet<u64>>,
    found: Option<(String, CellId)>,
}

impl Ledger {
    /// An empty ledger (a map with no shared observations).
    pub fn new() -> Ledger {
        Ledger::default()
    }

    /// Checks `obs` against the grid of `belief` and, unless its key was applied before,
    /// applies it: a look multiplies its cell by the ratio ([`Belief::observe_ratio`]), a
    /// rejection rules the cell out ([`Belief::reject_false_alarm`]), a confirmation ends the
    /// search. A refused observation leaves map and ledger unchanged.
    pub fn apply(&mut self, belief: &mut Belief, obs: &Observation) -> Result<Outcome, FleetError> {
        self.check(belief.len(), obs)?;
        if self.contains(&obs.vehicle, obs.seq) {
            return Ok(Outcome::Repeat);
        }
        self.applied
            .entry(obs.vehicle.clone())
            .or_default()
            .insert(obs.seq);
        Ok(match obs.evidence {
            Evidence::Look { ratio } => {
                belief.observe_ratio(obs.cell, ratio);
                Outcome::Applied
            }
            Evidence::Verdict(Verdict::Rejected) => {
                belief.reject_false_alarm(obs.cell);
                Outcome::Applied
            }
            Evidence::Verdict(Verdict::Confirmed) => {
                self.found.get_or_insert((obs.vehicle.clone(), obs.cell));
                Outcome::Found
            }
        })
    }

    /// Checks `obs` against a grid of `cells` cells without applying it: a valid vehicle id,
    /// a sequence from 1, a cell on the grid, a look's ratio finite and ≥ 0.
    pub fn check(&self, cells: usize, obs: &Observation) -> Result<(), FleetError> {
        validate_vehicle_id(&obs.vehicle)?;
        let (vehicle, seq) = (obs.vehicle.clone(), obs.seq);
        if seq == 0 {
            return Err(FleetError::ZeroSequence { vehicle });
        }
        if obs.cell >= cells {
            return Err(FleetError::CellOffGrid {
                vehicle,
                seq,
                cell: obs.cell,
                cells,
            });
        }
        if let Evidence::Look { ratio } = obs.evidence {
            if !(ratio.is_finite() && ratio >= 0.0) {
                return Err(FleetError::BadRatio {
                    vehicle,
                    seq,
                    ratio,
                });
            }
        }
        Ok(())
    }

    /// Records `obs` as applied without touching a map: the vehicle's own look or verdict,
    /// whose evidence its mission has already put into the map through its look policy.
    /// Returns [`Outcome::Repeat`] when its key was recorded before.
    pub fn note(&mut self, obs: &Observation) -> Outcome {
        if !self
            .applied
            .entry(obs.vehicle.clone())
            .or_default()
            .insert(obs.seq)
        {
            return Outcome::Repeat;
        }
        if obs.evidence == Evidence::Verdict(Verdict::Confirmed) {
            self.found.get_or_insert((obs.vehicle.clone(), obs.cell));
            return Outcome::Found;
        }
        Outcome::Applied
    }

    /// Whether the observation `vehicle`#`seq` has been applied.
    pub fn contains(&self, vehicle: &str, seq: u64) -> bool {
        self.applied.get(vehicle).is_some_and(|s| s.contains(&seq))
    }

    /// Observations applied, from every vehicle.
    pub fn len(&self) -> usize {
        self.applied.values().map(BTreeSet::len).sum()
    }

    /// True when no observation has been applied.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The highest `n` such that `vehicle`'s observations 1..=n have all been applied: a
    /// rejoining vehicle asks for what comes after it (and for the gaps [`Ledger::missing`]
    /// names).
    pub fn contiguous(&self, vehicle: &str) -> u64 {
        let Some(seqs) = self.applied.get(vehicle) else {
            return 0;
        };
        let mut n = 0;
        for &s in seqs {
            if s != n + 1 {
                break;
            }
            n = s;
        }
        n
    }

    /// `vehicle`'s sequence numbers below the highest one applied that are not applied (lost
    /// while a link was down).
    pub fn missing(&self, vehicle: &str) -> Vec<u64> {
        let Some(seqs) = self.applied.get(vehicle) else {
            return Vec::new();
        };
        let top = seqs.last().copied().unwrap_or(0);
        (1..top).filter(|s| !seqs.contains(s)).collect()
    }

    /// The vehicle whose confirmation ended the search, and the cell, once one came.
    pub fn found(&self) -> Option<(&str, CellId)> {
        self.found.as_ref().map(|(v, c)| (v.as_str(), *c))
    }
}

/// One vehicle's claim: the cells it plans to photograph next, and when it was last heard.
#[derive(Clone, Debug, PartialEq)]
struct Claim {
    cells: Vec<CellId>,
    heard_s: f64,
}

/// The other vehicles' claims as one vehicle knows them. A claim lapses when its vehicle has
/// been quiet for longer than the time to live, so that the cells of a vehicle that went down
/// are searched by the others.
#[derive(Clone, Debug, PartialEq)]
pub struct Claims {
    ttl_s: f64,
    by_vehicle: BTreeMap<String, Claim>,
}

impl Claims {
    /// No claims yet; a claim lapses `ttl_s` seconds after its vehicle was last heard.
    pub fn new(ttl_s: f64) -> Claims {
        Claims {
            ttl_s,
            by_vehicle: BTreeMap::new(),
        }
    }

    /// `vehicle` now claims `cells` (replacing its earlier claim), heard at `now_s`.
    pub fn update(&mut self, vehicle: &str, cells: &[CellId], now_s: f64) {
        let claim = self.by_vehicle.entry(vehicle.to_owned()).or_insert(Claim {
            cells: Vec::new(),
            heard_s: now_s,
        });
        claim.cells.clear();
        claim.cells.extend_from_slice(cells);
        claim.heard_s = claim.heard_s.max(now_s);
    }

    /// `vehicle` was heard at `now_s` (any message keeps its claim alive).
    pub fn heard(&mut self, vehicle: &str, now_s: f64) {
        if let Some(c) = self.by_vehicle.get_mut(vehicle) {
            c.heard_s = c.heard_s.max(now_s);
        }
    }

    /// `vehicle` has left the search (landed, out of energy): its claim is dropped now.
    pub fn release(&mut self, vehicle: &str) {
        self.by_vehicle.remove(vehicle);
    }

    /// The cells claimed by vehicles other than `own` and heard within the time to live at
    /// `now_s`: sorted and without repeats, as [`crate::planners::SearchState::claimed`] wants.
    pub fn active(&self, own: &str, now_s: f64) -> Vec<CellId> {
        let mut cells: Vec<CellId> = self
            .by_vehicle
            .iter()
            .filter(|(v, c)| v.as_str() != own && now_s - c.heard_s <= self.ttl_s)
            .flat_map(|(_, c)| c.cells.iter().copied())
            .collect();
        cells.sort_unstable();
        cells.dedup();
        cells
    }
}

/// What a vehicle needs to fly its part of a fleet's search: its own id, the search it shares
/// (its id and the fingerprint of its grid and prior, which every record carries) and how long
/// another vehicle's claim lives after it was last heard.
#[derive(Clone, Debug, PartialEq)]
pub struct FleetSpec {
    /// This vehicle's id.
    pub vehicle: String,
    /// The search id of the mission file's `[fleet]`.
    pub search: String,
    /// [`mission::MissionFile::search_fingerprint`]: a record of another fingerprint is refused.
    pub search_fingerprint: u64,
    /// Seconds of this vehicle's mission clock.
    pub claim_ttl_s: f64,
}

/// Another vehicle's claim as the journal keeps it: the cells it plans to photograph next. It
/// takes effect at the receiving mission's clock when it is applied (journal order), so a
/// replayed journal rebuilds the same claims and the same decisions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FleetClaim {
    /// The claiming vehicle.
    pub vehicle: String,
    /// Its cells, at most [`MAX_CLAIM_CELLS`].
    pub cells: Vec<CellId>,
}

/// A record of another vehicle, checked and ready to journal.
#[derive(Clone, Debug, PartialEq)]
pub enum Incoming {
    /// An observation not applied before.
    Observation(Observation),
    /// Its claim.
    Claim(FleetClaim),
}

/// Why a record from the fleet was refused; the mission is unchanged.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FleetRefused {
    /// This vehicle's mission has no `[fleet]`.
    #[error("fleet record {vehicle}#{seq}: this vehicle flies alone (its mission has no [fleet])")]
    Alone {
        /// The sender.
        vehicle: String,
        /// Its sequence.
        seq: u64,
    },
    /// The kind is not one this planner knows.
    #[error("fleet record {vehicle}#{seq}: unknown kind {kind}")]
    UnknownKind {
        /// The sender.
        vehicle: String,
        /// Its sequence.
        seq: u64,
        /// The kind's wire value.
        kind: u32,
    },
    /// Another wire version.
    #[error(
        "fleet record {vehicle}#{seq}: wire version {version} (this planner reads {WIRE_VERSION})"
    )]
    Version {
        /// The sender.
        vehicle: String,
        /// Its sequence.
        seq: u64,
        /// The version given.
        version: u32,
    },
    /// A resend request is telemetry's word to its own planner, not the fleet's news.
    #[error("fleet record {vehicle}#{seq}: a resend request is neither an observation nor a claim")]
    Resend {
        /// The sender.
        vehicle: String,
        /// Its sequence.
        seq: u64,
    },
    /// The record belongs to another search, or to the same id on another grid or prior.
    #[error(
        "fleet record {vehicle}#{seq}: search fingerprint {got:016x}, but this vehicle searches {search:?} ({expected:016x})"
    )]
    OtherSearch {
        /// The sender.
        vehicle: String,
        /// Its sequence.
        seq: u64,
        /// The fingerprint given.
        got: u64,
        /// This vehicle's.
        expected: u64,
        /// This vehicle's search id.
        search: String,
    },
    /// The record names this vehicle: its own, come back through the fleet.
    #[error("fleet record {vehicle}#{seq}: this vehicle's own record")]
    Own {
        /// This vehicle.
        vehicle: String,
        /// Its sequence.
        seq: u64,
    },
    /// The observation does not fit the map (vehicle id, sequence, cell, ratio).
    #[error(transparent)]
    Observation(#[from] FleetError),
    /// A claim longer than a record holds.
    #[error("claim of {vehicle}: {len} cells, at most {MAX_CLAIM_CELLS}")]
    ClaimTooLong {
        /// The sender.
        vehicle: String,
        /// The length given.
        len: u32,
    },
    /// A claimed cell is not on the grid.
    #[error("claim of {vehicle}: cell {cell} is not on the grid of {cells} cells")]
    ClaimOffGrid {
        /// The sender.
        vehicle: String,
        /// The cell given.
        cell: CellId,
        /// Cells of the grid.
        cells: usize,
    },
    /// This vehicle's mission is over.
    #[error("fleet record {vehicle}#{seq}: the mission has ended ({end:?})")]
    Ended {
        /// The sender.
        vehicle: String,
        /// Its sequence.
        seq: u64,
        /// How it ended.
        end: MissionEnd,
    },
}

/// One vehicle's part in its fleet, as its online mission keeps it: the ledger of the map's
/// shared observations, the others' claims, every observation applied (own and others', in
/// the order applied: a new prior is combined with all of them), its own observations by
/// sequence (to send, and to send again on request) and its own claim.
#[derive(Clone, Debug, PartialEq)]
pub struct FleetState {
    spec: FleetSpec,
    ledger: Ledger,
    claims: Claims,
    applied: Vec<Observation>,
    /// Own observation `seq` is at index `seq − 1`.
    own: Vec<Observation>,
    /// Own observations handed to the node so far.
    handed_out: usize,
    /// The own claim made at the last decision.
    plan: Vec<CellId>,
    /// The own claim last handed to the node.
    claim_handed_out: Option<Vec<CellId>>,
}

impl FleetState {
    /// No observation and no claim yet.
    pub fn new(spec: FleetSpec) -> FleetState {
        FleetState {
            claims: Claims::new(spec.claim_ttl_s),
            spec,
            ledger: Ledger::new(),
            applied: Vec::new(),
            own: Vec::new(),
            handed_out: 0,
            plan: Vec::new(),
            claim_handed_out: None,
        }
    }

    /// The set-up.
    pub fn spec(&self) -> &FleetSpec {
        &self.spec
    }

    /// The keys of every observation in the map.
    pub fn ledger(&self) -> &Ledger {
        &self.ledger
    }

    /// The other vehicles' claims.
    pub fn claims(&self) -> &Claims {
        &self.claims
    }

    /// Every observation applied, own and others', in the order applied.
    pub fn applied(&self) -> &[Observation] {
        &self.applied
    }

    /// The cells the others claim at `now_s`, for the planner to leave to them.
    pub fn claimed(&self, now_s: f64) -> Vec<CellId> {
        self.claims.active(&self.spec.vehicle, now_s)
    }

    /// Shares an own observation whose evidence the mission has put into its map: it gets the
    /// next own sequence number and enters the ledger. Returns whether it confirmed the target.
    pub fn share(&mut self, cell: CellId, evidence: Evidence) -> Outcome {
        let obs = Observation {
            vehicle: self.spec.vehicle.clone(),
            seq: self.own.len() as u64 + 1,
            cell,
            evidence,
        };
        let outcome = self.ledger.note(&obs);
        self.applied.push(obs.clone());
        self.own.push(obs);
        outcome
    }

    /// Checks another vehicle's record against this search and a grid of `cells` cells:
    /// `Ok(None)` for an observation applied before (a repeat), the record to journal
    /// otherwise, an error that names what is wrong and where.
    pub fn incoming(
        &self,
        record: &FleetRecord,
        cells: usize,
    ) -> Result<Option<Incoming>, FleetRefused> {
        let (vehicle, seq) = (record.vehicle(), record.sequence);
        let kind = FleetKind::from_raw(record.kind).ok_or_else(|| FleetRefused::UnknownKind {
            vehicle: vehicle.clone(),
            seq,
            kind: record.kind,
        })?;
        let evidence = match kind {
            FleetKind::Resend => return Err(FleetRefused::Resend { vehicle, seq }),
            FleetKind::Claim => None,
            FleetKind::Look => Some(Evidence::Look {
                ratio: record.ratio,
            }),
            FleetKind::Rejected => Some(Evidence::Verdict(Verdict::Rejected)),
            FleetKind::Confirmed => Some(Evidence::Verdict(Verdict::Confirmed)),
        };
        self.check_sender(record, &vehicle)?;
        let Some(evidence) = evidence else {
            return Self::claim_of(record, vehicle, cells).map(Some);
        };
        let obs = Observation {
            vehicle,
            seq,
            cell: record.cell as CellId,
            evidence,
        };
        self.ledger.check(cells, &obs)?;
        if self.ledger.contains(&obs.vehicle, obs.seq) {
            return Ok(None);
        }
        Ok(Some(Incoming::Observation(obs)))
    }

    /// The version, the sender's id (valid, not this vehicle's) and the search.
    fn check_sender(&self, record: &FleetRecord, vehicle: &str) -> Result<(), FleetRefused> {
        let (vehicle, seq) = (vehicle.to_owned(), record.sequence);
        if record.version != WIRE_VERSION {
            return Err(FleetRefused::Version {
                vehicle,
                seq,
                version: record.version,
            });
        }
        validate_vehicle_id(&vehicle).map_err(FleetError::from)?;
        if vehicle == self.spec.vehicle {
            return Err(FleetRefused::Own { vehicle, seq });
        }
        if record.search != self.spec.search_fingerprint {
            return Err(FleetRefused::OtherSearch {
                vehicle,
                seq,
                got: record.search,
                expected: self.spec.search_fingerprint,
                search: self.spec.search.clone(),
            });
        }
        Ok(())
    }

    fn claim_of(
        record: &FleetRecord,
        vehicle: String,
        cells: usize,
    ) -> Result<Incoming, FleetRefused> {
        if record.claim_len as usize > MAX_CLAIM_CELLS {
            return Err(FleetRefused::ClaimTooLong {
                vehicle,
                len: record.claim_len,
            });
        }
        let claimed: Vec<CellId> = record.claim().iter().map(|&c| c as CellId).collect();
        if let Some(&cell) = claimed.iter().find(|&&c| c >= cells) {
            return Err(FleetRefused::ClaimOffGrid {
                vehicle,
                cell,
                cells,
            });
        }
        Ok(Incoming::Claim(FleetClaim {
            vehicle,
            cells: claimed,
        }))
    }

    /// Applies another vehicle's observation to `belief` (once: a repeat changes nothing) and
    /// counts it as hearing its vehicle at `now_s`. Its own observations are refused here:
    /// they enter through [`FleetState::share`].
    pub fn apply(
        &mut self,
        belief: &mut Belief,
        obs: &Observation,
        now_s: f64,
    ) -> Result<Outcome, FleetRefused> {
        if obs.vehicle == self.spec.vehicle {
            return Err(FleetRefused::Own {
                vehicle: obs.vehicle.clone(),
                seq: obs.seq,
            });
        }
        let outcome = self.ledger.apply(belief, obs)?;
        if outcome != Outcome::Repeat {
            self.applied.push(obs.clone());
            self.claims.heard(&obs.vehicle, now_s);
        }
        Ok(outcome)
    }

    /// Another vehicle's claim, heard at `now_s`.
    pub fn apply_claim(&mut self, claim: &FleetClaim, now_s: f64) {
        self.claims.update(&claim.vehicle, &claim.cells, now_s);
    }

    /// Multiplies `belief` by every observation applied so far, in the order applied (a new
    /// prior from the ground keeps the whole fleet's evidence).
    pub fn apply_all(&self, belief: &mut Belief) {
        for obs in &self.applied {
            match obs.evidence {
                Evidence::Look { ratio } => {
                    belief.observe_ratio(obs.cell, ratio);
                }
                Evidence::Verdict(Verdict::Rejected) => {
                    belief.reject_false_alarm(obs.cell);
                }
                Evidence::Verdict(Verdict::Confirmed) => {}
            }
        }
    }

    /// The own claim of a decision: the planner's plan (`plan`, starting with the chosen
    /// cell), or the chosen `cell` alone for a planner that keeps none; at most
    /// [`MAX_CLAIM_CELLS`].
    pub fn decided(&mut self, plan: &[CellId], cell: CellId) {
        self.plan.clear();
        if plan.is_empty() {
            self.plan.push(cell);
        } else {
            self.plan.extend(plan.iter().copied().take(MAX_CLAIM_CELLS));
        }
    }

    /// The own claim made at the last decision.
    pub fn plan(&self) -> &[CellId] {
        &self.plan
    }

    /// The own observations not handed out yet, oldest first; they count as handed out now.
    pub fn take_unsent(&mut self) -> Vec<Observation> {
        let unsent = self.own[self.handed_out..].to_vec();
        self.handed_out = self.own.len();
        unsent
    }

    /// The own observations from sequence `seq` on (all of them from 0 or 1), for a resend.
    pub fn own_from(&self, seq: u64) -> &[Observation] {
        let from = usize::try_from(seq.saturating_sub(1)).unwrap_or(usize::MAX);
        &self.own[from.min(self.own.len())..]
    }

    /// Own observations so far (the last own sequence number).
    pub fn own_count(&self) -> u64 {
        self.own.len() as u64
    }

    /// `current` when it differs from the own claim last handed out (which it then becomes).
    pub fn take_claim(&mut self, current: Vec<CellId>) -> Option<Vec<CellId>> {
        if self.claim_handed_out.as_ref() == Some(&current) {
            return None;
        }
        self.claim_handed_out = Some(current.clone());
        Some(current)
    }

    /// The wire record of own observation `obs`, made at mission time `time_s`.
    pub fn observation_record(&self, obs: &Observation, time_s: f64) -> FleetRecord {
        let kind = match obs.evidence {
            Evidence::Look { .. } => FleetKind::Look,
            Evidence::Verdict(Verdict::Rejected) => FleetKind::Rejected,
            Evidence::Verdict(Verdict::Confirmed) => FleetKind::Confirmed,
        };
        let mut r = FleetRecord::new(kind, &self.spec.vehicle, self.spec.search_fingerprint);
        r.sequence = obs.seq;
        r.time_s = time_s;
        r.cell = u32::try_from(obs.cell).unwrap_or(u32::MAX);
        if let Evidence::Look { ratio } = obs.evidence {
            r.ratio = ratio;
        }
        r
    }

    /// The wire record of the own claim `cells`, made at mission time `time_s`.
    pub fn claim_record(&self, cells: &[CellId], time_s: f64) -> FleetRecord {
        let mut r = FleetRecord::new(
            FleetKind::Claim,
            &self.spec.vehicle,
            self.spec.search_fingerprint,
        );
        r.time_s = time_s;
        let wire: Vec<u32> = cells
            .iter()
            .map(|&c| u32::try_from(c).unwrap_or(u32::MAX))
            .collect();
        r.set_claim(&wire);
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::belief::SensorModel;
    use crate::prior::Prior;
    use mission::grid::Grid;
    use rand::seq::SliceRandom;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn belief(grid: &Grid) -> Belief {
        let w: Vec<f64> = (0..grid.len()).map(|i| 1.0 + (i % 7) as f64).collect();
        let prior = Prior::from_weights(grid, w, "test").expect("prior");
        Belief::new(
            grid,
            &prior,
            SensorModel::new(0.1, 0.01).expect("sensor"),
            1,
        )
        .with_pyramid(grid)
    }

    fn look(vehicle: &str, seq: u64, cell: CellId, ratio: f64) -> Observation {
        Observation {
            vehicle: vehicle.into(),
            seq,
            cell,
            evidence: Evidence::Look { ratio },
        }
    }

    /// Three vehicles' observations: looks of several ratios, often at the same cells, and
    /// rejections.
    fn fleet_looks(grid: &Grid, rng: &mut ChaCha8Rng) -> Vec<Observation> {
        let mut out = Vec::new();
        for vehicle in ["uav1", "uav2", "uav3"] {
            for seq in 1..=120 {
                let cell = rng.gen_range(0..grid.len().min(30));
                let evidence = if rng.gen_bool(0.05) {
                    Evidence::Verdict(Verdict::Rejected)
                } else {
                    Evidence::Look {
                        ratio: [0.1 / 0.99, 0.08, 0.6, 1.7, 12.0][rng.gen_range(0..5)],
                    }
                };
                out.push(Observation {
                    vehicle: vehicle.into(),
                    seq,
                    cell,
                    evidence,
                });
            }
        }
        out
    }

    #[test]
    fn the_same_looks_in_any_order_and_with_repeats_give_the_same_map() {
        let grid = Grid::new(8, 6, 30.0, 22.0);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let looks = fleet_looks(&grid, &mut rng);
        let fold = |order: &[Observation]| {
            let mut b = belief(&grid);
            let mut ledger = Ledger::new();
            for obs in order {
                ledger.apply(&mut b, obs).expect("valid");
            }
            (b.probabilities(), ledger.len())
        };
        let (reference, n) = fold(&looks);
        assert_eq!(n, looks.len());
        for trial in 0..10 {
            let mut order = looks.clone();
            // Every look once more (a catch-up after a partition), then shuffled.
            order.extend(looks.iter().filter(|_| rng.gen_bool(0.5)).cloned());
            order.shuffle(&mut rng);
            let (map, n) = fold(&order);
            assert_eq!(n, looks.len(), "trial {trial}: repeats applied once");
            for (cell, (a, b)) in map.iter().zip(&reference).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-12,
                    "trial {trial}, cell {cell}: {a} vs {b}"
                );
            }
        }
        // A repeat is recognised and leaves the map as it is.
        let mut b = belief(&grid);
        let mut ledger = Ledger::new();
        let first = look("uav2", 1, 3, 0.1);
        assert_eq!(ledger.apply(&mut b, &first), Ok(Outcome::Applied));
        let after = b.probabilities();
        assert_eq!(ledger.apply(&mut b, &first), Ok(Outcome::Repeat));
        assert_eq!(b.probabilities(), after);
    }

    #[test]
    fn a_confirmation_ends_the_search_and_names_its_vehicle() {
        let grid = Grid::new(4, 4, 30.0, 22.0);
        let mut b = belief(&grid);
        let mut ledger = Ledger::new();
        let confirmed = Observation {
            vehicle: "uav3".into(),
            seq: 9,
            cell: 5,
            evidence: Evidence::Verdict(Verdict::Confirmed),
        };
        assert_eq!(ledger.apply(&mut b, &confirmed), Ok(Outcome::Found));
        assert_eq!(ledger.found(), Some(("uav3", 5)));
    }

    #[test]
    fn the_ledger_names_what_a_rejoining_vehicle_lacks() {
        let grid = Grid::new(4, 4, 30.0, 22.0);
        let mut b = belief(&grid);
        let mut ledger = Ledger::new();
        for seq in [1, 2, 3, 5, 8] {
            ledger
                .apply(&mut b, &look("uav1", seq, 0, 0.5))
                .expect("valid");
        }
        assert_eq!(ledger.contiguous("uav1"), 3);
        assert_eq!(ledger.missing("uav1"), vec![4, 6, 7]);
        assert_eq!(ledger.contiguous("uav9"), 0);
        assert!(ledger.contains("uav1", 8) && !ledger.contains("uav1", 4));
    }

    #[test]
    fn bad_observations_are_refused_with_what_and_where() {
        let grid = Grid::new(4, 4, 30.0, 22.0);
        let mut b = belief(&grid);
        let before = b.probabilities();
        let mut ledger = Ledger::new();
        let cases = [
            (
                look("uav1", 1, 16, 0.5),
                "cell 16 is not on the grid of 16 cells",
            ),
            (look("uav1", 2, 3, f64::NAN), "uav1#2: likelihood ratio NaN"),
            (look("uav1", 3, 3, -1.0), "uav1#3: likelihood ratio -1"),
            (
                look("uav1", 0, 3, 0.5),
                "uav1#0: sequence numbers start at 1",
            ),
            (
                look("uav/1", 4, 3, 0.5),
                "vehicle id \"uav/1\" is not valid",
            ),
        ];
        for (obs, want) in cases {
            let e = ledger.apply(&mut b, &obs).expect_err("refused").to_string();
            assert!(e.contains(want), "{e}");
        }
        assert!(ledger.is_empty());
        assert_eq!(b.probabilities(), before);
    }

    #[test]
    fn claims_leave_out_the_own_vehicle_and_lapse_when_quiet() {
        let mut claims = Claims::new(5.0);
        claims.update("uav1", &[7, 3, 3], 0.0);
        claims.update("uav2", &[9, 3], 2.0);
        assert_eq!(claims.active("uav1", 2.0), vec![3, 9]);
        assert_eq!(claims.active("uav3", 2.0), vec![3, 7, 9]);
        // uav1 goes quiet; uav2 keeps talking.
        claims.heard("uav2", 6.5);
        assert_eq!(claims.active("uav3", 6.5), vec![3, 9]);
        claims.update("uav2", &[10], 7.0);
        assert_eq!(claims.active("uav3", 7.0), vec![10]);
        claims.release("uav2");
        assert!(claims.active("uav3", 7.0).is_empty());
    }
}
