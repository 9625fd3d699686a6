//! Baseline: Lin & Goodrich, "Hierarchical heuristic search using a Gaussian mixture model for
//! UAV coverage planning", IEEE Trans. Cybernetics 44(12), 2014, as we read it from its
//! author's C# code (`Lannyland/IPPA`, files named below; read, not copied) and DESIGN.md §7.
//! The 2014 paper's text is not in the repository (the seed paper only cites it), so where the
//! code and the paper might differ, we follow the code.
//!
//! # Our reading
//!
//! L&G plan one path of a fixed flight time T (in steps) over a probability map, maximising the
//! probability of detection collected along it (their "CDF"), in four steps:
//!
//! 1. **Modes** (`CountDistModes.cs`): from every cell, climb to the best strictly higher
//!    8-neighbour until none is higher; a flat top (a plateau of equal cells with no higher
//!    neighbour anywhere on it) is one mode. A uniform map has no mode.
//! 2. **Gaussian mixture** (`MapModes.cs`): fit a GMM with one component per mode (at most
//!    `Max_N` = 5 there) to the map; each mode is rated by the goodness
//!    `g_k = log10(T/(d_k+1)) · w_k / (σ_x σ_y)`, d_k the distance from the start to the mode,
//!    w_k the component's weight and σ_x σ_y the product of the square roots of the covariance's
//!    eigenvalues, and the top N modes are kept.
//! 3. **Component-level plan** (`AlgTopTwo.cs`, `AlgTopN.cs`): TopTwo flies start → nearer mode,
//!    searches it, flies towards the midpoint and on to the farther mode, trying a range of time
//!    splits between the two (`SearchResolution` = 40) and keeping the split with the best CDF;
//!    TopN chains more modes the same way. The `…H` variants sweep N and keep the best path.
//! 4. **Local path** (`AlgLHC.cs`, `AlgLHCGWCONV.cs`, `AlgGlobalWarming.cs`): LHC-GW-CONV. Greedy
//!    hill climbing: step to the neighbour (or, for a copter, the current cell) whose partial
//!    detection `p·(1−e_d)` is largest, then "vacuum" it (`p ← p·e_d`); ties are broken by the
//!    K×K box convolution of the same map around each tied neighbour. "Global warming" floods
//!    the map by a rising sea level (`GWCount` = 20 levels of max/20), runs the climber on each
//!    flooded map so that small hills sink and the climber is drawn by the bigger islands seen
//!    through the convolution, and keeps the path whose *true* (unflooded) CDF is best.
//!
//! # What this module does
//!
//! * At mission start ([`LinGoodrich::new`]), once: [`find_modes`] on the prior; [`fit_gmm`]
//!   by EM on the cell grid, each cell a point weighted by its probability, initialised from the
//!   modes' hill-climbing basins. Each cell is then assigned to the component with the highest
//!   responsibility, which splits the map into component *regions*.
//! * On every re-plan, on the current belief: each component's remaining mass `m_k` (the belief
//!   summed over its region) replaces its prior weight w_k in `g_k`, and d_k is the king-move
//!   (Chebyshev) distance from the drone to the component's *entry cell*, its currently most
//!   probable cell (cells within the tie quantum, below, of it count as tied; the nearest wins).
//!   The top N components by g_k are visited nearest-first (TopTwo's "nearer mode first",
//!   chained for N > 2).
//! * The plan for the next T steps: transit to the first entry cell, search there, transit to the
//!   next entry cell, search there, and so on. Transits are LHC steps restricted to moves that
//!   shorten the distance to the entry cell (L&G's end-point-constrained segments); searches are
//!   free LHC-CONV steps on a flooded map. Candidate plans: every first-component share
//!   `i/splits` (i = 0..=splits) of the search time (the rest split evenly over the later
//!   components; with one component there is nothing to split) × every flood level
//!   `l/gw_levels · max gain` (l = 0..gw_levels). The candidate whose true probability of
//!   detection over the plan is highest is flown. The planner's map update during planning is
//!   L&G's vacuum `p ← p·e_d`, which is our Bayesian update with e_f = 0.
//! * When the plan is used up, re-plan on the current belief (which the caller has updated
//!   with every look, false alarms included).
//! * With no mode (a uniform map) or no mass left in any component: nearest-unsearched coverage,
//!   i.e. fly (greedily on the gain, by shortest king path) to the nearest of the currently most
//!   probable cells.
//!
//! # Parameters ([`LinGoodrichParams`]) and why
//!
//! * `top_n` = 2: TopTwo, L&G's basic hierarchical algorithm. A plan is re-made every T steps on
//!   the updated belief, so it needs to look only one component beyond the current one; larger
//!   N (TopN, `TopNCount` = 3) is supported.
//! * `max_components` = 8: the cap on fitted components (L&G's `Max_N` = 5; our priors may hold
//!   a few more); extra modes (the lowest peaks) are dropped. EM costs O(M · components).
//! * `kernel` = 5: L&G's `Kernel_Size`; even sizes are reduced by one as in their code. Their
//!   extensive GW search also tries kernels of about a third and two thirds of the map width;
//!   we use one size, since every extra size is another full set of candidate plans.
//! * `gw_levels` = 4: flood levels 0, ¼, ½, ¾ of the current maximum gain (L&G: 20 levels of
//!   max/20). Level 0 is always tried, so flooding can only improve the chosen plan's CDF.
//! * `splits` = 5: first-component time shares 0, 0.2, …, 1 (L&G: 40 splits). With 4 levels
//!   this is 24 candidate plans per re-plan.
//! * `horizon` = `None`, i.e. T = 2·max(cols, rows) steps (168 on the 63×84 grid). L&G's T is the
//!   flight budget; ours runs until found, so T is a planning horizon. 2·max(cols, rows) makes
//!   every cell reachable within half a plan, so `log10(T/(d_k+1)) ≥ log10 2 > 0` for every
//!   component (none is ruled out as out of reach, and the distance discount stays monotone) and
//!   a plan has time to reach a far component and search it. The plan's own vacuum model is the
//!   update the belief applies (for e_f = 0), so a long plan loses little by not re-planning
//!   after every look, and re-planning costs O(M) plus the candidates, amortised over T steps.
//! * Tie quantum = 1/256 of the current maximum gain: L&G's maps are 8-bit rasters, so cells
//!   within one grey level are equal there and their convolution tie-breaker decides; our maps
//!   are floating point and would otherwise never tie. The same fraction, of the best p among
//!   the cells considered, decides which cells count as "most probable" for a component's entry
//!   cell and for the coverage fallback.
//! * With a user-set horizon shorter than the map, `log10(T/(d_k+1))` can be ≤ 0; it is floored
//!   at 1e-3 so that a component out of reach still ranks by mass per area instead of inverted.
//! * EM: at most 40 iterations, stopping when the weighted mean log-likelihood gains less than
//!   1e-6; 1/12 cell² (the variance of a uniform cell) is added to each covariance's diagonal,
//!   so that a one-cell peak cannot collapse a component.
//!
//! # Simplifications relative to the paper and code
//!
//! * One GMM fit per mission, on the prior; re-plans only re-weight the components by their
//!   remaining mass and move the entry cells, they do not re-fit (a re-fit is O(M·K·iterations)).
//! * The GMM is fitted to the prior minus its minimum value: L&G sample their 8-bit maps at
//!   value/30 samples per cell, which drops the low background; subtracting the floor removes the
//!   uniform part of a Gaussian–uniform mixture exactly. The fit is by our own EM, deterministic,
//!   instead of Accord.NET's randomly initialised one (`MaxAccordRun` retries).
//! * Fewer GW levels, one kernel size and fewer splits than L&G (cost), and no sweep over N and
//!   the number of components (the `…H` variants); the search segment of a component ends where
//!   its time ends instead of at the midpoint to the next component.
//! * Steps are counted, not seconds: every king move (and a look again) counts one step in T and
//!   in d_k, as L&G count grid steps (they use Manhattan distance for their 4-neighbour moves;
//!   our moves are king moves, so d_k is the Chebyshev distance). Coordinates are in cells.
//! * Remaining ties after the convolution go to the first neighbour in [`NEIGHBOUR_OFFSETS`]
//!   order (moving before looking again), not to a random one: the planner is deterministic.
//!
//! # Cost
//!
//! Per mission: one EM fit, O(M · components · iterations); per re-plan, O(M) for the masses
//! and entry cells plus (splits+1) · gw_levels candidate flights of T steps, each step scoring
//! 9 cells and convolving (K² cells) only the tied ones. The ignored test
//! `lin_goodrich_timing_on_the_paper_grid` reports the time per mission on the 63×84 grid.

use super::{Planner, SearchState};
use crate::belief::Belief;
use mission::grid::{CellId, Grid, NEIGHBOUR_OFFSETS};
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

/// EM stops after this many iterations at most.
const EM_MAX_ITERATIONS: usize = 40;
/// EM stops when the weighted mean log-likelihood improves by less than this.
const EM_TOLERANCE: f64 = 1e-6;
/// Added to each covariance diagonal: the variance of a point uniform in one cell, cells².
const CELL_VARIANCE: f64 = 1.0 / 12.0;
/// Components lighter than this after the fit are dropped.
const MIN_COMPONENT_WEIGHT: f64 = 1e-9;
/// Gains within this fraction of the plan's maximum gain count as tied (one 8-bit grey level).
const TIE_QUANTUM: f64 = 1.0 / 256.0;
/// Floor of the distance factor `log10(T/(d+1))` when a component lies beyond a short horizon.
const MIN_DISTANCE_FACTOR: f64 = 1e-3;

/// Parameters of the Lin & Goodrich planner; the module documentation explains each default.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinGoodrichParams {
    /// Components visited per plan, best goodness first, in nearest-first order (2: TopTwo).
    pub top_n: usize,
    /// Most Gaussian components fitted; modes beyond it (lowest peaks) are dropped.
    pub max_components: usize,
    /// Side K of the K×K box convolution that breaks ties (odd; an even K is reduced by one).
    pub kernel: usize,
    /// Number of "global warming" flood levels tried per plan (level 0, no flood, included).
    pub gw_levels: usize,
    /// Number of time shares tried for the first component (shares 0, 1/splits, …, 1).
    pub splits: usize,
    /// Plan horizon T in steps; `None` gives 2·max(cols, rows).
    pub horizon: Option<usize>,
}

impl Default for LinGoodrichParams {
    fn default() -> Self {
        LinGoodrichParams {
            top_n: 2,
            max_components: 8,
            kernel: 5,
            gw_levels: 4,
            splits: 5,
            horizon: None,
        }
    }
}

impl LinGoodrichParams {
    /// The horizon T used on `grid` (at least one step).
    pub fn horizon_for(&self, grid: &Grid) -> usize {
        self.horizon.unwrap_or(2 * grid.cols.max(grid.rows)).max(1)
    }
}

/// One bivariate Gaussian component, in cell coordinates (x = column, y = row).
#[derive(Clone, Debug, PartialEq)]
pub struct GmmComponent {
    /// Mixture weight (the weights of a fit sum to 1).
    pub weight: f64,
    /// Mean, cells.
    pub mean: Vector2<f64>,
    /// Covariance, cells².
    pub cov: Matrix2<f64>,
}

impl GmmComponent {
    /// `σ_x σ_y`: the product of the square roots of the covariance's eigenvalues, which is
    /// `sqrt(det Σ)` (the area factor of L&G's goodness).
    pub fn sigma_product(&self) -> f64 {
        self.cov.determinant().max(0.0).sqrt()
    }
}

/// The modes of a map found by 8-neighbour hill climbing.
#[derive(Clone, Debug, PartialEq)]
pub struct Modes {
    /// One cell per mode (for a flat top, the top cell nearest its centroid), highest peak
    /// first, ties by cell index.
    pub cells: Vec<CellId>,
    /// For each cell, the mode its climb ends at; `None` where it ends on a plateau that has a
    /// higher neighbour somewhere (not a mode), and everywhere on a uniform map.
    pub basin: Vec<Option<usize>>,
}

/// The cell coordinates of a cell's centre: x = column, y = row.
#[inline]
fn coords(grid: &Grid, cell: CellId) -> Vector2<f64> {
    let (c, r) = grid.col_row(cell);
    Vector2::new(c as f64, r as f64)
}

/// Finds the modes of `values` (one per cell of `grid`) by 8-neighbour hill climbing, as
/// `CountDistModes.cs` does: each cell climbs to its highest strictly higher neighbour (ties to
/// the first in [`NEIGHBOUR_OFFSETS`] order); a connected set of equal cells none of which has a
/// strictly higher neighbour is one mode. A map whose cells are all equal has no mode.
pub fn find_modes(grid: &Grid, values: &[f64]) -> Modes {
    let m = grid.len();
    assert_eq!(values.len(), m, "values for another grid");
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if hi <= lo {
        return Modes {
            cells: Vec::new(),
            basin: vec![None; m],
        };
    }
    let up: Vec<Option<CellId>> = (0..m)
        .map(|c| {
            let mut best: Option<CellId> = None;
            let mut best_v = values[c];
            for &(dc, dr) in &NEIGHBOUR_OFFSETS {
                if let Some(n) = grid.offset(c, dc, dr)
                    && values[n] > best_v
                {
                    best_v = values[n];
                    best = Some(n);
                }
            }
            best
        })
        .collect();
    // Equal-valued connected sets reached from cells that cannot climb; such a set is a mode
    // when none of its cells can climb.
    const UNLABELLED: usize = usize::MAX;
    let mut plateau = vec![UNLABELLED; m];
    let mut plateau_mode: Vec<Option<usize>> = Vec::new();
    let mut found: Vec<(CellId, f64)> = Vec::new();
    let mut stack = Vec::new();
    let mut members = Vec::new();
    for start in 0..m {
        if up[start].is_some() || plateau[start] != UNLABELLED {
            continue;
        }
        let id = plateau_mode.len();
        plateau[start] = id;
        stack.push(start);
        members.clear();
        let mut is_mode = true;
        while let Some(x) = stack.pop() {
            members.push(x);
            is_mode &= up[x].is_none();
            for &(dc, dr) in &NEIGHBOUR_OFFSETS {
                if let Some(n) = grid.offset(x, dc, dr)
                    && plateau[n] == UNLABELLED
                    && values[n] == values[x]
                {
                    plateau[n] = id;
                    stack.push(n);
                }
            }
        }
        if is_mode {
            let centroid = members
                .iter()
                .fold(Vector2::zeros(), |acc, &c| acc + coords(grid, c))
                / members.len() as f64;
            let rep = members
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    let da = (coords(grid, a) - centroid).norm_squared();
                    let db = (coords(grid, b) - centroid).norm_squared();
                    da.total_cmp(&db).then(a.cmp(&b))
                })
                .expect("a plateau holds at least its start cell");
            plateau_mode.push(Some(found.len()));
            found.push((rep, values[start]));
        } else {
            plateau_mode.push(None);
        }
    }
    // Sort modes by peak, highest first, and renumber.
    let mut order: Vec<usize> = (0..found.len()).collect();
    order.sort_by(|&a, &b| {
        found[b]
            .1
            .total_cmp(&found[a].1)
            .then(found[a].0.cmp(&found[b].0))
    });
    let mut rank = vec![0; found.len()];
    for (r, &k) in order.iter().enumerate() {
        rank[k] = r;
    }
    // Each cell's climb ends at a cell that cannot climb; follow the pointers with memoisation.
    let mut root = vec![UNLABELLED; m];
    let mut path = Vec::new();
    for c in 0..m {
        let mut x = c;
        while root[x] == UNLABELLED {
            match up[x] {
                Some(n) => {
                    path.push(x);
                    x = n;
                }
                None => root[x] = x,
            }
        }
        let r = root[x];
        for p in path.drain(..) {
            root[p] = r;
        }
    }
    let basin = (0..m)
        .map(|c| plateau_mode[plateau[root[c]]].map(|k| rank[k]))
        .collect();
    Modes {
        cells: order.iter().map(|&k| found[k].0).collect(),
        basin,
    }
}

/// `ln(w · N(x; μ, Σ))` of a component, prepared for evaluation at many points.
struct LogDensity {
    mean: (f64, f64),
    /// Entries a, b, c of the inverse covariance [[a, b], [b, c]].
    inv: (f64, f64, f64),
    log_coef: f64,
}

impl LogDensity {
    fn new(g: &GmmComponent) -> LogDensity {
        let det = g.cov.determinant();
        assert!(
            det > 0.0,
            "a regularised covariance is positive definite: {:?}",
            g.cov
        );
        let (a, b, c) = (
            g.cov[(1, 1)] / det,
            -g.cov[(0, 1)] / det,
            g.cov[(0, 0)] / det,
        );
        let log_coef = g.weight.ln() - (2.0 * std::f64::consts::PI).ln() - 0.5 * det.ln();
        LogDensity {
            mean: (g.mean.x, g.mean.y),
            inv: (a, b, c),
            log_coef,
        }
    }

    #[inline]
    fn at(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - self.mean.0, y - self.mean.1);
        let (a, b, c) = self.inv;
        self.log_coef - 0.5 * (a * dx * dx + 2.0 * b * dx * dy + c * dy * dy)
    }
}

/// Fits a Gaussian mixture to `values` (non-negative cell weights) by EM on the cell grid, with
/// one component per mode of `modes` (the first `max_components`), each initialised from the
/// weighted mean and covariance of its hill-climbing basin. Returns the components (weights
/// summing to 1), or none when `values` hold no mass or `modes` no mode.
pub fn fit_gmm(
    grid: &Grid,
    values: &[f64],
    modes: &Modes,
    max_components: usize,
) -> Vec<GmmComponent> {
    assert_eq!(values.len(), grid.len(), "values for another grid");
    let k = modes.cells.len().min(max_components.max(1));
    let total: f64 = values.iter().sum();
    if k == 0 || !(total > 0.0 && total.is_finite()) {
        return Vec::new();
    }
    let reg = Matrix2::identity() * CELL_VARIANCE;
    // Initialisation from the basins.
    let mut s0 = vec![0.0; k];
    let mut s1 = vec![Vector2::zeros(); k];
    let mut s2 = vec![Matrix2::zeros(); k];
    for (c, b) in modes.basin.iter().enumerate() {
        if let Some(j) = *b
            && j < k
            && values[c] > 0.0
        {
            let x = coords(grid, c);
            let w = values[c] / total;
            s0[j] += w;
            s1[j] += w * x;
            s2[j] += w * x * x.transpose();
        }
    }
    let mut comps: Vec<GmmComponent> = (0..k)
        .map(|j| {
            if s0[j] > 0.0 {
                let mean = s1[j] / s0[j];
                GmmComponent {
                    weight: s0[j],
                    mean,
                    cov: s2[j] / s0[j] - mean * mean.transpose() + reg,
                }
            } else {
                let mean = coords(grid, modes.cells[j]);
                GmmComponent {
                    weight: 1e-6,
                    mean,
                    cov: Matrix2::identity(),
                }
            }
        })
        .collect();
    let wsum: f64 = comps.iter().map(|g| g.weight).sum();
    comps.iter_mut().for_each(|g| g.weight /= wsum);

    let mut prev_ll = f64::NEG_INFINITY;
    let mut log_p = vec![0.0; k];
    // Sufficient statistics: mass, Σx, Σy, Σx², Σxy, Σy² per component.
    let mut stats = vec![[0.0f64; 6]; k];
    for _ in 0..EM_MAX_ITERATIONS {
        let prepared: Vec<LogDensity> = comps.iter().map(LogDensity::new).collect();
        stats.iter_mut().for_each(|st| *st = [0.0; 6]);
        let mut ll = 0.0;
        for (c, &v) in values.iter().enumerate() {
            if v <= 0.0 {
                continue;
            }
            let (col, row) = grid.col_row(c);
            let (x, y) = (col as f64, row as f64);
            let mut best = f64::NEG_INFINITY;
            for (lp, d) in log_p.iter_mut().zip(&prepared) {
                *lp = d.at(x, y);
                best = best.max(*lp);
            }
            let mut sum = 0.0;
            for lp in log_p.iter_mut() {
                *lp = (*lp - best).exp();
                sum += *lp;
            }
            let w = v / total;
            ll += w * (best + sum.ln());
            let scale = w / sum;
            for (st, r) in stats.iter_mut().zip(&log_p) {
                let wr = scale * r;
                st[0] += wr;
                st[1] += wr * x;
                st[2] += wr * y;
                st[3] += wr * x * x;
                st[4] += wr * x * y;
                st[5] += wr * y * y;
            }
        }
        for (g, st) in comps.iter_mut().zip(&stats) {
            g.weight = st[0];
            if st[0] > 1e-300 {
                let (mx, my) = (st[1] / st[0], st[2] / st[0]);
                g.mean = Vector2::new(mx, my);
                let sxy = st[4] / st[0] - mx * my;
                g.cov =
                    Matrix2::new(st[3] / st[0] - mx * mx, sxy, sxy, st[5] / st[0] - my * my) + reg;
            }
        }
        let converged = ll - prev_ll < EM_TOLERANCE;
        prev_ll = ll;
        if converged {
            break;
        }
    }
    comps.retain(|g| g.weight > MIN_COMPONENT_WEIGHT);
    let wsum: f64 = comps.iter().map(|g| g.weight).sum();
    comps.iter_mut().for_each(|g| g.weight /= wsum);
    comps
}

/// Each cell's component of highest responsibility (ties to the lower index), as cell lists.
fn regions_of(grid: &Grid, comps: &[GmmComponent]) -> Vec<Vec<CellId>> {
    let prepared: Vec<LogDensity> = comps.iter().map(LogDensity::new).collect();
    let mut regions = vec![Vec::new(); comps.len()];
    if comps.is_empty() {
        return regions;
    }
    for c in 0..grid.len() {
        let (col, row) = grid.col_row(c);
        let (x, y) = (col as f64, row as f64);
        let (best, _) =
            prepared
                .iter()
                .enumerate()
                .fold((0, f64::NEG_INFINITY), |(bj, bl), (j, d)| {
                    let l = d.at(x, y);
                    if l > bl { (j, l) } else { (bj, bl) }
                });
        regions[best].push(c);
    }
    regions
}

/// One simulated LHC-GW-CONV flight over the plan horizon, on a scratch copy of the belief in
/// which a visit multiplies a cell by e_d (L&G's vacuum).
struct Sim<'a> {
    grid: &'a Grid,
    belief: &'a Belief,
    /// 1 − e_d: the share of a cell's probability a look detects.
    detect: f64,
    /// e_d^v for v = 0..: the remaining share after v looks.
    miss_pow: &'a [f64],
    visits: &'a mut [u32],
    touched: &'a mut Vec<CellId>,
    /// Gains within this of the best count as tied.
    quantum: f64,
    /// Half the kernel side.
    half: isize,
    start: CellId,
    current: CellId,
    path: Vec<CellId>,
    /// Probability of detection collected so far (true, unflooded map).
    cdf: f64,
}

impl Sim<'_> {
    /// Partial detection `p·e_d^v·(1−e_d)` of a cell with its simulated looks.
    #[inline]
    fn gain(&self, cell: CellId) -> f64 {
        let v = (self.visits[cell] as usize).min(self.miss_pow.len() - 1);
        self.belief.p(cell) * self.miss_pow[v] * self.detect
    }

    /// The gain on the map flooded to `level`.
    #[inline]
    fn flooded(&self, cell: CellId, level: f64) -> f64 {
        (self.gain(cell) - level).max(0.0)
    }

    /// K×K box sum of the flooded gains around `cell`, clipped to the grid.
    fn convolve(&self, cell: CellId, level: f64) -> f64 {
        let mut total = 0.0;
        for dr in -self.half..=self.half {
            for dc in -self.half..=self.half {
                if let Some(n) = self.grid.offset(cell, dc, dr) {
                    total += self.flooded(n, level);
                }
            }
        }
        total
    }

    fn visit(&mut self, cell: CellId) {
        self.cdf += self.gain(cell);
        if self.visits[cell] == 0 {
            self.touched.push(cell);
        }
        self.visits[cell] += 1;
        self.path.push(cell);
        self.current = cell;
    }

    /// One LHC-CONV step: towards `goal` (only moves that shorten the king distance to it, on the
    /// unflooded map) or free (the 8 neighbours and the current cell, on the map flooded to
    /// `level`).
    fn step(&mut self, goal: Option<CellId>, level: f64) {
        let cur = self.current;
        let mut cands = [(0usize, 0.0f64); 9];
        let mut n = 0;
        let dist_now = goal.map(|g| self.grid.king_moves(cur, g));
        for &(dc, dr) in &NEIGHBOUR_OFFSETS {
            let Some(a) = self.grid.offset(cur, dc, dr) else {
                continue;
            };
            if let (Some(g), Some(d)) = (goal, dist_now)
                && self.grid.king_moves(a, g) >= d
            {
                continue;
            }
            cands[n] = (a, self.flooded(a, level));
            n += 1;
        }
        if goal.is_none() {
            cands[n] = (cur, self.flooded(cur, level));
            n += 1;
        }
        if n == 0 {
            self.visit(cur);
            return;
        }
        let cands = &cands[..n];
        let best = cands
            .iter()
            .map(|&(_, s)| s)
            .fold(f64::NEG_INFINITY, f64::max);
        let mut choice = None;
        let mut tied = 0;
        for &(a, s) in cands {
            if s >= best - self.quantum {
                tied += 1;
                choice.get_or_insert(a);
            }
        }
        let mut choice = choice.expect("the best candidate is within the quantum of itself");
        if tied > 1 {
            let mut best_conv = f64::NEG_INFINITY;
            for &(a, s) in cands {
                if s >= best - self.quantum {
                    let conv = self.convolve(a, level);
                    if conv > best_conv {
                        best_conv = conv;
                        choice = a;
                    }
                }
            }
        }
        self.visit(choice);
    }

    /// Clears the simulated looks and starts again from the drone's cell.
    fn restart(&mut self) {
        for &c in self.touched.iter() {
            self.visits[c] = 0;
        }
        self.touched.clear();
        self.path.clear();
        self.cdf = 0.0;
        self.current = self.start;
    }

    /// The candidate plan: visit `entries` in order, the first taking `share` of the search time.
    fn fly(&mut self, entries: &[CellId], horizon: usize, share: f64, level: f64) {
        self.restart();
        let mut transit = 0;
        let mut at = self.start;
        for &e in entries {
            transit += self.grid.king_moves(at, e);
            at = e;
        }
        let budget = horizon.saturating_sub(transit);
        let first = ((share * budget as f64).round() as usize).min(budget);
        let later = if entries.len() > 1 {
            (budget - first) / (entries.len() - 1)
        } else {
            0
        };
        for (j, &entry) in entries.iter().enumerate() {
            while self.current != entry && self.path.len() < horizon {
                self.step(Some(entry), 0.0);
            }
            let until = if j + 1 == entries.len() {
                horizon
            } else {
                (self.path.len() + if j == 0 { first } else { later }).min(horizon)
            };
            while self.path.len() < until {
                self.step(None, level);
            }
        }
        if self.path.is_empty() {
            self.step(None, level);
        }
    }
}

/// The Lin & Goodrich 2014 planner (TopTwo/TopN over a GMM of the prior, LHC-GW-CONV paths),
/// re-planned on the current belief every horizon; see the module documentation.
pub struct LinGoodrich {
    params: LinGoodrichParams,
    horizon: usize,
    components: Vec<GmmComponent>,
    regions: Vec<Vec<CellId>>,
    plan: Vec<CellId>,
    next: usize,
    visits: Vec<u32>,
    touched: Vec<CellId>,
}

impl LinGoodrich {
    /// Fits the mixture to the prior held in `belief` (at mission start) on `grid`.
    pub fn new(grid: &Grid, belief: &Belief, params: LinGoodrichParams) -> LinGoodrich {
        let probs = belief.probabilities();
        let floor = probs.iter().copied().fold(f64::INFINITY, f64::min);
        let values: Vec<f64> = probs.iter().map(|p| (p - floor).max(0.0)).collect();
        let modes = find_modes(grid, &values);
        let components = fit_gmm(grid, &values, &modes, params.max_components);
        let regions = regions_of(grid, &components);
        LinGoodrich {
            params,
            horizon: params.horizon_for(grid),
            components,
            regions,
            plan: Vec::new(),
            next: 0,
            visits: vec![0; grid.len()],
            touched: Vec::new(),
        }
    }

    /// The fitted components (empty on a map without modes).
    pub fn components(&self) -> &[GmmComponent] {
        &self.components
    }

    /// The plan horizon T, steps.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Plans the next (up to) T cells from the drone's cell on the current belief.
    fn replan(&mut self, state: &SearchState<'_>) {
        let grid = state.grid;
        let belief = state.belief;
        let current = state.current;
        let e_d = belief.sensor().e_d;
        let miss_pow: Vec<f64> = std::iter::successors(Some(1.0), |p| Some(p * e_d))
            .take(self.horizon + 2)
            .collect();
        let detect = 1.0 - e_d;
        let max_p = (0..grid.len()).map(|c| belief.p(c)).fold(0.0, f64::max);
        let quantum = max_p * detect * TIE_QUANTUM;

        // Component level: remaining mass, entry cell and goodness of each component.
        let t = self.horizon as f64;
        let mut scored: Vec<(f64, usize, CellId)> = Vec::new();
        for (k, cells) in self.regions.iter().enumerate() {
            let mass: f64 = cells.iter().map(|&c| belief.p(c)).sum();
            if mass <= 0.0 {
                continue;
            }
            let entry = nearest_best(grid, belief, cells.iter().copied(), current);
            let Some(entry) = entry else { continue };
            let d = grid.king_moves(current, entry) as f64;
            let distance_factor = (t / (d + 1.0)).log10().max(MIN_DISTANCE_FACTOR);
            let sigma = self.components[k].sigma_product().max(CELL_VARIANCE);
            scored.push((distance_factor * mass / sigma, k, entry));
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        scored.truncate(self.params.top_n.max(1));
        // Nearest-first order of the chosen components' entry cells.
        let mut entries = Vec::with_capacity(scored.len());
        let mut at = current;
        while !scored.is_empty() {
            let i = (0..scored.len())
                .min_by_key(|&i| (grid.king_moves(at, scored[i].2), i))
                .expect("the list is not empty");
            let (_, _, e) = scored.remove(i);
            entries.push(e);
            at = e;
        }

        let mut sim = Sim {
            grid,
            belief,
            detect,
            miss_pow: &miss_pow,
            visits: &mut self.visits,
            touched: &mut self.touched,
            quantum,
            half: (self.params.kernel.max(1).saturating_sub(1) / 2) as isize,
            start: current,
            current,
            path: Vec::with_capacity(self.horizon),
            cdf: 0.0,
        };
        if entries.is_empty() {
            // No mode or no mass in any component: nearest-unsearched coverage.
            let target = nearest_best(grid, belief, 0..grid.len(), current).unwrap_or(current);
            sim.restart();
            while sim.current != target {
                sim.step(Some(target), 0.0);
            }
            if sim.path.is_empty() {
                sim.visit(current);
            }
            self.plan = std::mem::take(&mut sim.path);
        } else {
            let shares: Vec<f64> = if entries.len() > 1 {
                let s = self.params.splits.max(1);
                (0..=s).map(|i| i as f64 / s as f64).collect()
            } else {
                vec![1.0]
            };
            let levels = self.params.gw_levels.max(1);
            let mut best: Option<(f64, Vec<CellId>)> = None;
            for l in 0..levels {
                let level = max_p * detect * l as f64 / levels as f64;
                for &share in &shares {
                    sim.fly(&entries, self.horizon, share, level);
                    if best.as_ref().is_none_or(|(cdf, _)| sim.cdf > *cdf) {
                        best = Some((sim.cdf, sim.path.clone()));
                    }
                }
            }
            self.plan = best.map(|(_, path)| path).unwrap_or_default();
        }
        sim.restart();
        self.next = 0;
    }
}

/// Among `cells`, the nearest (king moves from `from`, then lowest index) of those whose
/// probability is within the tie quantum (1/256) of the highest of them; `None` if `cells` is
/// empty.
fn nearest_best(
    grid: &Grid,
    belief: &Belief,
    cells: impl Iterator<Item = CellId> + Clone,
    from: CellId,
) -> Option<CellId> {
    let best = cells
        .clone()
        .map(|c| belief.p(c))
        .fold(f64::NEG_INFINITY, f64::max);
    cells
        .filter(|&c| belief.p(c) >= best * (1.0 - TIE_QUANTUM))
        .min_by_key(|&c| (grid.king_moves(from, c), c))
}

impl Planner for LinGoodrich {
    fn name(&self) -> &str {
        "lin-goodrich"
    }

    fn next_cell(&mut self, state: &SearchState<'_>) -> CellId {
        let flyable = |c: CellId| state.grid.king_moves(state.current, c) <= 1;
        if self.plan.get(self.next).is_none_or(|&c| !flyable(c)) {
            self.replan(state);
        }
        let cell = self.plan.get(self.next).copied().unwrap_or(state.current);
        self.next += 1;
        cell
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::belief::SensorModel;
    use crate::planners::Kinematics;
    use crate::prior::{Gaussian2, MixtureSpec, Prior};

    fn kin() -> Kinematics {
        Kinematics {
            speed_mps: 20.0,
            hover_s: 3.0,
        }
    }

    /// A Gaussian in cell coordinates on a grid of 1 m cells (cell centre = index + 0.5 m).
    fn g(col: f64, row: f64, sigma: f64, weight: f64) -> Gaussian2 {
        Gaussian2 {
            mean_x: col + 0.5,
            mean_y: row + 0.5,
            sigma_x: sigma,
            sigma_y: sigma,
            rho: 0.0,
            weight,
        }
    }

    fn mixture(grid: &Grid, components: Vec<Gaussian2>, uniform_weight: f64) -> Prior {
        Prior::mixture(
            grid,
            &MixtureSpec {
                components,
                uniform_weight,
            },
        )
        .expect("valid test mixture")
    }

    fn is_king_move(grid: &Grid, a: CellId, b: CellId) -> bool {
        grid.king_moves(a, b) <= 1
    }

    /// Flies `steps` looks with "nothing seen" after each, returning the path.
    fn fly(
        grid: &Grid,
        prior: &Prior,
        params: LinGoodrichParams,
        start: CellId,
        steps: usize,
    ) -> Vec<CellId> {
        let mut belief = Belief::new(
            grid,
            prior,
            SensorModel::new(0.1, 0.0).expect("valid sensor"),
            1,
        );
        let mut planner = LinGoodrich::new(grid, &belief, params);
        let mut current = start;
        let mut path = Vec::with_capacity(steps);
        for _ in 0..steps {
            let next = planner.next_cell(&SearchState {
                claimed: &[],
                grid,
                belief: &belief,
                current,
                kinematics: kin(),
            });
            assert!(
                is_king_move(grid, current, next),
                "step {} -> {} is not a king move",
                current,
                next
            );
            belief.observe_nothing(next);
            path.push(next);
            current = next;
        }
        path
    }

    #[test]
    fn lin_goodrich_modes_are_found_by_hill_climbing() {
        let grid = Grid::new(12, 8, 1.0, 1.0);
        let mut v = vec![1.0; grid.len()];
        v[grid.id(2, 2)] = 5.0;
        v[grid.id(9, 5)] = 7.0;
        // A flat top of two equal cells is one mode; an equal pair next to a higher cell is not.
        v[grid.id(5, 7)] = 3.0;
        v[grid.id(6, 7)] = 3.0;
        v[grid.id(0, 7)] = 2.0;
        v[grid.id(1, 7)] = 2.0;
        v[grid.id(1, 6)] = 2.5;
        let modes = find_modes(&grid, &v);
        assert_eq!(modes.cells.len(), 4, "{:?}", modes.cells);
        assert_eq!(modes.cells[0], grid.id(9, 5), "highest peak first");
        assert_eq!(modes.cells[1], grid.id(2, 2));
        assert!(modes.cells[2] == grid.id(5, 7) || modes.cells[2] == grid.id(6, 7));
        assert_eq!(modes.cells[3], grid.id(1, 6));
        assert_eq!(modes.basin[grid.id(8, 4)], Some(0));
        assert_eq!(modes.basin[grid.id(1, 1)], Some(1));
        assert_eq!(modes.basin[grid.id(0, 7)], Some(3));
        // A uniform map has no mode.
        let flat = find_modes(&grid, &vec![0.3; grid.len()]);
        assert!(flat.cells.is_empty() && flat.basin.iter().all(Option::is_none));
    }

    #[test]
    fn lin_goodrich_gmm_recovers_two_gaussians() {
        let grid = Grid::new(40, 30, 1.0, 1.0);
        let prior = mixture(
            &grid,
            vec![g(10.0, 8.0, 2.5, 0.6), g(29.0, 21.0, 3.5, 0.4)],
            0.0,
        );
        let values = prior.probabilities();
        let modes = find_modes(&grid, values);
        assert_eq!(modes.cells.len(), 2, "{:?}", modes.cells);
        let comps = fit_gmm(&grid, values, &modes, 8);
        assert_eq!(comps.len(), 2);
        let (a, b) = if comps[0].mean.x < comps[1].mean.x {
            (&comps[0], &comps[1])
        } else {
            (&comps[1], &comps[0])
        };
        assert!(
            (a.mean - Vector2::new(10.0, 8.0)).norm() < 1.0,
            "mean {:?}",
            a.mean
        );
        assert!(
            (b.mean - Vector2::new(29.0, 21.0)).norm() < 1.0,
            "mean {:?}",
            b.mean
        );
        assert!(
            (a.weight - 0.6).abs() < 0.03 && (b.weight - 0.4).abs() < 0.03,
            "{} {}",
            a.weight,
            b.weight
        );
        // σ_x σ_y close to the generating σ² (plus the cell variance).
        assert!(
            (a.sigma_product() - (2.5 * 2.5 + CELL_VARIANCE)).abs() < 0.5,
            "{}",
            a.sigma_product()
        );
        assert!(
            (b.sigma_product() - (3.5 * 3.5 + CELL_VARIANCE)).abs() < 0.8,
            "{}",
            b.sigma_product()
        );
        // EM itself, not only the basin initialisation: start from single cells two cells off
        // the true means with the cell variance only; EM must still move onto the Gaussians.
        let mut basin = vec![None; grid.len()];
        let (c0, c1) = (grid.id(12, 6), grid.id(27, 23));
        basin[c0] = Some(0);
        basin[c1] = Some(1);
        let poor = Modes {
            cells: vec![c0, c1],
            basin,
        };
        let comps = fit_gmm(&grid, values, &poor, 8);
        assert_eq!(comps.len(), 2);
        assert!(
            (comps[0].mean - Vector2::new(10.0, 8.0)).norm() < 1.0,
            "mean {:?}",
            comps[0].mean
        );
        assert!(
            (comps[1].mean - Vector2::new(29.0, 21.0)).norm() < 1.0,
            "mean {:?}",
            comps[1].mean
        );
        assert!((comps[0].weight - 0.6).abs() < 0.03, "{}", comps[0].weight);
    }

    #[test]
    fn lin_goodrich_caps_components_and_fits_a_mode_at_the_edge() {
        let grid = Grid::new(30, 30, 1.0, 1.0);
        let peaks: Vec<Gaussian2> = (0..12)
            .map(|i| {
                g(
                    (i % 4) as f64 * 8.0 + 3.0,
                    (i / 4) as f64 * 10.0 + 4.0,
                    1.0,
                    1.0 + i as f64 * 0.1,
                )
            })
            .collect();
        let prior = mixture(&grid, peaks, 0.0);
        let modes = find_modes(&grid, prior.probabilities());
        assert_eq!(modes.cells.len(), 12);
        let comps = fit_gmm(&grid, prior.probabilities(), &modes, 8);
        assert_eq!(comps.len(), 8);
        assert!((comps.iter().map(|c| c.weight).sum::<f64>() - 1.0).abs() < 1e-9);

        let edge = mixture(&grid, vec![g(0.0, 29.0, 2.0, 1.0)], 0.0);
        let modes = find_modes(&grid, edge.probabilities());
        assert_eq!(modes.cells, vec![grid.id(0, 29)]);
        let comps = fit_gmm(&grid, edge.probabilities(), &modes, 8);
        assert_eq!(comps.len(), 1);
        // The map holds only the quarter of the Gaussian inside it: the mean is pulled inwards
        // but stays within two cells of the corner.
        assert!(
            (comps[0].mean - Vector2::new(0.0, 29.0)).norm() < 2.5,
            "{:?}",
            comps[0].mean
        );
        let path = fly(
            &grid,
            &edge,
            LinGoodrichParams::default(),
            grid.id(29, 0),
            40,
        );
        assert!(path.contains(&grid.id(0, 29)), "the corner peak is visited");
    }

    #[test]
    fn lin_goodrich_visits_both_peaks_with_king_moves() {
        let grid = Grid::new(30, 30, 1.0, 1.0);
        let prior = mixture(
            &grid,
            vec![g(6.0, 6.0, 1.5, 1.0), g(23.0, 22.0, 1.5, 1.0)],
            0.0,
        );
        let path = fly(
            &grid,
            &prior,
            LinGoodrichParams::default(),
            grid.id(0, 0),
            100,
        );
        let first = path.iter().position(|&c| c == grid.id(6, 6));
        let second = path.iter().position(|&c| c == grid.id(23, 22));
        assert!(
            first.is_some() && second.is_some(),
            "peaks visited at {first:?} and {second:?}"
        );
        // The nearer peak is reached on the straight line, and the second well within the
        // remaining steps (17 king moves apart).
        assert!(first.is_some_and(|i| i < 10), "{first:?}");
        assert!(second.is_some_and(|i| i < 80), "{second:?}");
        // Search around both peaks: most looks land within 4 cells of one of them.
        let near = path
            .iter()
            .filter(|&&c| {
                grid.king_moves(c, grid.id(6, 6)) <= 4 || grid.king_moves(c, grid.id(23, 22)) <= 4
            })
            .count();
        assert!(near >= 70, "{near} of 100 looks near the peaks");
        // ... and they cover the peaks rather than circling: of the 2 × 25 cells within two
        // cells of a peak, the climber photographs most (47 at the time of writing).
        let mut covered: Vec<CellId> = path
            .iter()
            .copied()
            .filter(|&c| {
                grid.king_moves(c, grid.id(6, 6)) <= 2 || grid.king_moves(c, grid.id(23, 22)) <= 2
            })
            .collect();
        covered.sort_unstable();
        covered.dedup();
        assert!(
            covered.len() >= 40,
            "{} of 50 cells around the peaks photographed",
            covered.len()
        );
    }

    #[test]
    fn lin_goodrich_uniform_map_falls_back_to_coverage() {
        let grid = Grid::new(7, 5, 1.0, 1.0);
        let prior = Prior::uniform(&grid);
        let belief = Belief::new(
            &grid,
            &prior,
            SensorModel::new(0.1, 0.0).expect("valid sensor"),
            1,
        );
        assert!(
            LinGoodrich::new(&grid, &belief, LinGoodrichParams::default())
                .components()
                .is_empty()
        );
        let path = fly(
            &grid,
            &prior,
            LinGoodrichParams::default(),
            grid.id(3, 2),
            2 * grid.len(),
        );
        let mut seen = vec![false; grid.len()];
        path.iter()
            .take(grid.len() + 10)
            .for_each(|&c| seen[c] = true);
        assert!(
            seen.iter().all(|&s| s),
            "every cell seen within M + 10 looks"
        );
        // A single cell: look again.
        let one = Grid::new(1, 1, 1.0, 1.0);
        assert!(
            fly(
                &one,
                &Prior::uniform(&one),
                LinGoodrichParams::default(),
                0,
                3
            )
            .iter()
            .all(|&c| c == 0)
        );
    }
}
