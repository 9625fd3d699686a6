//! The mission's result file (`<output>/result.json`), which the planner stage writes when the
//! mission ends and `launch` and the tests read: how it ended, where the target was found, the
//! course, the final map, and the detector's rates and the loop's timing measured in flight.

use crate::grid::CellId;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a result file cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ResultError {
    /// The file could not be read.
    #[error("cannot read the mission result {path}: {source}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a mission result.
    #[error("mission result {path} is malformed: {source}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: serde_json::Error,
    },
}

/// Why a mission ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MissionEnd {
    /// The target was detected (and confirmed by the ground team).
    Found,
    /// The time limit ran out first.
    TimeLimit,
    /// The energy budget ran out first.
    EnergyBudget,
    /// The ground stopped the search (abort or return home); never in the simulator.
    Aborted,
}

/// The detector's errors measured in flight against the simulated world's truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct InFlightRates {
    /// Photos of the target's cell.
    pub target_looks: u64,
    /// Of those, how many the detector missed.
    pub missed: u64,
    /// Photos of empty cells.
    pub empty_looks: u64,
    /// Of those, how many the detector reported as a target.
    pub false_alarms: u64,
    /// missed / target_looks (NaN-free: 0 when no target look).
    pub e_d: f64,
    /// false_alarms / empty_looks.
    pub e_f: f64,
}

/// Wall-clock timing of the loop per cell, measured by this planner process (a restarted
/// planner times only the looks after its restart). Not part of the mission's course.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    /// Looks timed.
    pub looks: usize,
    /// Frame published → detection → map updated → next waypoint published, median, ms.
    pub loop_median_ms: f64,
    /// The same, 99th percentile, ms.
    pub loop_p99_ms: f64,
    /// The detector's own time per frame (receive → publish: tiling, inference), median, ms.
    pub detector_median_ms: f64,
    /// The same, 99th percentile, ms (absent in results written before it was kept).
    #[serde(default)]
    pub detector_p99_ms: f64,
    /// The loop less the detector's time: IPC, journal, update and planning, median, ms.
    pub overhead_median_ms: f64,
    /// The same, 99th percentile, ms.
    pub overhead_p99_ms: f64,
}

impl LoopTiming {
    /// Summarises `(loop, detector)` durations in nanoseconds.
    pub fn from_samples(samples: &[(u64, u64)]) -> LoopTiming {
        let quantile = |mut v: Vec<u64>, q: f64| -> f64 {
            if v.is_empty() {
                return 0.0;
            }
            v.sort_unstable();
            let i = ((v.len() - 1) as f64 * q).round() as usize;
            v[i] as f64 / 1e6
        };
        let loops: Vec<u64> = samples.iter().map(|s| s.0).collect();
        let det: Vec<u64> = samples.iter().map(|s| s.1).collect();
        let over: Vec<u64> = samples.iter().map(|s| s.0.saturating_sub(s.1)).collect();
        LoopTiming {
            looks: samples.len(),
            loop_median_ms: quantile(loops.clone(), 0.5),
            loop_p99_ms: quantile(loops, 0.99),
            detector_median_ms: quantile(det.clone(), 0.5),
            detector_p99_ms: quantile(det, 0.99),
            overhead_median_ms: quantile(over.clone(), 0.5),
            overhead_p99_ms: quantile(over, 0.99),
        }
    }
}

/// Where the detector placed a person on the ground: the centre of its box projected through
/// the camera onto the ground (the detection's strongest person).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PersonPoint {
    /// East of the area's origin, metres.
    pub east_m: f64,
    /// North of the area's origin, metres.
    pub north_m: f64,
    /// WGS84 latitude, degrees, when the area has a geographic origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latitude_deg: Option<f64>,
    /// WGS84 longitude, degrees, when the area has a geographic origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub longitude_deg: Option<f64>,
    /// The detector's score for that person, in [0, 1].
    pub score: f64,
}

impl PersonPoint {
    /// The point of a box's ground projection; `None` when the ray through the box centre
    /// missed the ground (non-finite east or north). Latitude and longitude are kept only
    /// when both are finite.
    pub fn new(
        east_m: f64,
        north_m: f64,
        latitude_deg: f64,
        longitude_deg: f64,
        score: f64,
    ) -> Option<PersonPoint> {
        if !(east_m.is_finite() && north_m.is_finite()) {
            return None;
        }
        let geo = latitude_deg.is_finite() && longitude_deg.is_finite();
        Some(PersonPoint {
            east_m,
            north_m,
            latitude_deg: geo.then_some(latitude_deg),
            longitude_deg: geo.then_some(longitude_deg),
            score: if score.is_finite() { score } else { 0.0 },
        })
    }
}

/// What the planner stage writes when the mission ends (`<output>/result.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MissionResult {
    /// The vehicle.
    pub vehicle: String,
    /// The planner flown.
    pub planner: String,
    /// How it ended.
    pub end: MissionEnd,
    /// Whether the target was found.
    pub found: bool,
    /// The target's cell in the simulated world.
    pub target_cell: CellId,
    /// The cell the ground confirmed, if found: the simulated target's only when the ground
    /// confirmed the right photo.
    #[serde(default)]
    pub found_cell: Option<CellId>,
    /// Where it was found (its column and row), if found.
    pub found_col_row: Option<(usize, usize)>,
    /// Where it was found, local metres, if found.
    pub found_xy_m: Option<(f64, f64)>,
    /// Where it was found, WGS84 degrees, if found and the area has an origin.
    pub found_lat_lon: Option<(f64, f64)>,
    /// Where the detector saw the person in the confirmed look: its strongest person's ground
    /// point (absent when not found, when the detector gave no box, or in results written
    /// before it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub found_person: Option<PersonPoint>,
    /// The vehicle whose confirmed look ended the search, if found: this one, or in a fleet
    /// another vehicle of the same search (absent when not found, or in results written
    /// before fleets).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub found_by: Option<String>,
    /// Mission clock at the end, seconds.
    pub time_s: f64,
    /// Propulsion energy, joules.
    pub energy_j: f64,
    /// Photos taken (applied looks).
    pub looks: u64,
    /// False alarms rejected by the ground.
    pub false_alarms: u32,
    /// Every cell photographed, in order.
    pub visited: Vec<CellId>,
    /// The final probability map, one value per cell.
    pub final_map: Vec<f64>,
    /// The detector's errors measured in this flight.
    pub in_flight: InFlightRates,
    /// The model card's rates, which the planner assumed.
    pub card_e_d: f64,
    /// The model card's false-alarm rate.
    pub card_e_f: f64,
    /// Wall-clock timing of the loop per cell.
    pub timing: LoopTiming,
}

impl MissionResult {
    /// Reads a result file.
    pub fn load(path: &Path) -> Result<MissionResult, ResultError> {
        let text = std::fs::read_to_string(path).map_err(|source| ResultError::Unreadable {
            path: path.to_owned(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| ResultError::Malformed {
            path: path.to_owned(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn found_by(by: Option<&str>) -> MissionResult {
        MissionResult {
            vehicle: "uav1".into(),
            planner: "gain-rate".into(),
            end: MissionEnd::Found,
            found: true,
            target_cell: 4,
            found_cell: Some(4),
            found_col_row: Some((1, 1)),
            found_xy_m: Some((45.0, 30.0)),
            found_lat_lon: None,
            found_person: None,
            found_by: by.map(str::to_owned),
            time_s: 100.0,
            energy_j: 1e4,
            looks: 3,
            false_alarms: 0,
            visited: vec![0, 1, 4],
            final_map: vec![0.25; 4],
            in_flight: InFlightRates::default(),
            card_e_d: 0.1,
            card_e_f: 0.01,
            timing: LoopTiming::default(),
        }
    }

    #[test]
    fn found_by_round_trips_and_a_result_written_before_it_still_reads() {
        let other = found_by(Some("uav2"));
        let text = serde_json::to_string(&other).expect("json");
        assert!(text.contains("\"found_by\":\"uav2\""), "{text}");
        assert_eq!(
            serde_json::from_str::<MissionResult>(&text).expect("reads"),
            other
        );
        let old = serde_json::to_string(&found_by(None)).expect("json");
        assert!(!old.contains("found_by"), "{old}");
        let read: MissionResult = serde_json::from_str(&old).expect("an old file reads");
        assert_eq!(read.found_by, None);
    }
}
