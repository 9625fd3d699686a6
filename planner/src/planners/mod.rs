//! Search planners behind one trait: each chooses the next cell to fly to and photograph.
//!
//! **Building one.** A [`PlannerKind`] names a planner and its parameters; the one way to set
//! up a mission for it is
//!
//! ```
//! # use mission::grid::Grid;
//! # use planner::{belief::SensorModel, planners::PlannerKind, prior::Prior};
//! # let grid = Grid::new(4, 3, 30.0, 22.0);
//! # let prior = Prior::uniform(&grid);
//! let kind = PlannerKind::gain_rate();
//! let sensor = SensorModel::new(0.1, 0.01)?;
//! let belief = kind.belief(&grid, &prior, sensor)?; // region sums and pyramid as it needs
//! let planner = kind.build(&grid, &belief, grid.id(0, 0))?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`PlannerKind::belief`] gives the belief the planner needs (the W×W region sums of the
//! windowing planner, the [`crate::pyramid::Pyramid`] of the gain-rate planner), and
//! [`PlannerKind::build`] refuses, with a [`PlannerError`], a set-up that the planner cannot
//! fly: a belief of another grid or without the region sums or pyramid it needs, a start cell
//! off the grid, a window W outside 1..=M, or parameters out of range. Neither panics.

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

use crate::belief::{Belief, SensorError, SensorModel};
use crate::prior::Prior;
use mission::grid::{CellId, Grid};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a planner or its belief cannot be set up.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum PlannerError {
    /// The window W of the windowing planner is 0 or exceeds the number of cells M.
    #[error("window W = {w} must lie in 1..={cells} (the grid's M = {cells} cells)")]
    Window {
        /// The window asked for.
        w: usize,
        /// Cells of the grid.
        cells: usize,
    },
    /// A prior or belief covers another number of cells than the grid.
    #[error("the {what} has {len} cells but the grid has {cells}")]
    GridMismatch {
        /// "prior" or "belief".
        what: &'static str,
        /// Its number of cells.
        len: usize,
        /// Cells of the grid.
        cells: usize,
    },
    /// The start cell or the target cell is not on the grid.
    #[error("{what} cell {cell} is not on the grid of {cells} cells")]
    CellOffGrid {
        /// "start" or "target".
        what: &'static str,
        /// The cell given.
        cell: CellId,
        /// Cells of the grid.
        cells: usize,
    },
    /// The planner searches the belief's pyramid and the belief keeps none.
    #[error("{planner} needs a belief with a pyramid (build it with PlannerKind::belief)")]
    NeedsPyramid {
        /// The planner (or "floor").
        planner: &'static str,
    },
    /// The windowing planner needs the belief's region sums for its own W.
    #[error(
        "windowing with W = {w} needs region sums of {w}×{w} cells; the belief keeps {belief_w}×{belief_w}"
    )]
    RegionMismatch {
        /// The planner's window.
        w: usize,
        /// The belief's region size.
        belief_w: usize,
    },
    /// A planner parameter is out of range.
    #[error("invalid {planner} parameter `{name}` = {value}: {reason}")]
    Parameter {
        /// The planner.
        planner: &'static str,
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The valid range.
        reason: &'static str,
    },
    /// The sensor model is invalid.
    #[error(transparent)]
    Sensor(#[from] SensorError),
}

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
    /// Cells the other vehicles of a fleet have claimed for their next looks
    /// ([`crate::fleet::Claims::active`]: sorted, no repeats), which this vehicle should leave
    /// to them; empty for a vehicle alone. Only the gain-rate planner reads it (its fleet
    /// form); the others plan as if alone.
    pub claimed: &'a [CellId],
}

impl SearchState<'_> {
    /// Whether another vehicle has claimed `cell`.
    #[inline]
    pub fn is_claimed(&self, cell: CellId) -> bool {
        !self.claimed.is_empty() && self.claimed.binary_search(&cell).is_ok()
    }
}

/// A search planner: given the state, the next cell to photograph. Called once per look; the
/// caller applies the observation to the belief before the next call.
pub trait Planner: Send {
    /// Short name used in tables and plots.
    fn name(&self) -> &str;
    /// The next cell to fly to and photograph (may be the current cell: look again).
    fn next_cell(&mut self, state: &SearchState<'_>) -> CellId;
    /// The looks the last decision planned, starting with the cell [`Planner::next_cell`]
    /// returned: what this vehicle claims in a fleet. A planner that plans one look at a time
    /// gives none, and the caller claims the returned cell alone.
    fn plan(&self) -> &[CellId] {
        &[]
    }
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

    /// Whether the belief must maintain a [`crate::pyramid::Pyramid`] for this planner
    /// ([`PlannerKind::belief`] adds it).
    pub fn needs_pyramid(&self) -> bool {
        matches!(self, PlannerKind::GainRate { .. })
    }

    /// Lin & Goodrich with the default parameters of [`LinGoodrichParams`]: TopTwo, at most 8
    /// components, 5×5 kernel, 4 flood levels, 5 time splits, horizon 2·max(cols, rows).
    pub fn lin_goodrich() -> PlannerKind {
        PlannerKind::LinGoodrich(LinGoodrichParams::default())
    }

    /// The W×W region size the belief must maintain sums for ([`PlannerKind::belief`] uses it).
    pub fn region_w(&self) -> usize {
        match self {
            PlannerKind::Windowing { w } => *w,
            _ => 1,
        }
    }

    /// Checks the planner's parameters against `grid`: W in 1..=M for the windowing planner
    /// (W = M already makes one region of the whole grid and runs as long as the grid allows),
    /// depth ≥ 1 and band in (0, 1] for gain-rate, counts ≥ 1 for Lin & Goodrich.
    pub fn validate(&self, grid: &Grid) -> Result<(), PlannerError> {
        let at_least_one = |planner, name, value: usize| {
            if value == 0 {
                Err(PlannerError::Parameter {
                    planner,
                    name,
                    value: 0.0,
                    reason: "must be at least 1",
                })
            } else {
                Ok(())
            }
        };
        match self {
            PlannerKind::Naive | PlannerKind::Zigzag => Ok(()),
            PlannerKind::Windowing { w } => {
                if *w == 0 || *w > grid.len() {
                    return Err(PlannerError::Window {
                        w: *w,
                        cells: grid.len(),
                    });
                }
                Ok(())
            }
            PlannerKind::GainRate { depth, band, .. } => {
                at_least_one("gain-rate", "depth", *depth)?;
                if !(*band > 0.0 && *band <= 1.0) {
                    return Err(PlannerError::Parameter {
                        planner: "gain-rate",
                        name: "band",
                        value: *band,
                        reason: "must lie in (0, 1]",
                    });
                }
                Ok(())
            }
            PlannerKind::LinGoodrich(p) => {
                at_least_one("lin-goodrich", "top_n", p.top_n)?;
                at_least_one("lin-goodrich", "max_components", p.max_components)?;
                at_least_one("lin-goodrich", "kernel", p.kernel)?;
                at_least_one("lin-goodrich", "gw_levels", p.gw_levels)?;
                at_least_one("lin-goodrich", "splits", p.splits)
            }
        }
    }

    /// The belief this planner needs over `prior`: the paper's update (eq. `updateprob`) with
    /// `sensor`, the W×W region sums of the windowing planner and the pyramid of gain-rate.
    pub fn belief(
        &self,
        grid: &Grid,
        prior: &Prior,
        sensor: SensorModel,
    ) -> Result<Belief, PlannerError> {
        self.validate(grid)?;
        let sensor = SensorModel::new(sensor.e_d, sensor.e_f)?;
        let len = prior.probabilities().len();
        if len != grid.len() {
            return Err(PlannerError::GridMismatch {
                what: "prior",
                len,
                cells: grid.len(),
            });
        }
        let belief = Belief::new(grid, prior, sensor, self.region_w());
        Ok(if self.needs_pyramid() {
            belief.with_pyramid(grid)
        } else {
            belief
        })
    }

    /// A fresh planner for one mission that starts at `start` with the prior in `belief`
    /// (made by [`PlannerKind::belief`]); refuses a set-up it cannot fly (see the module
    /// documentation).
    pub fn build(
        &self,
        grid: &Grid,
        belief: &Belief,
        start: CellId,
    ) -> Result<Box<dyn Planner>, PlannerError> {
        self.validate(grid)?;
        if belief.len() != grid.len() {
            return Err(PlannerError::GridMismatch {
                what: "belief",
                len: belief.len(),
                cells: grid.len(),
            });
        }
        if start >= grid.len() {
            return Err(PlannerError::CellOffGrid {
                what: "start",
                cell: start,
                cells: grid.len(),
            });
        }
        if self.needs_pyramid() && belief.pyramid().is_none() {
            return Err(PlannerError::NeedsPyramid {
                planner: self.family(),
            });
        }
        match self {
            PlannerKind::Windowing { w } if belief.regions().w != *w => {
                return Err(PlannerError::RegionMismatch {
                    w: *w,
                    belief_w: belief.regions().w,
                });
            }
            _ => {}
        }
        Ok(match self {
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
        })
    }
}
