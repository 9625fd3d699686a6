//! Search planners behind one trait: each chooses the next cell to fly to and photograph.

mod gain_rate;
mod lin_goodrich;
mod naive;
mod windowing;
mod zigzag;

pub use gain_rate::GainRate;
pub use lin_goodrich::{GmmComponent, LinGoodrich, LinGoodrichParams, Modes, find_modes, fit_gmm};
pub use naive::Naive;
pub use windowing::Windowing;
pub use zigzag::Zigzag;

use crate::belief::Belief;
use crate::grid::{CellId, Grid};
use serde::{Deserialize, Serialize};

/// How the drone moves: cruise speed between waypoints and hover time per photo.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Kinematics {
    /// Cruise speed, m/s.
    pub speed_mps: f64,
    /// Hover time per photo (capture and classification), seconds.
    pub hover_s: f64,
}

impl Kinematics {
    /// Time to fly from waypoint `a` to waypoint `b` in a straight line, seconds.
    #[inline]
    pub fn travel_s(&self, grid: &Grid, a: CellId, b: CellId) -> f64 {
        grid.distance(a, b) / self.speed_mps
    }

    /// The least time a real path can spend per look: hover plus the shorter cell side at
    /// cruise speed.
    pub fn min_look_s(&self, grid: &Grid) -> f64 {
        self.hover_s + grid.min_step_m() / self.speed_mps
    }
}

/// What a planner sees when it decides: the map, the belief and where the drone is.
#[derive(Clone, Copy)]
pub struct SearchState<'a> {
    /// The cell grid.
    pub grid: &'a Grid,
    /// The current belief (already updated with every observation so far).
    pub belief: &'a Belief,
    /// The cell whose waypoint the drone is at.
    pub current: CellId,
    /// Speed and hover time.
    pub kinematics: Kinematics,
}

/// A search planner: given the state, the next cell to photograph. Called once per look; the
/// caller applies the observation to the belief before the next call.
pub trait Planner: Send {
    /// Short name used in tables and plots.
    fn name(&self) -> &str;
    /// The next cell to fly to and photograph (may be the current cell: look again).
    fn next_cell(&mut self, state: &SearchState<'_>) -> CellId;
}

/// The planners the study knows, with their parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PlannerKind {
    /// Decreasing prior probability, no update.
    Naive,
    /// Boustrophedon coverage from the start corner.
    Zigzag,
    /// The paper's windowing planner (Algorithm 1) with window W.
    Windowing {
        /// Window size W, cells.
        w: usize,
    },
    /// Plans over travel time: best gain per second over short rollouts (see [`GainRate`]).
    GainRate {
        /// Looks planned ahead per candidate.
        depth: usize,
        /// Distant candidates per decision, besides the 8 neighbours.
        far: usize,
        /// Least gap between two distant candidates, cells.
        spacing: usize,
        /// Cells above this share of the best cell's probability count as equally rich.
        band: f64,
    },
    /// Lin & Goodrich 2014: TopTwo/TopN over a GMM of the prior with LHC-GW-CONV paths,
    /// re-planned every horizon on the current belief (see [`LinGoodrich`]; defaults in
    /// [`PlannerKind::lin_goodrich`]).
    LinGoodrich(LinGoodrichParams),
}

impl PlannerKind {
    /// Name used in tables, JSON and plots.
    pub fn name(&self) -> String {
        match self {
            PlannerKind::Windowing { w } => format!("{}-w{w}", self.family()),
            _ => self.family().to_owned(),
        }
    }

    /// The planner's name without its parameters, as on the command line and in the paper's
    /// tables: naive, zigzag, windowing, lin-goodrich, gain-rate.
    pub fn family(&self) -> &'static str {
        match self {
            PlannerKind::Naive => "naive",
            PlannerKind::Zigzag => "zigzag",
            PlannerKind::Windowing { .. } => "windowing",
            PlannerKind::LinGoodrich(_) => "lin-goodrich",
            PlannerKind::GainRate { .. } => "gain-rate",
        }
    }

    /// The gain-rate planner with its default depth, number of distant candidates, their
    /// spacing and its band.
    pub fn gain_rate() -> PlannerKind {
        PlannerKind::GainRate {
            depth: gain_rate::DEFAULT_DEPTH,
            far: gain_rate::DEFAULT_FAR,
            spacing: gain_rate::DEFAULT_SPACING,
            band: gain_rate::DEFAULT_BAND,
        }
    }

    /// Whether the belief must maintain a [`crate::pyramid::Pyramid`] for this planner.
    pub fn needs_pyramid(&self) -> bool {
        matches!(self, PlannerKind::GainRate { .. })
    }

    /// Lin & Goodrich with the default parameters of [`LinGoodrichParams`]: TopTwo, at most 8
    /// components, 5×5 kernel, 4 flood levels, 5 time splits, horizon 2·max(cols, rows).
    pub fn lin_goodrich() -> PlannerKind {
        PlannerKind::LinGoodrich(LinGoodrichParams::default())
    }

    /// The W×W region size the belief must maintain sums for.
    pub fn region_w(&self) -> usize {
        match self {
            PlannerKind::Windowing { w } => *w,
            _ => 1,
        }
    }

    /// A fresh planner for one mission that starts at `start` with the prior in `belief`.
    pub fn build(&self, grid: &Grid, belief: &Belief, start: CellId) -> Box<dyn Planner> {
        match self {
            PlannerKind::Naive => Box::new(Naive::new(belief)),
            PlannerKind::Zigzag => Box::new(Zigzag::new(grid, start)),
            PlannerKind::Windowing { w } => Box::new(Windowing::new(grid, *w)),
            PlannerKind::GainRate {
                depth,
                far,
                spacing,
                band,
            } => Box::new(GainRate::new(*depth, *far, *spacing).with_band(*band)),
            PlannerKind::LinGoodrich(params) => Box::new(LinGoodrich::new(grid, belief, *params)),
        }
    }
}
