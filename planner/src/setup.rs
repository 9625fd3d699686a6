//! From a mission file ([`mission::MissionFile`]) to what the planner flies: the
//! grid, the prior, the planner, the sensor model the model card gives, the mission's limits,
//! and the simulated world's target cell. Used by the planner stage, by `launch` to refuse a
//! mission that cannot fly before anything starts, and by tests that fly the same mission in
//! one process.

use crate::belief::{SensorError, SensorModel};
use crate::energy::{FlightEnergy, PowerModel};
use crate::online::MissionParams;
use crate::online::MissionSpec;
use crate::planners::{Kinematics, PlannerKind};
use crate::prior::{Gaussian2, MixtureSpec, Prior, PriorError};
use mission::grid::{CellId, Grid, GridError, start_cell};
use mission::mix64;
use mission::{MissionFile, PlannerChoice, PriorConfig};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Why a mission file cannot be flown.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The area does not make a grid.
    #[error("area: {0}")]
    Grid(#[from] GridError),
    /// The prior cannot be built.
    #[error("prior: {0}")]
    Prior(#[from] PriorError),
    /// The model card is unreadable or lacks the planner's rates.
    #[error("model card {path}: {reason}")]
    Card {
        /// The card file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The planner cannot fly on this grid.
    #[error("planner: {0}")]
    Planner(#[from] crate::planners::PlannerError),
    /// The card's rates are not usable.
    #[error("model card {path}: {source}")]
    Sensor {
        /// The card file.
        path: PathBuf,
        /// The range error.
        source: SensorError,
    },
}

/// The operating point a model card gives the planner (its `planner` object).
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct CardRates {
    /// Missed-detection rate at the operating threshold.
    pub e_d: f64,
    /// False-alarm rate at the operating threshold.
    pub e_f: f64,
}

#[derive(Deserialize)]
struct CardPlannerPart {
    planner: CardRates,
}

/// Reads the planner's e_d and e_f from the model card beside `model` (same name, `.json`).
pub fn card_rates(model: &Path) -> Result<CardRates, SetupError> {
    let path = model.with_extension("json");
    let bad = |reason: String| SetupError::Card {
        path: path.clone(),
        reason,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
    let part: CardPlannerPart =
        serde_json::from_str(&text).map_err(|e| bad(format!("no usable `planner` rates ({e})")))?;
    Ok(part.planner)
}

/// The mission's prior on `grid`.
pub fn prior(mission: &MissionFile, grid: &Grid) -> Result<Prior, SetupError> {
    Ok(match &mission.prior {
        PriorConfig::Uniform => Prior::uniform(grid),
        PriorConfig::GaussianMixture {
            components,
            uniform_weight,
        } => Prior::mixture(
            grid,
            &MixtureSpec {
                components: components
                    .iter()
                    .map(|c| Gaussian2 {
                        mean_x: c.x_m,
                        mean_y: c.y_m,
                        sigma_x: c.sigma_x_m,
                        sigma_y: c.sigma_y_m,
                        rho: c.rho,
                        weight: c.weight,
                    })
                    .collect(),
                uniform_weight: *uniform_weight,
            },
        )?,
        PriorConfig::Raster { path } => Prior::from_raster_file(grid, path)?,
    })
}

/// The planner the mission names (validated by the mission file).
pub fn planner_kind(mission: &MissionFile) -> PlannerKind {
    match mission.planner.kind {
        PlannerChoice::Naive => PlannerKind::Naive,
        PlannerChoice::Zigzag => PlannerKind::Zigzag,
        PlannerChoice::Windowing => PlannerKind::Windowing {
            w: mission.planner.window.unwrap_or(1),
        },
        PlannerChoice::LinGoodrich => PlannerKind::lin_goodrich(),
        PlannerChoice::GainRate => PlannerKind::gain_rate(),
    }
}

/// Kinematics, Δ_f, limits and the energy model of the mission.
pub fn params(mission: &MissionFile) -> MissionParams {
    let p = &mission.planner;
    MissionParams {
        kinematics: Kinematics {
            speed_mps: p.speed_mps,
            hover_s: p.hover_s,
        },
        false_alarm_delay_s: p.false_alarm_delay_s,
        time_limit_s: p.time_limit_s,
        energy_budget_j: p.energy_budget_j,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), p.speed_mps),
    }
}

/// Everything the planner stage flies, built from a mission file.
pub struct VehicleSetup {
    /// The online mission's set-up.
    pub spec: MissionSpec,
    /// The simulated world's target cell (the simulated ground team checks against it).
    pub target: CellId,
    /// The card's rates, which the planner's update assumes.
    pub card: CardRates,
    /// A digest of everything that decides the mission's course, naming its journal.
    pub fingerprint: String,
}

/// Builds the mission's set-up; fails with the reason when it cannot fly.
pub fn vehicle_setup(mission: &MissionFile) -> Result<VehicleSetup, SetupError> {
    let grid = mission.grid()?;
    let prior = prior(mission, &grid)?;
    let card = card_rates(&mission.detector.model)?;
    let sensor = SensorModel::new(card.e_d, card.e_f).map_err(|source| SetupError::Sensor {
        path: mission.detector.model.with_extension("json"),
        source,
    })?;
    let target = grid.cell_at(mission.world.target_x_m, mission.world.target_y_m);
    let planner = planner_kind(mission);
    planner.validate(&grid)?;
    let digest = format!(
        "{:?}|{:?}|{:?}|{:?}|{:?}|{:?}",
        mission.vehicle, mission.area, mission.prior, mission.planner, mission.world, sensor
    );
    let hash = digest
        .bytes()
        .fold(0x5EED_u64, |h, b| mix64(h ^ u64::from(b)));
    let fingerprint = format!("{}-{}-{hash:016x}", mission.vehicle, planner.name());
    let start = start_cell(&grid);
    Ok(VehicleSetup {
        spec: MissionSpec {
            grid,
            prior,
            planner,
            sensor,
            params: params(mission),
            start,
        },
        target,
        card,
        fingerprint,
    })
}
