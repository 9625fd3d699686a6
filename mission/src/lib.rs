//! What a mission is, apart from how it is flown: the mission file every stage reads its part
//! of ([`MissionFile`], typed and checked before anything starts), the search grid over its
//! area ([`grid`]: footprint cells, local metres and WGS84), where a pixel lies on the ground
//! ([`projection`]), the deterministic hash the
//! simulated world draws from ([`mix64`]), and the result file the planner writes when the
//! mission ends ([`result`]).
//!
//! No stage depends on another stage's crate for these: the camera, the planner, telemetry,
//! the ground station and launch all read them here.

#![warn(missing_docs)]

pub mod grid;
pub mod projection;
pub mod result;
mod schema;

pub use schema::*;

use grid::{AreaSpec, GeoOrigin, Grid, GridError};

impl MissionFile {
    /// The grid of the mission's area (paper §III-C: one cell per camera footprint).
    pub fn grid(&self) -> Result<Grid, GridError> {
        let a = &self.area;
        let origin = match (a.origin_lat_deg, a.origin_lon_deg) {
            (Some(lat_deg), Some(lon_deg)) => Some(GeoOrigin { lat_deg, lon_deg }),
            _ => None,
        };
        AreaSpec {
            width_m: a.width_m,
            height_m: a.height_m,
            altitude_m: a.altitude_m,
            fov_x_deg: a.fov_x_deg,
            fov_y_deg: a.fov_y_deg,
            overlap_x: a.overlap_x,
            overlap_y: a.overlap_y,
            origin,
        }
        .grid()
    }

    /// The fingerprint of the search this vehicle flies with its fleet (`[fleet]`), `None`
    /// alone: a hash of the search id, the area and the prior (a raster prior by its file's
    /// bytes, not its path), so vehicles that share a search id but would build different maps
    /// refuse each other's looks. Refused when a raster prior cannot be read.
    pub fn search_fingerprint(&self) -> Result<Option<u64>, MissionError> {
        let Some(fleet) = &self.fleet else {
            return Ok(None);
        };
        let a = &self.area;
        let mut text = format!(
            "{}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|",
            fleet.search,
            a.width_m,
            a.height_m,
            a.altitude_m,
            a.fov_x_deg,
            a.fov_y_deg,
            a.overlap_x,
            a.overlap_y,
            a.origin_lat_deg,
            a.origin_lon_deg
        )
        .into_bytes();
        match &self.prior {
            PriorConfig::Raster { path } => {
                text.extend(
                    std::fs::read(path).map_err(|source| MissionError::Unreadable {
                        path: path.clone(),
                        source,
                    })?,
                )
            }
            other => text.extend(format!("{other:?}").into_bytes()),
        }
        Ok(Some(text.chunks(8).fold(0x5ea7_c4f1_ee70_0001, |h, c| {
            let mut word = [0u8; 8];
            word[..c.len()].copy_from_slice(c);
            mix64(h ^ u64::from_le_bytes(word))
        })))
    }
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash. The simulated world derives its common
/// random numbers from it (the study's sensor, the camera's choice of frame), and the planner
/// its mission fingerprint, so the same seed gives the same world everywhere.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::mix64;

    #[test]
    fn mix64_matches_the_splitmix64_reference() {
        // SplitMix64's first outputs for state 0 (Vigna's reference implementation).
        assert_eq!(mix64(0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(mix64(0x9E37_79B9_7F4A_7C15), 0x6E78_9E6A_A1B9_65F4);
    }
}
