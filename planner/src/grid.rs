//! Area decomposition (paper §III-C): the search area cut into camera-footprint cells whose
//! centres are the waypoints.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Index of a cell in row-major order: `row * cols + col`, row 0 at the bottom (south) edge.
pub type CellId = usize;

/// Mean Earth radius used for the local flat-earth conversion to latitude and longitude.
const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// Geographic position of the local origin (the area's bottom-left corner).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeoOrigin {
    /// Latitude in degrees.
    pub lat_deg: f64,
    /// Longitude in degrees.
    pub lon_deg: f64,
}

/// What the paper's decomposition needs: the area, the flight altitude and the camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AreaSpec {
    /// Extent of the area along x (east), metres.
    pub width_m: f64,
    /// Extent of the area along y (north), metres.
    pub height_m: f64,
    /// Flight altitude H above ground, metres.
    pub altitude_m: f64,
    /// Camera field of view across the x axis (α in the footprint equation), degrees.
    pub fov_x_deg: f64,
    /// Camera field of view across the y axis (β), degrees.
    pub fov_y_deg: f64,
    /// Overlap r_x of neighbouring footprints along x, in [0, 1).
    pub overlap_x: f64,
    /// Overlap r_y of neighbouring footprints along y, in [0, 1).
    pub overlap_y: f64,
    /// Optional geographic anchor of the bottom-left corner, for export of waypoints.
    pub origin: Option<GeoOrigin>,
}

/// Why an [`AreaSpec`] cannot be decomposed.
#[derive(Debug, Error, PartialEq)]
pub enum GridError {
    /// A parameter is outside its valid range.
    #[error("invalid area parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name as in [`AreaSpec`].
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What the valid range is.
        reason: &'static str,
    },
}

/// A rectangular grid of equal cells over the search area.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// Number of cells along x.
    pub cols: usize,
    /// Number of cells along y.
    pub rows: usize,
    /// Cell size along x (the footprint step w·(1−r_x)), metres.
    pub cell_w: f64,
    /// Cell size along y (the footprint step l·(1−r_y)), metres.
    pub cell_h: f64,
    /// Optional geographic anchor of the bottom-left corner.
    pub origin: Option<GeoOrigin>,
}

impl AreaSpec {
    /// Camera footprint `(w, l)` on the ground: `w = 2H·tan(α/2)`, `l = 2H·tan(β/2)` (paper §III-C).
    pub fn footprint_m(&self) -> (f64, f64) {
        let w = 2.0 * self.altitude_m * (self.fov_x_deg.to_radians() / 2.0).tan();
        let l = 2.0 * self.altitude_m * (self.fov_y_deg.to_radians() / 2.0).tan();
        (w, l)
    }

    /// Decomposes the area into cells of one footprint minus overlap. The last row and column
    /// are kept whole (the grid may reach slightly past the area) so that the area is covered.
    pub fn grid(&self) -> Result<Grid, GridError> {
        let positive = |name, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(GridError::InvalidParameter {
                    name,
                    value,
                    reason: "must be a positive finite number",
                })
            }
        };
        positive("width_m", self.width_m)?;
        positive("height_m", self.height_m)?;
        positive("altitude_m", self.altitude_m)?;
        for (name, fov) in [("fov_x_deg", self.fov_x_deg), ("fov_y_deg", self.fov_y_deg)] {
            if !(fov > 0.0 && fov < 180.0) {
                return Err(GridError::InvalidParameter {
                    name,
                    value: fov,
                    reason: "must lie in (0, 180) degrees",
                });
            }
        }
        for (name, r) in [("overlap_x", self.overlap_x), ("overlap_y", self.overlap_y)] {
            if !(0.0..1.0).contains(&r) {
                return Err(GridError::InvalidParameter {
                    name,
                    value: r,
                    reason: "must lie in [0, 1)",
                });
            }
        }
        let (w, l) = self.footprint_m();
        let cell_w = w * (1.0 - self.overlap_x);
        let cell_h = l * (1.0 - self.overlap_y);
        let cols = (self.width_m / cell_w).ceil().max(1.0) as usize;
        let rows = (self.height_m / cell_h).ceil().max(1.0) as usize;
        Ok(Grid {
            cols,
            rows,
            cell_w,
            cell_h,
            origin: self.origin,
        })
    }
}

impl Grid {
    /// A grid of `cols × rows` cells of the given size, without geographic anchor.
    pub fn new(cols: usize, rows: usize, cell_w: f64, cell_h: f64) -> Self {
        assert!(cols > 0 && rows > 0, "a grid needs at least one cell");
        Grid {
            cols,
            rows,
            cell_w,
            cell_h,
            origin: None,
        }
    }

    /// Number of cells M.
    pub fn len(&self) -> usize {
        self.cols * self.rows
    }

    /// Always false: a grid has at least one cell.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Cell index of column `col`, row `row`.
    #[inline]
    pub fn id(&self, col: usize, row: usize) -> CellId {
        row * self.cols + col
    }

    /// Column and row of a cell.
    #[inline]
    pub fn col_row(&self, cell: CellId) -> (usize, usize) {
        (cell % self.cols, cell / self.cols)
    }

    /// Centre of a cell (its waypoint) in local metres, origin at the bottom-left corner.
    #[inline]
    pub fn centre(&self, cell: CellId) -> (f64, f64) {
        let (c, r) = self.col_row(cell);
        (
            (c as f64 + 0.5) * self.cell_w,
            (r as f64 + 0.5) * self.cell_h,
        )
    }

    /// Straight-line distance between two waypoints, metres.
    #[inline]
    pub fn distance(&self, a: CellId, b: CellId) -> f64 {
        let (ac, ar) = self.col_row(a);
        let (bc, br) = self.col_row(b);
        let dx = (ac as f64 - bc as f64) * self.cell_w;
        let dy = (ar as f64 - br as f64) * self.cell_h;
        (dx * dx + dy * dy).sqrt()
    }

    /// King moves (Chebyshev distance in cells) between two cells: the fewest steps to the
    /// 8 neighbours that lead from `a` to `b`.
    #[inline]
    pub fn king_moves(&self, a: CellId, b: CellId) -> usize {
        let (ac, ar) = self.col_row(a);
        let (bc, br) = self.col_row(b);
        ac.abs_diff(bc).max(ar.abs_diff(br))
    }

    /// King moves from `cell` to the nearest cell of the block of columns `[c0, c1)` and rows
    /// `[r0, r1)`, per axis: `(columns, rows)` to go.
    #[inline]
    pub fn gap_to_block(
        &self,
        cell: CellId,
        cols: (usize, usize),
        rows: (usize, usize),
    ) -> (usize, usize) {
        let (c, r) = self.col_row(cell);
        let gap = |v: usize, lo: usize, hi: usize| {
            if v < lo {
                lo - v
            } else {
                v.saturating_sub(hi - 1)
            }
        };
        (gap(c, cols.0, cols.1), gap(r, rows.0, rows.1))
    }

    /// The cell at signed offset `(dc, dr)` from `cell`, if it lies on the grid.
    #[inline]
    pub fn offset(&self, cell: CellId, dc: isize, dr: isize) -> Option<CellId> {
        let (c, r) = self.col_row(cell);
        let nc = c as isize + dc;
        let nr = r as isize + dr;
        (nc >= 0 && nr >= 0 && (nc as usize) < self.cols && (nr as usize) < self.rows)
            .then(|| self.id(nc as usize, nr as usize))
    }

    /// The cell that contains the local point `(x, y)`, clamped to the grid.
    pub fn cell_at(&self, x: f64, y: f64) -> CellId {
        let c = ((x / self.cell_w).floor().max(0.0) as usize).min(self.cols - 1);
        let r = ((y / self.cell_h).floor().max(0.0) as usize).min(self.rows - 1);
        self.id(c, r)
    }

    /// Latitude and longitude of a local point, by the local flat-earth (equirectangular)
    /// approximation around the origin; `None` without an origin. Accurate to centimetres
    /// over a few kilometres, which is all a search area spans.
    pub fn to_geo(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let o = self.origin?;
        let lat = o.lat_deg + (y / EARTH_RADIUS_M).to_degrees();
        let lon = o.lon_deg + (x / (EARTH_RADIUS_M * o.lat_deg.to_radians().cos())).to_degrees();
        Some((lat, lon))
    }

    /// The shorter cell side, metres: the least distance between two distinct waypoints.
    pub fn min_step_m(&self) -> f64 {
        match (self.cols > 1, self.rows > 1) {
            (true, true) => self.cell_w.min(self.cell_h),
            (true, false) => self.cell_w,
            (false, true) => self.cell_h,
            (false, false) => self.cell_w.min(self.cell_h),
        }
    }
}

/// The eight king-move offsets, in a fixed order so that ties break deterministically.
pub const NEIGHBOUR_OFFSETS: [(isize, isize); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_area() -> AreaSpec {
        AreaSpec {
            width_m: 2000.0,
            height_m: 2000.0,
            altitude_m: 25.0,
            fov_x_deg: 70.6,
            fov_y_deg: 55.9,
            overlap_x: 0.1,
            overlap_y: 0.1,
            origin: None,
        }
    }

    #[test]
    fn paper_footprint_and_cell_count_match_design_notes() {
        let a = paper_area();
        let (w, l) = a.footprint_m();
        assert!((w - 35.4).abs() < 0.1, "w = {w}");
        assert!((l - 26.5).abs() < 0.1, "l = {l}");
        let g = a.grid().unwrap();
        assert_eq!((g.cols, g.rows), (63, 84));
        assert_eq!(g.len(), 5292);
    }

    #[test]
    fn invalid_parameters_are_named() {
        let mut a = paper_area();
        a.overlap_x = 1.0;
        let err = a.grid().unwrap_err();
        assert!(err.to_string().contains("overlap_x"), "{err}");
        let mut a = paper_area();
        a.altitude_m = f64::NAN;
        assert!(a.grid().unwrap_err().to_string().contains("altitude_m"));
    }

    #[test]
    fn indices_centres_and_offsets_round_trip() {
        let g = Grid::new(4, 3, 10.0, 5.0);
        let c = g.id(3, 2);
        assert_eq!(g.col_row(c), (3, 2));
        assert_eq!(g.centre(c), (35.0, 12.5));
        assert_eq!(g.cell_at(35.0, 12.5), c);
        assert_eq!(g.offset(c, 1, 0), None);
        assert_eq!(g.offset(c, -1, -1), Some(g.id(2, 1)));
        assert!((g.distance(g.id(0, 0), g.id(3, 0)) - 30.0).abs() < 1e-12);
    }

    #[test]
    fn geographic_export_moves_north_and_east() {
        let mut g = Grid::new(2, 2, 10.0, 10.0);
        assert!(g.to_geo(0.0, 0.0).is_none());
        g.origin = Some(GeoOrigin {
            lat_deg: 42.39,
            lon_deg: -72.53,
        });
        let (lat, lon) = g.to_geo(1000.0, 1000.0).unwrap();
        assert!((lat - 42.39 - 0.008993).abs() < 1e-5, "{lat}");
        assert!(lon > -72.53 && lon < -72.51, "{lon}");
    }
}
