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
use messages::{Verdict, validate_vehicle_id};
use mission::grid::CellId;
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

    fn check(&self, cells: usize, obs: &Observation) -> Result<(), FleetError> {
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
