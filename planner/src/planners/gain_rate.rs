//! Gain-rate planner: plans over travel time, not cell count, to come close to the
//! detection-time floor ([`crate::floor`]).
//!
//! **Idea.** For a stationary target, ordering looks by detection probability gained per unit
//! of time is what minimises the mean time to find when moves are free (the floor's greedy rule
//! is that rule with equal costs; Smith's ratio rule for sequencing gives the same with
//! unequal ones). A drone pays for moves, so the planner ranks *short plans* instead of single
//! looks: for each candidate destination c it rolls out a plan "fly to c, then keep stepping to
//! the neighbour of highest gain per second" for up to `depth` looks, applying the
//! no-detection update to the cells it plans to see, and scores c by the best prefix of that
//! plan: `max_n (Σ_{k≤n} (1−e_d)·p_k) / (Σ_{k≤n} t_k)`, with t_k the flight plus hover time of
//! the k-th look. The prefix maximum lets a far destination win when the mass around it pays
//! for the flight, while a rich neighbour wins at once. It re-plans after every observation.
//!
//! **Candidates.** The 8 neighbours of the current cell, plus the `far` cells with the largest
//! single-look rate `(1−e_d)·p_c / (travel + hover)` anywhere on the map, each at least
//! `spacing + 1` cells (Chebyshev) from the distant candidates already taken, found best-first
//! on the belief's [`crate::pyramid::Pyramid`]: a block's bound is its largest cell weight
//! over the least time to reach any cell of it, so only blocks that can still hold a better
//! cell are opened and a decision costs O(far · log M) nodes plus the rollouts, O(depth · 8)
//! each, never a pass over the map. The spacing matters: without it the best-rate cells crowd
//! into the bump the drone is already in (their flight is short), two starts a cell apart
//! roll out nearly the same plan, and a richer bump farther away is never even scored.
//!
//! **Band.** The rollouts value a look at `min(p, band · p_max)`, `p_max` being the
//! probability of the map's best cell: the cells within `band` of the best count as equally
//! rich, so among them the plan takes the cheapest to reach. Their order matters little (they
//! are within 30 % of each other at `band` = 0.7), while following it exactly costs turns and
//! jumps on every pass, which the floor never pays. On 2,000 missions of `paper-gmm` the ratio
//! to the floor moved by −0.010, −0.014, −0.015, −0.011 and −0.001 at `band` 0.6, 0.65, 0.7,
//! 0.75 and 0.8 (paired standard error about 0.005), all from less flight per look; at 0.4 it
//! lost 0.011 on 1,000 missions (more looks). On 1,000 missions of `paper-gu`, 0.7 gained 0.013.
//!
//! **Parameters.** `depth` = 12 looks: long enough that a rollout crossing exhausted cells
//! reaches fresh mass (a 2σ Gaussian bump at 25 m altitude spans about 10–20 cells), short
//! enough that planned updates stay close to what will happen (8 and 16 did no better). `far`
//! = 32: distant candidates are what lets the drone leave a searched patch for the right one;
//! measured on 300 missions of `paper-gmm` / `paper-gu`, the mean time over the floor's was
//! 1.65 / 1.27 with 2, 1.18 / 1.14 with 6, 1.13 / 1.06 with 16, 1.10 / 1.05 with 32 and
//! 1.12 / 1.04 with 64, at a decision cost that grows linearly with `far` (all without
//! spacing). `spacing` = 4 cells: on 2,000 missions of `paper-gmm` (seed 1, depth 12, far 32,
//! no band) the ratio was 1.129 with no spacing, 1.122 with 2 and 3, 1.114 with 4, 1.121 with 6
//! and 1.117 with 9 (paired standard error of each difference about 0.006); on 1,000 missions of
//! `paper-gu` spacing 4 took it from 1.073 to 1.059. Keeping the 8 best-rate cells unspaced
//! beside 24 spaced ones lost most of the gain (1.124).

use super::{Planner, SearchState};
use crate::pyramid::{Block, Pyramid};
use mission::grid::{CellId, Grid, NEIGHBOUR_OFFSETS};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Looks planned ahead per candidate.
pub const DEFAULT_DEPTH: usize = 12;
/// Distant candidates per decision.
pub const DEFAULT_FAR: usize = 32;
/// Least gap, in cells, between two distant candidates.
pub const DEFAULT_SPACING: usize = 4;
/// Share of the best cell's probability above which cells count as equally rich.
pub const DEFAULT_BAND: f64 = 0.7;

/// The gain-rate planner (see the module documentation).
pub struct GainRate {
    depth: usize,
    far: usize,
    spacing: usize,
    band: f64,
    /// The last decision's plan: the best prefix of the winning rollout.
    plan: Vec<CellId>,
}

/// Leaves the best-first search may visit per distant candidate it is asked for.
const MAX_LEAVES_PER_CANDIDATE: usize = 16;

/// A pyramid block in the best-first search, ordered by its bound.
struct Bounded(f64, Block);

impl PartialEq for Bounded {
    fn eq(&self, other: &Self) -> bool {
        self.0.total_cmp(&other.0) == Ordering::Equal
    }
}
impl Eq for Bounded {}
impl PartialOrd for Bounded {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Bounded {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

impl GainRate {
    /// A planner rolling out `depth` looks for the neighbours and `far` distant candidates,
    /// any two of which are more than `spacing` cells apart (0: no spacing), with no band.
    pub fn new(depth: usize, far: usize, spacing: usize) -> GainRate {
        GainRate {
            depth: depth.max(1),
            far,
            spacing,
            band: 1.0,
            plan: Vec::new(),
        }
    }

    /// The same planner valuing looks at `min(p, band · p_max)` (see the module
    /// documentation); `band` is clamped to (0, 1], and 1 values every look at its p.
    pub fn with_band(self, band: f64) -> GainRate {
        GainRate {
            band: band.clamp(f64::MIN_POSITIVE, 1.0),
            ..self
        }
    }

    /// The probability above which a look counts as no richer: `band` times the best cell's.
    fn value_cap(&self, state: &SearchState<'_>, pyramid: &Pyramid) -> f64 {
        if self.band < 1.0 {
            self.band * state.belief.p(pyramid.argmax())
        } else {
            f64::INFINITY
        }
    }

    /// Least flight time from `cell` to any waypoint of the block, seconds.
    fn min_travel_s(
        state: &SearchState<'_>,
        cell: CellId,
        bounds: ((usize, usize), (usize, usize)),
    ) -> f64 {
        let grid = state.grid;
        let (gc, gr) = grid.gap_to_block(cell, bounds.0, bounds.1);
        let dx = gc as f64 * grid.cell_w;
        let dy = gr as f64 * grid.cell_h;
        (dx * dx + dy * dy).sqrt() / state.kinematics.speed_mps
    }

    /// The `far` cells of highest single-look rate that are neither `current` nor its
    /// neighbours, each more than `spacing` cells from those taken before, best-first over the
    /// pyramid. Gives up after `MAX_LEAVES_PER_CANDIDATE · far` leaves, so that a flat map
    /// where most leaves fall inside the spacing of a taken one stays cheap.
    fn far_candidates(&self, state: &SearchState<'_>, pyramid: &Pyramid, out: &mut Vec<CellId>) {
        let current = state.current;
        let (cc, cr) = state.grid.col_row(current);
        let hover = state.kinematics.hover_s;
        let bound = |b: Block| {
            pyramid.max(b) / (Self::min_travel_s(state, current, pyramid.cell_bounds(b)) + hover)
        };
        let first = out.len();
        let mut leaves = 0;
        let mut heap = BinaryHeap::new();
        heap.push(Bounded(bound(pyramid.root()), pyramid.root()));
        while let Some(Bounded(value, b)) = heap.pop() {
            if value <= 0.0 || out.len() >= self.far {
                break;
            }
            if b.level == 0 {
                leaves += 1;
                if leaves > MAX_LEAVES_PER_CANDIDATE * self.far {
                    break;
                }
                let spaced = out[first..].iter().all(|&taken| {
                    let (tc, tr) = state.grid.col_row(taken);
                    tc.abs_diff(b.col) > self.spacing || tr.abs_diff(b.row) > self.spacing
                });
                let cell = state.grid.id(b.col, b.row);
                let near = b.col.abs_diff(cc) <= 1 && b.row.abs_diff(cr) <= 1;
                if spaced && !near && !state.is_claimed(cell) {
                    out.push(cell);
                }
                continue;
            }
            for child in pyramid.children(b) {
                heap.push(Bounded(bound(child), child));
            }
        }
    }

    /// Best prefix gain rate of the plan that starts by flying to `first`, each look valued
    /// at most at `cap`; a cell another vehicle has claimed is valued as if that vehicle's
    /// look had already missed. `record`, when given, receives the looks of the best prefix.
    fn rollout_rate(
        &self,
        state: &SearchState<'_>,
        first: CellId,
        cap: f64,
        mut record: Option<&mut Vec<CellId>>,
    ) -> f64 {
        let grid = state.grid;
        let belief = state.belief;
        let kin = state.kinematics;
        let e_d = belief.sensor().e_d;
        let q = 1.0 - e_d;
        // Cells this plan looks at, with how often: the planned no-detection updates.
        let mut planned: Vec<(CellId, i32)> = Vec::with_capacity(self.depth);
        let p_eff = |planned: &[(CellId, i32)], cell: CellId| {
            let misses = planned
                .iter()
                .find(|(c, _)| *c == cell)
                .map_or(0, |&(_, n)| n)
                + i32::from(state.is_claimed(cell));
            (belief.p(cell) * e_d.powi(misses)).min(cap)
        };
        let mut time = kin.travel_s(grid, state.current, first) + kin.hover_s;
        let mut gain = q * p_eff(&planned, first);
        let mut best = gain / time;
        let (mut looks, mut best_len) = (1, 1);
        if let Some(r) = record.as_deref_mut() {
            r.clear();
            r.push(first);
        }
        planned.push((first, 1));
        let mut at = first;
        for _ in 1..self.depth {
            let mut step: Option<(f64, CellId, f64, f64)> = None;
            for &(dc, dr) in &NEIGHBOUR_OFFSETS {
                let Some(n) = grid.offset(at, dc, dr) else {
                    continue;
                };
                let t = kin.travel_s(grid, at, n) + kin.hover_s;
                let g = q * p_eff(&planned, n);
                if step.is_none_or(|(rate, ..)| g / t > rate) {
                    step = Some((g / t, n, g, t));
                }
            }
            let Some((_, n, g, t)) = step else { break };
            time += t;
            gain += g;
            looks += 1;
            if gain / time > best {
                best = gain / time;
                best_len = looks;
            }
            if let Some(r) = record.as_deref_mut() {
                r.push(n);
            }
            match planned.iter_mut().find(|(c, _)| *c == n) {
                Some(entry) => entry.1 += 1,
                None => planned.push((n, 1)),
            }
            at = n;
        }
        if let Some(r) = record {
            r.truncate(best_len);
        }
        best
    }
}

impl Default for GainRate {
    fn default() -> Self {
        GainRate::new(DEFAULT_DEPTH, DEFAULT_FAR, DEFAULT_SPACING).with_band(DEFAULT_BAND)
    }
}

impl Planner for GainRate {
    fn name(&self) -> &str {
        "gain-rate"
    }

    fn next_cell(&mut self, state: &SearchState<'_>) -> CellId {
        let grid: &Grid = state.grid;
        let mut candidates: Vec<CellId> = NEIGHBOUR_OFFSETS
            .iter()
            .filter_map(|&(dc, dr)| grid.offset(state.current, dc, dr))
            .collect();
        // `PlannerKind::build` refuses a belief without a pyramid; a caller that passes
        // another belief later still gets the same decision, from a pyramid built for it (O(M)).
        let built;
        let pyramid = match state.belief.pyramid() {
            Some(p) => p,
            None => {
                built = Pyramid::new(grid, &state.belief.probabilities());
                &built
            }
        };
        self.far_candidates(state, pyramid, &mut candidates);
        let cap = self.value_cap(state, pyramid);
        let mut best: Option<(f64, CellId)> = None;
        for &c in &candidates {
            let rate = self.rollout_rate(state, c, cap, None);
            if best.is_none_or(|(r, _)| rate > r) {
                best = Some((rate, c));
            }
        }
        let next = best.map_or(state.current, |(_, c)| c);
        let mut plan = std::mem::take(&mut self.plan);
        self.rollout_rate(state, next, cap, Some(&mut plan));
        self.plan = plan;
        next
    }

    fn plan(&self) -> &[CellId] {
        &self.plan
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::belief::{Belief, SensorModel};
    use crate::planners::Kinematics;
    use crate::prior::Prior;

    fn state<'a>(grid: &'a Grid, belief: &'a Belief, current: CellId) -> SearchState<'a> {
        SearchState {
            claimed: &[],
            grid,
            belief,
            current,
            kinematics: Kinematics {
                speed_mps: 20.0,
                hover_s: 3.0,
            },
        }
    }

    /// A belief over the prior `weights`, e_d = 0.1 and e_f = 0, with the pyramid gain-rate needs.
    fn belief_with_pyramid(grid: &Grid, weights: Vec<f64>) -> Belief {
        let prior = Prior::from_weights(grid, weights, "t").unwrap();
        Belief::new(grid, &prior, SensorModel::new(0.1, 0.0).unwrap(), 1).with_pyramid(grid)
    }

    fn pyr(belief: &Belief) -> &Pyramid {
        belief.pyramid().expect("built with a pyramid")
    }

    #[test]
    fn decides_the_same_on_a_belief_without_pyramid() {
        // Distant mass only: without its distant candidates the planner would stay among
        // the empty neighbours (as it did before, silently).
        let grid = Grid::new(30, 30, 30.0, 30.0);
        let mut w = vec![1e-9; grid.len()];
        w[grid.id(25, 20)] = 1.0;
        w[grid.id(5, 28)] = 0.6;
        let with = belief_with_pyramid(&grid, w.clone());
        let prior = Prior::from_weights(&grid, w, "t").unwrap();
        let without = Belief::new(&grid, &prior, SensorModel::new(0.1, 0.0).unwrap(), 1);
        let mut planner = GainRate::default();
        let a = planner.next_cell(&state(&grid, &with, 0));
        let b = planner.next_cell(&state(&grid, &without, 0));
        assert_eq!(a, grid.id(25, 20));
        assert_eq!(a, b);
    }

    #[test]
    fn build_refuses_a_belief_without_pyramid() {
        let grid = Grid::new(5, 5, 30.0, 30.0);
        let prior = Prior::uniform(&grid);
        let belief = Belief::new(&grid, &prior, SensorModel::new(0.1, 0.0).unwrap(), 1);
        let err = crate::planners::PlannerKind::gain_rate()
            .build(&grid, &belief, 0)
            .err()
            .expect("refused");
        assert_eq!(
            err,
            crate::planners::PlannerError::NeedsPyramid {
                planner: "gain-rate"
            }
        );
    }

    #[test]
    fn flies_to_distant_mass_when_neighbourhood_is_empty() {
        let grid = Grid::new(40, 40, 30.0, 30.0);
        let mut w = vec![1e-9; grid.len()];
        for c in 30..34 {
            for r in 30..34 {
                w[grid.id(c, r)] = 1.0;
            }
        }
        let belief = belief_with_pyramid(&grid, w);
        let next = GainRate::default().next_cell(&state(&grid, &belief, 0));
        let (c, r) = grid.col_row(next);
        assert!(
            (30..34).contains(&c) && (30..34).contains(&r),
            "went to {c},{r}"
        );
    }

    #[test]
    fn a_second_vehicle_leaves_the_first_ones_plan_to_it() {
        // Two bumps of 4×4 cells, the nearer one richer: alone, both vehicles would fly to it.
        let grid = Grid::new(40, 40, 30.0, 30.0);
        let mut w = vec![1e-9; grid.len()];
        for c in 0..4 {
            for r in 0..4 {
                w[grid.id(10 + c, 10 + r)] = 1.0;
                w[grid.id(30 + c, 30 + r)] = 0.8;
            }
        }
        let belief = belief_with_pyramid(&grid, w);
        let in_bump = |cell: CellId, at: usize| {
            let (c, r) = grid.col_row(cell);
            (at..at + 4).contains(&c) && (at..at + 4).contains(&r)
        };
        let mut first = GainRate::default();
        let a = first.next_cell(&state(&grid, &belief, 0));
        assert!(in_bump(a, 10), "the first goes to the richer bump");
        let plan = first.plan().to_vec();
        assert_eq!(plan[0], a, "the plan starts with the chosen cell");
        assert!(
            plan.len() > 1 && plan.iter().all(|&c| in_bump(c, 10)),
            "{plan:?}"
        );
        let alone = GainRate::default().next_cell(&state(&grid, &belief, 0));
        assert_eq!(alone, a, "without claims the second does the same");
        let mut claimed = plan.clone();
        claimed.sort_unstable();
        claimed.dedup();
        // Claimed cells count as already missed once (×e_d = 0.1) in the rollouts; the second
        // vehicle needs its own cells, not the first one's.
        let mut with_claims = state(&grid, &belief, 0);
        with_claims.claimed = &claimed;
        let mut second = GainRate::default();
        let b = second.next_cell(&with_claims);
        assert!(!claimed.contains(&b), "went to a claimed cell {b}");
        assert!(
            second.plan().iter().all(|c| !claimed.contains(c)),
            "the second plan avoids every claimed cell: {:?}",
            second.plan()
        );
    }

    #[test]
    fn prefers_a_rich_neighbour_to_a_slightly_richer_far_cell() {
        let grid = Grid::new(40, 40, 30.0, 30.0);
        let mut w = vec![1e-9; grid.len()];
        w[grid.id(1, 0)] = 1.0;
        w[grid.id(39, 39)] = 1.2;
        let belief = belief_with_pyramid(&grid, w);
        assert_eq!(
            GainRate::default().next_cell(&state(&grid, &belief, 0)),
            grid.id(1, 0)
        );
    }

    #[test]
    fn band_takes_the_cheap_step_among_cells_near_the_best() {
        // Cells 30 m wide and 20 m tall: a step up costs 1.0 s of flight, a step right 1.5 s.
        let grid = Grid::new(20, 20, 30.0, 20.0);
        let mut w = vec![1e-9; grid.len()];
        w[grid.id(11, 10)] = 1.0;
        w[grid.id(10, 11)] = 0.8;
        let belief = belief_with_pyramid(&grid, w);
        let at = state(&grid, &belief, grid.id(10, 10));
        assert_eq!(GainRate::new(12, 32, 4).next_cell(&at), grid.id(11, 10));
        assert_eq!(
            GainRate::new(12, 32, 4).with_band(0.7).next_cell(&at),
            grid.id(10, 11)
        );
    }

    #[test]
    fn far_candidates_are_the_best_rate_cells() {
        let grid = Grid::new(16, 16, 30.0, 30.0);
        let mut w = vec![0.0; grid.len()];
        w[grid.id(10, 10)] = 5.0;
        w[grid.id(3, 12)] = 4.0;
        w[grid.id(15, 0)] = 1.0;
        w[grid.id(1, 1)] = 9.0; // a neighbour: never a far candidate
        let belief = belief_with_pyramid(&grid, w);
        let mut far = Vec::new();
        GainRate::new(4, 2, 0).far_candidates(&state(&grid, &belief, 0), pyr(&belief), &mut far);
        assert_eq!(far.len(), 2);
        assert!(
            far.contains(&grid.id(10, 10)) && far.contains(&grid.id(3, 12)),
            "{far:?}"
        );
    }

    #[test]
    fn spaced_far_candidates_leave_the_crowded_bump_for_the_next() {
        let grid = Grid::new(30, 30, 30.0, 30.0);
        let mut w = vec![0.0; grid.len()];
        // A bump of nine rich cells near the drone and a single poorer cell far away.
        for c in 10..13 {
            for r in 10..13 {
                w[grid.id(c, r)] = 5.0;
            }
        }
        w[grid.id(25, 25)] = 2.0;
        let belief = belief_with_pyramid(&grid, w);
        let at = state(&grid, &belief, grid.id(8, 8));
        let mut crowded = Vec::new();
        GainRate::new(4, 2, 0).far_candidates(&at, pyr(&belief), &mut crowded);
        assert!(
            crowded.iter().all(|&c| grid.col_row(c).0 < 13),
            "{crowded:?}"
        );
        let mut spaced = Vec::new();
        GainRate::new(4, 2, 4).far_candidates(&at, pyr(&belief), &mut spaced);
        assert_eq!(spaced.len(), 2);
        assert!(spaced.contains(&grid.id(25, 25)), "{spaced:?}");
    }
}
