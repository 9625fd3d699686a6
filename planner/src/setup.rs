//! From a mission file ([`mission::MissionFile`]) to what the planner flies: the
//! grid, the prior, the planner, the sensor model the model card gives, the mission's limits,
//! the simulated world's target cell, the start cell and, for a fleet, the search the vehicle
//! shares. Used by the planner stage, by `launch` to refuse a
//! mission that cannot fly before anything starts, and by tests that fly the same mission in
//! one process.

use crate::belief::{SensorError, SensorModel};
use crate::energy::{FlightEnergy, PowerModel};
use crate::evidence::{CardEvidence, EvidenceError, LookPolicy};
use crate::fleet::FleetSpec;
use crate::online::MissionParams;
use crate::online::MissionSpec;
use crate::planners::{Kinematics, PlannerKind};
use crate::prior::{Gaussian2, MixtureSpec, Prior, PriorError};
use mission::grid::{CellId, Grid, GridError, start_cell};
use mission::mix64;
use mission::{CheckPolicy, MissionError, MissionFile, PlannerChoice, PriorConfig};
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
    /// The check policy cannot be set up from the card (no score histograms, no check level).
    #[error(transparent)]
    Evidence(#[from] EvidenceError),
    /// The fleet's search fingerprint cannot be made (an unreadable raster prior).
    #[error("fleet: {0}")]
    Fleet(#[from] MissionError),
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

/// The look policy the mission names: the paper's, or the posterior policy with the card's
/// score histograms and the mission's (else the card's) check level. Refused, naming the card,
/// when the posterior policy lacks either.
pub fn look_policy(mission: &MissionFile) -> Result<LookPolicy, SetupError> {
    match mission.planner.check {
        CheckPolicy::EveryPositive => Ok(LookPolicy::EveryPositive),
        CheckPolicy::Posterior => {
            let path = mission.detector.model.with_extension("json");
            let card = CardEvidence::load(&path, false)?;
            Ok(card.posterior(mission.planner.check_level, &path)?)
        }
    }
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
    /// The fleet this vehicle flies with (`[fleet]`), `None` alone: its id, the search id,
    /// the search's fingerprint and the claim time to live, for
    /// [`crate::online::OnlineMission::with_fleet`].
    pub fleet: Option<FleetSpec>,
}

/// The cell the vehicle starts over: the one holding `planner.start_x_m`, `start_y_m` when
/// given (the mission file checked that they lie in the area), else the area's bottom-left
/// cell ([`start_cell`]).
pub fn start_of(mission: &MissionFile, grid: &Grid) -> CellId {
    match (mission.planner.start_x_m, mission.planner.start_y_m) {
        (Some(x), Some(y)) => grid.cell_at(x, y),
        _ => start_cell(grid),
    }
}

/// The fleet the mission names, `None` alone.
pub fn fleet_spec(mission: &MissionFile) -> Result<Option<FleetSpec>, SetupError> {
    let (Some(fleet), Some(search_fingerprint)) = (&mission.fleet, mission.search_fingerprint()?)
    else {
        return Ok(None);
    };
    Ok(Some(FleetSpec {
        vehicle: mission.vehicle.clone(),
        search: fleet.search.clone(),
        search_fingerprint,
        claim_ttl_s: fleet.claim_ttl_s,
    }))
}

/// The digest of everything that decides the mission's course, named after the vehicle and
/// its planner: the journal's fingerprint.
fn fingerprint(
    mission: &MissionFile,
    sensor: &SensorModel,
    policy: &LookPolicy,
    fleet: Option<&FleetSpec>,
) -> String {
    let mut digest = format!(
        "{:?}|{:?}|{:?}|{:?}|{:?}|{:?}",
        mission.vehicle, mission.area, mission.prior, mission.planner, mission.world, sensor
    );
    // The paper's policy keeps the digest it always had, so its journals resume; so does a
    // vehicle that flies alone.
    if *policy != LookPolicy::EveryPositive {
        digest += &format!("|{policy:?}");
    }
    if let Some(f) = fleet {
        digest += &format!("|{f:?}");
    }
    let hash = digest
        .bytes()
        .fold(0x5EED_u64, |h, b| mix64(h ^ u64::from(b)));
    format!(
        "{}-{}-{hash:016x}",
        mission.vehicle,
        planner_kind(mission).name()
    )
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
    let policy = look_policy(mission)?;
    let fleet = fleet_spec(mission)?;
    let fingerprint = fingerprint(mission, &sensor, &policy, fleet.as_ref());
    let start = start_of(mission, &grid);
    Ok(VehicleSetup {
        spec: MissionSpec {
            grid,
            prior,
            planner,
            sensor,
            policy,
            params: params(mission),
            start,
        },
        target,
        card,
        fingerprint,
        fleet,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use testkit::TempDir;
    use testkit::mission::{Fleet, Mission, Stage, Telemetry};

    const BINARY_CARD: &str =
        r#"{"name": "b", "planner": {"e_d": 0.2, "e_f": 0.05, "threshold": 0.5}}"#;
    const HISTOGRAM_CARD: &str = r#"{"name": "h",
        "planner": {"e_d": 0.2, "e_f": 0.05, "threshold": 0.5, "check_level": 0.4},
        "score_histograms": {"bin_edges": [0.0, 0.5, 1.0],
            "positive_frames": [1, 9], "empty_frames": [9, 1]}}"#;

    /// The small test mission with the check policy `check` over a card of `card_json`.
    fn mission(dir: &TempDir, card_json: &str, check: &str, level: Option<f64>) -> MissionFile {
        mission_with(dir, card_json, |m| {
            m.planner.check = Some(check.into());
            m.planner.check_level = level;
        })
    }

    /// The small test mission over a card of `card_json`, as `edit` changes it.
    fn mission_with(
        dir: &TempDir,
        card_json: &str,
        edit: impl FnOnce(&mut Mission),
    ) -> MissionFile {
        std::fs::write(dir.join("m.json"), card_json).expect("card");
        std::fs::write(dir.join("m.onnx"), b"").expect("model file");
        for folder in ["target", "empty"] {
            std::fs::create_dir_all(dir.join(folder)).expect("frame folder");
        }
        let mut m = Mission::new("uav1");
        edit(&mut m);
        let path = dir.join("mission.toml");
        m.write(&path).expect("mission file");
        MissionFile::load(&path).expect("a valid mission")
    }

    /// `m` as one vehicle of search `search`, with the telemetry stage a fleet needs.
    fn in_fleet(m: &mut Mission, search: &str) {
        m.fleet = Some(Fleet {
            search: search.into(),
            claim_ttl_s: Some(25.0),
        });
        m.telemetry = Some(Telemetry {
            prefix: None,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            map_rate_hz: None,
            tls: None,
        });
        m.set_stage(Stage::new("telemetry", "telemetry-stage"));
    }

    #[test]
    fn a_vehicle_alone_without_a_start_keeps_the_fingerprint_its_journals_have() {
        let dir = TempDir::new("setup-fingerprint");
        let setup = vehicle_setup(&mission_with(&dir, BINARY_CARD, |_| {})).expect("flies");
        // The fingerprint of this mission before the start keys and fleets existed.
        assert_eq!(setup.fingerprint, "uav1-gain-rate-5f2103a2539020fc");
        assert_eq!(setup.spec.start, start_cell(&setup.spec.grid));
        assert_eq!(setup.fleet, None);
    }

    #[test]
    fn a_vehicle_starts_over_the_cell_of_its_start_keys() {
        let dir = TempDir::new("setup-start");
        let alone = vehicle_setup(&mission_with(&dir, BINARY_CARD, |_| {})).expect("flies");
        let m = mission_with(&dir, BINARY_CARD, |m| {
            m.planner.start = Some((250.0, 150.0))
        });
        let setup = vehicle_setup(&m).expect("flies");
        let grid = &setup.spec.grid;
        assert_eq!(setup.spec.start, grid.cell_at(250.0, 150.0));
        assert_ne!(setup.spec.start, start_cell(grid));
        assert_ne!(
            setup.fingerprint, alone.fingerprint,
            "the start decides the course"
        );
    }

    #[test]
    fn a_fleet_mission_carries_its_search_and_the_claims_time_to_live() {
        let dir = TempDir::new("setup-fleet");
        let m = mission_with(&dir, BINARY_CARD, |m| in_fleet(m, "valley"));
        let setup = vehicle_setup(&m).expect("flies");
        let fleet = setup.fleet.expect("a fleet");
        assert_eq!(
            fleet,
            FleetSpec {
                vehicle: "uav1".into(),
                search: "valley".into(),
                search_fingerprint: m.search_fingerprint().expect("readable").expect("a fleet"),
                claim_ttl_s: 25.0,
            }
        );
        let alone = vehicle_setup(&mission_with(&dir, BINARY_CARD, |_| {})).expect("flies");
        assert_ne!(setup.fingerprint, alone.fingerprint);
    }

    #[test]
    fn a_card_without_histograms_is_refused_under_the_posterior_policy() {
        let dir = TempDir::new("setup-posterior");
        let m = mission(&dir, BINARY_CARD, "posterior", Some(0.5));
        let e = vehicle_setup(&m).err().expect("refused");
        let text = e.to_string();
        assert!(
            text.contains("m.json") && text.contains("score_histograms"),
            "{text}"
        );
        // The paper's policy flies the same card.
        let m = mission(&dir, BINARY_CARD, "every-positive", None);
        let setup = vehicle_setup(&m).expect("flies");
        assert_eq!(setup.spec.policy, LookPolicy::EveryPositive);
    }

    #[test]
    fn the_posterior_policy_takes_the_cards_level_unless_the_mission_names_one() {
        let dir = TempDir::new("setup-level");
        let from_card =
            vehicle_setup(&mission(&dir, HISTOGRAM_CARD, "posterior", None)).expect("flies");
        assert!(
            matches!(from_card.spec.policy, LookPolicy::Posterior { level, .. } if level == 0.4)
        );
        let own =
            vehicle_setup(&mission(&dir, HISTOGRAM_CARD, "posterior", Some(0.7))).expect("flies");
        assert!(matches!(own.spec.policy, LookPolicy::Posterior { level, .. } if level == 0.7));
        assert_ne!(from_card.fingerprint, own.fingerprint);
        let no_level = HISTOGRAM_CARD.replace(", \"check_level\": 0.4", "");
        let e = vehicle_setup(&mission(&dir, &no_level, "posterior", None))
            .err()
            .expect("no level anywhere");
        assert!(e.to_string().contains("check_level"), "{e}");
    }
}
