//! The paper's windowing planner (Algorithm 1, eqs. `defineregion` to `minimizeT`), as we read it.
//!
//! Two levels, both re-evaluated on the updated map:
//!
//! * **Region choice** (eq. `argmaxregion`, `argmaxregion1` and the R_n rule). Cells are grouped
//!   into W×W regions. From the current region R_c: R_max is the region of highest mass,
//!   R_max^local the best of the 8 neighbours of R_c, R_p the neighbour of R_c on the straight
//!   line towards R_max (the 8-direction nearest to it). The next region is R_p when
//!   `P(R_max)/P(R_max^local) > d(R_c,R_max)/d(R_c,R_max^local)` (centre distances in metres),
//!   else R_max^local. Settled here: when R_c itself is R_max the drone stays in R_c (the rule
//!   needs R_max ≠ R_c to define R_p); ties go to the lowest region index.
//! * **Cell step** (eqs. `argminimizeT`, `minimizeT`). From the current cell o_t each of the 8
//!   neighbours a is scored by the straight run of up to W cells starting at a in the direction
//!   o_t→a: `E[T_a] = Σ_i t_i·p_{a_i} + (t_L + (M−W)·τ)·(1 − Σ_i p_{a_i})`, with t_i the
//!   flight plus hover time until the i-th photo of the run, t_L that of its last photo, and τ
//!   the time of one look along the shorter cell side, which puts the paper's "(M−W) steps" in
//!   seconds. The lowest score wins, ties to the first neighbour in [`NEIGHBOUR_OFFSETS`] order.
//!   Two changes to the printed form: a target outside the run is found only after the run, so
//!   its time t_L is counted (the paper drops it), and the remaining steps are at least one
//!   (`max(M−W, 1)`). Without them the score of a run that holds mass can exceed that of an
//!   empty one when W is near M, and at W = M the term vanished altogether: the drone headed
//!   for the emptiest cells and never found the target.
//!
//! A literal reading livelocks (DESIGN.md §2): re-deciding every W observations even while in
//! transit let the drone shuttle between two regions over exhausted cells, and runs that reached
//! out of the region pulled it between two cells. So, our reading:
//!
//! * W observations are counted only *inside* the chosen region; the region is re-decided after
//!   W of them. Outside it the drone is in transit: only neighbours that bring it closer (in
//!   cells) to the chosen region are candidates, so it arrives in at most the region distance
//!   steps. Photos are taken and the map is updated on every step, in transit too.
//! * Inside the region, candidates and runs are clipped to the region. When no run holds as
//!   much probability as the region's most probable cell (all runs from here start on searched
//!   cells), the drone steps towards that cell instead, choosing among the neighbours that bring
//!   it closer by the same score. Any cell of a W×W region is at most W−1 king moves away, so
//!   each stay of W looks reaches the region's best cell. Without this rule the drone entered a
//!   region at the same cell every time, spent its W looks on the same searched cells and
//!   shuttled between two regions forever (seen on `paper-gmm`, mission 155 of seed 1).
//!   Otherwise it follows the best run, but only to a neighbour from which the region's best
//!   cell can still be reached within the stay's remaining looks. So every stay looks at the
//!   best cell of its region: the best cell changes only when it is looked at, since a look
//!   elsewhere scales all other cells alike. Without this rule large windows livelocked too
//!   (W = 20, `paper-gmm`, mission 3 of seed 1: 37,343 looks over 68 cells, never the
//!   target's; and small grids with W near M, found by `tests/windowing.rs`).
//! * With no candidate (a 1×1 region), the drone looks at the current cell again.
//!
//! Every region decision is thus followed by W looks inside the chosen region that include its
//! best cell, so no region keeps winning forever and missions end (tested below and in
//! `tests/windowing.rs` for random W in 1..=M on random small grids).
//!
//! **Window.** W ranges over 1..=M; [`crate::planners::PlannerKind::build`] refuses W = 0 and
//! W > M. From W = max(cols, rows) on there is one region, the whole grid, and the planner
//! plans cell by cell with runs of up to W cells (clipped to the grid).

use super::{Planner, SearchState};
use crate::belief::{Belief, RegionId, RegionLayout};
use mission::grid::{CellId, Grid, NEIGHBOUR_OFFSETS};

/// The windowing planner with window W.
pub struct Windowing {
    w: usize,
    layout: RegionLayout,
    target: Option<RegionId>,
    looks_in_target: usize,
}

impl Windowing {
    /// A windowing planner on `grid` with window `w` (W ≥ 1; W of the grid's larger side or
    /// more gives one region and cell-level planning; [`crate::planners::PlannerKind::build`]
    /// checks W in 1..=M).
    pub fn new(grid: &Grid, w: usize) -> Windowing {
        Windowing {
            w: w.max(1),
            layout: RegionLayout::new(grid, w),
            target: None,
            looks_in_target: 0,
        }
    }

    fn region_distance(&self, grid: &Grid, a: RegionId, b: RegionId) -> f64 {
        let (ax, ay) = self.layout.centre(a, grid);
        let (bx, by) = self.layout.centre(b, grid);
        ((ax - bx).powi(2) + (ay - by).powi(2)).sqrt()
    }

    /// The region rule of Algorithm 1.
    fn choose_region(&self, grid: &Grid, belief: &Belief, current: CellId) -> RegionId {
        let layout = &self.layout;
        let rc = layout.region_of(current);
        let r_max = belief.best_region();
        if r_max == rc {
            return rc;
        }
        let (cc, cr) = layout.col_row(rc);
        let neighbour = |dc: isize, dr: isize| {
            let (nc, nr) = (cc as isize + dc, cr as isize + dr);
            (nc >= 0 && nr >= 0 && (nc as usize) < layout.cols && (nr as usize) < layout.rows)
                .then(|| nr as usize * layout.cols + nc as usize)
        };
        let r_local = NEIGHBOUR_OFFSETS
            .iter()
            .filter_map(|&(dc, dr)| neighbour(dc, dr))
            .fold(None, |best: Option<RegionId>, r| match best {
                Some(b) if belief.region_weight(b) >= belief.region_weight(r) => Some(b),
                _ => Some(r),
            })
            .expect("a region other than R_c exists, so R_c has a neighbour");
        let (mc, mr) = layout.col_row(r_max);
        let (dx, dy) = (mc as f64 - cc as f64, mr as f64 - cr as f64);
        let scale = dx.abs().max(dy.abs());
        let r_p = neighbour((dx / scale).round() as isize, (dy / scale).round() as isize)
            .expect("the step towards an existing region stays on the layout");
        let p_local = belief.region_p(r_local);
        if p_local <= 0.0 {
            return r_p;
        }
        let mass_ratio = belief.region_p(r_max) / p_local;
        let distance_ratio =
            self.region_distance(grid, rc, r_max) / self.region_distance(grid, rc, r_local);
        if mass_ratio > distance_ratio {
            r_p
        } else {
            r_local
        }
    }

    /// Cells between the current cell and the nearest cell of `region`, in king moves.
    fn cells_to_region(&self, grid: &Grid, cell: CellId, region: RegionId) -> usize {
        let (cols, rows) = self.layout.cell_bounds(region, grid);
        let (dc, dr) = grid.gap_to_block(cell, cols, rows);
        dc.max(dr)
    }

    /// Eq. `minimizeT` for the run starting at `first` in direction `(dc, dr)`.
    fn run_score(
        &self,
        state: &SearchState<'_>,
        first: CellId,
        dir: (isize, isize),
        within: Option<RegionId>,
    ) -> (f64, f64) {
        let grid = state.grid;
        let kin = state.kinematics;
        let step_s = kin.travel_s(grid, state.current, first);
        let mut t = step_s + kin.hover_s;
        let mut cell = first;
        let mut score = 0.0;
        let mut mass = 0.0;
        for i in 0..self.w {
            let p = state.belief.p(cell);
            score += t * p;
            mass += p;
            if i + 1 == self.w {
                break;
            }
            match grid.offset(cell, dir.0, dir.1) {
                Some(next) if within.is_none_or(|r| self.layout.region_of(next) == r) => {
                    t += kin.travel_s(grid, cell, next) + kin.hover_s;
                    cell = next;
                }
                _ => break,
            }
        }
        // If the target is not in the run, it is found after the run (t, the time of its
        // last photo) and at least `(M−W)` more shortest looks; with W ≥ M at least one.
        let m = grid.len() as f64;
        let tau = kin.min_look_s(grid);
        let rest = (m - self.w as f64).max(1.0) * tau;
        let score = score + (t + rest) * (1.0 - mass).max(0.0);
        (score, mass)
    }

    /// The most probable cell of `region` (ties to the lowest index) and its probability.
    fn best_cell_in(&self, grid: &Grid, belief: &Belief, region: RegionId) -> (CellId, f64) {
        let ((c0, c1), (r0, r1)) = self.layout.cell_bounds(region, grid);
        let mut best = (grid.id(c0, r0), -1.0);
        for r in r0..r1 {
            for c in c0..c1 {
                let cell = grid.id(c, r);
                let p = belief.p(cell);
                if p > best.1 {
                    best = (cell, p);
                }
            }
        }
        best
    }
}

impl Planner for Windowing {
    fn name(&self) -> &str {
        "windowing"
    }

    fn next_cell(&mut self, state: &SearchState<'_>) -> CellId {
        let grid = state.grid;
        let current = state.current;
        let target = match self.target {
            Some(t) if self.looks_in_target < self.w => t,
            _ => {
                let t = self.choose_region(grid, state.belief, current);
                self.target = Some(t);
                self.looks_in_target = 0;
                t
            }
        };
        let in_target = self.layout.region_of(current) == target;
        let distance_now = self.cells_to_region(grid, current, target);
        // Candidates: (score, cell, run mass, king moves from the cell to the seek cell).
        let mut candidates = [(0.0, 0, 0.0, 0); 8];
        let mut count = 0;
        let (seek, seek_p) = self.best_cell_in(grid, state.belief, target);
        for &(dc, dr) in &NEIGHBOUR_OFFSETS {
            let Some(a) = grid.offset(current, dc, dr) else {
                continue;
            };
            let allowed = if in_target {
                self.layout.region_of(a) == target
            } else {
                self.cells_to_region(grid, a, target) < distance_now
            };
            if !allowed {
                continue;
            }
            let (score, mass) = self.run_score(state, a, (dc, dr), in_target.then_some(target));
            candidates[count] = (score, a, mass, grid.king_moves(a, seek));
            count += 1;
        }
        let lowest = |c: &mut dyn Iterator<Item = &(f64, CellId, f64, usize)>| {
            c.fold(
                None,
                |best: Option<(f64, CellId)>, &(s, a, _, _)| match best {
                    Some((bs, _)) if bs <= s => best,
                    _ => Some((s, a)),
                },
            )
        };
        let candidates = &candidates[..count];
        let mut best = lowest(&mut candidates.iter());
        let best_mass = best
            .and_then(|(_, a)| candidates.iter().find(|c| c.1 == a))
            .map_or(0.0, |c| c.2);
        if in_target && current != seek {
            let here = grid.king_moves(current, seek);
            let looks_left = self.w - self.looks_in_target;
            best = if best_mass < seek_p {
                // No run holds as much as the region's best cell: step towards that cell.
                lowest(&mut candidates.iter().filter(|c| c.3 < here))
            } else {
                // Follow the best run among the cells from which the region's best cell can
                // still be reached within this stay's looks.
                lowest(&mut candidates.iter().filter(|c| c.3 < looks_left))
            }
            .or(best);
        }
        let next = best.map_or(current, |(_, a)| a);
        if self.layout.region_of(next) == target {
            self.looks_in_target += 1;
        }
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::belief::SensorModel;
    use crate::planners::Kinematics;
    use crate::prior::Prior;

    fn kin() -> Kinematics {
        Kinematics {
            speed_mps: 20.0,
            hover_s: 3.0,
        }
    }

    #[test]
    fn heads_for_the_mass_and_searches_it() {
        let grid = Grid::new(12, 12, 30.0, 30.0);
        let mut w = vec![1e-6; grid.len()];
        w[grid.id(10, 10)] = 1.0;
        w[grid.id(11, 10)] = 1.0;
        let prior = Prior::from_weights(&grid, w, "t").unwrap();
        let mut belief = Belief::new(&grid, &prior, SensorModel::new(0.1, 0.0).unwrap(), 3);
        let mut planner = Windowing::new(&grid, 3);
        let mut current = grid.id(0, 0);
        let mut visited = Vec::new();
        for _ in 0..16 {
            current = planner.next_cell(&SearchState {
                claimed: &[],
                grid: &grid,
                belief: &belief,
                current,
                kinematics: kin(),
            });
            belief.observe_nothing(current);
            visited.push(current);
        }
        assert!(
            visited.contains(&grid.id(10, 10)) && visited.contains(&grid.id(11, 10)),
            "{visited:?}"
        );
        // Every step is a king move: the path is flyable.
        let mut prev = grid.id(0, 0);
        for &c in &visited {
            let (a, b) = (grid.col_row(prev), grid.col_row(c));
            assert!(
                a.0.abs_diff(b.0) <= 1 && a.1.abs_diff(b.1) <= 1,
                "{a:?} -> {b:?}"
            );
            prev = c;
        }
    }

    #[test]
    fn window_larger_than_grid_plans_cell_by_cell() {
        let grid = Grid::new(3, 2, 30.0, 30.0);
        let prior = Prior::uniform(&grid);
        let belief = Belief::new(&grid, &prior, SensorModel::new(0.1, 0.0).unwrap(), 10);
        let mut planner = Windowing::new(&grid, 10);
        let next = planner.next_cell(&SearchState {
            claimed: &[],
            grid: &grid,
            belief: &belief,
            current: 0,
            kinematics: kin(),
        });
        assert!(next != 0 && next < grid.len());
    }

    #[test]
    fn single_cell_region_looks_again() {
        let grid = Grid::new(1, 1, 30.0, 30.0);
        let prior = Prior::uniform(&grid);
        let belief = Belief::new(&grid, &prior, SensorModel::new(0.1, 0.0).unwrap(), 1);
        let mut planner = Windowing::new(&grid, 1);
        assert_eq!(
            planner.next_cell(&SearchState {
                claimed: &[],
                grid: &grid,
                belief: &belief,
                current: 0,
                kinematics: kin()
            }),
            0
        );
    }
}
