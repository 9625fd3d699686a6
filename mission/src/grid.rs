//! Area decomposition (paper §III-C): the search area cut into camera-footprint cells whose
//! centres are the waypoints.

use geographiclib_rs::{DirectGeodesic, Geodesic, InverseGeodesic};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Index of a cell in row-major order: `row * cols + col`, row 0 at the bottom (south) edge.
pub type CellId = usize;

/// Geographic position (WGS84) of the local origin (the area's bottom-left corner).
///
/// Local metres are the **azimuthal equidistant projection** centred at the origin on the
/// WGS84 ellipsoid, the one GeographicLib's `AzimuthalEquidistant` class defines: the point
/// `(x, y)` (x east, y north) lies on the geodesic that leaves the origin at azimuth
/// `atan2(x, y)`, at geodesic distance `sqrt(x² + y²)`. The conversion is the geodesic direct
/// and inverse problem from the origin (`geographiclib-rs`, a port of GeographicLib), exact to
/// nanometres. We take it rather than an ENU tangent plane because it needs no height (ENU is a
/// 3-D frame that leaves the ellipsoid as the plane goes on), it is exact for what the drone
/// does most (distance and bearing from the start), and the crate provides just these two
/// calls. Its scale differs from 1 only across the radial direction, by about
/// `s²/(6R²)`: 4 × 10⁻⁷ at 10 km, so a 2 km cell grid laid out in it is true to 1 mm.
/// Checked against GeographicLib's own `GeodesicProj -z` to 1 cm over 10 km at latitudes up
/// to ±80° (tests below).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeoOrigin {
    /// Latitude in degrees (WGS84).
    pub lat_deg: f64,
    /// Longitude in degrees (WGS84).
    pub lon_deg: f64,
}

impl GeoOrigin {
    /// An origin at `lat_deg` in [−90, 90] and `lon_deg` in [−180, 180].
    pub fn new(lat_deg: f64, lon_deg: f64) -> Result<GeoOrigin, GridError> {
        let origin = GeoOrigin { lat_deg, lon_deg };
        origin.check()?;
        Ok(origin)
    }

    fn check(&self) -> Result<(), GridError> {
        if !(self.lat_deg.is_finite() && self.lat_deg.abs() <= 90.0) {
            return Err(GridError::InvalidParameter {
                name: "origin.lat_deg",
                value: self.lat_deg,
                reason: "must lie in [-90, 90] degrees",
            });
        }
        if !(self.lon_deg.is_finite() && self.lon_deg.abs() <= 180.0) {
            return Err(GridError::InvalidParameter {
                name: "origin.lon_deg",
                value: self.lon_deg,
                reason: "must lie in [-180, 180] degrees",
            });
        }
        Ok(())
    }

    /// WGS84 latitude and longitude, degrees, of the local point `(x, y)` metres east and
    /// north of the origin (geodesic direct problem from the origin).
    pub fn to_geo(&self, x: f64, y: f64) -> (f64, f64) {
        let azimuth = x.atan2(y).to_degrees();
        let distance = x.hypot(y);
        Geodesic::wgs84().direct(self.lat_deg, self.lon_deg, azimuth, distance)
    }

    /// Local metres `(x, y)` east and north of the origin of the WGS84 point at `lat_deg`,
    /// `lon_deg` (geodesic inverse problem from the origin).
    pub fn from_geo(&self, lat_deg: f64, lon_deg: f64) -> (f64, f64) {
        let (distance, azimuth, _, _): (f64, f64, f64, f64) =
            Geodesic::wgs84().inverse(self.lat_deg, self.lon_deg, lat_deg, lon_deg);
        let a = azimuth.to_radians();
        (distance * a.sin(), distance * a.cos())
    }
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
    /// The area cuts into more cells than [`MAX_CELLS`].
    #[error(
        "the area cuts into {cols:.0} × {rows:.0} = {cells:.3e} cells, more than the limit of {MAX_CELLS}; the planner alone would need about {bytes_gib:.1} GiB ({PLANNER_BYTES_PER_CELL} bytes per cell): search a smaller area, fly higher or split the search"
    )]
    TooLarge {
        /// Columns the area would have.
        cols: f64,
        /// Rows.
        rows: f64,
        /// Cells.
        cells: f64,
        /// The planner's memory for them, GiB.
        bytes_gib: f64,
    },
}

/// Most cells a grid may have: 4 Mi, which the planner holds in about 300 MB (see
/// [`PLANNER_BYTES_PER_CELL`]). A grid is refused beyond it before anything is allocated.
pub const MAX_CELLS: usize = 1 << 22;

/// The planner's memory per cell (prior, belief and the gain-rate planner's state), bytes:
/// measured as the maximum resident size of `planner`'s `first_waypoints` example on grids
/// of 80 k and 1.28 M cells (9.7 MB and 93.3 MB).
pub const PLANNER_BYTES_PER_CELL: u64 = 72;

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
        if let Some(origin) = &self.origin {
            origin.check()?;
        }
        let (w, l) = self.footprint_m();
        let cell_w = w * (1.0 - self.overlap_x);
        let cell_h = l * (1.0 - self.overlap_y);
        // Counted in floating point first: a huge area must be refused, not cast and allocated.
        let cols = (self.width_m / cell_w).ceil().max(1.0);
        let rows = (self.height_m / cell_h).ceil().max(1.0);
        let cells = cols * rows;
        if cells > MAX_CELLS as f64 {
            return Err(GridError::TooLarge {
                cols,
                rows,
                cells,
                bytes_gib: cells * PLANNER_BYTES_PER_CELL as f64 / f64::from(1u32 << 30),
            });
        }
        let (cols, rows) = (cols as usize, rows as usize);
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

    /// WGS84 latitude and longitude, degrees, of a local point (see [`GeoOrigin`] for the
    /// projection); `None` without an origin.
    pub fn to_geo(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        Some(self.origin?.to_geo(x, y))
    }

    /// Local metres of a WGS84 point (the inverse of [`Grid::to_geo`]); `None` without an
    /// origin.
    pub fn from_geo(&self, lat_deg: f64, lon_deg: f64) -> Option<(f64, f64)> {
        Some(self.origin?.from_geo(lat_deg, lon_deg))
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

/// The start cell: the bottom-left corner of the area (paper §V).
pub fn start_cell(grid: &Grid) -> CellId {
    grid.id(0, 0)
}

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
    fn a_grid_beyond_the_cell_limit_is_refused_with_its_memory_before_allocating() {
        // 1e6 km square: 1.7e15 cells, which once asked for a 10^16-byte allocation.
        let mut a = paper_area();
        a.width_m = 1e9;
        a.height_m = 1e9;
        let e = a.grid().unwrap_err();
        assert!(matches!(e, GridError::TooLarge { .. }), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("more than the limit of 4194304") && text.contains("GiB"),
            "{text}"
        );
        // 1,000 km: about 1.3e9 cells and 88 GiB.
        a.width_m = 1e6;
        a.height_m = 1e6;
        let GridError::TooLarge {
            cells, bytes_gib, ..
        } = a.grid().unwrap_err()
        else {
            panic!("refused as too large");
        };
        assert!((1.3e9..1.35e9).contains(&cells), "{cells}");
        assert!((85.0..90.0).contains(&bytes_gib), "{bytes_gib}");
        // Just inside the limit: 2048 × 2048 cells.
        let (w, l) = paper_area().footprint_m();
        a.width_m = 2047.5 * w * 0.9;
        a.height_m = 2047.5 * l * 0.9;
        assert_eq!(a.grid().expect("at the limit").len(), MAX_CELLS);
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

    /// Reference points from GeographicLib 2.1.2 (C++), `GeodesicProj -z LAT0 LON0 -r -p 12`, rounded to 1e-10 degrees
    /// (azimuthal equidistant on WGS84): origin latitude and longitude, local x and y in
    /// metres, the point's latitude and longitude in degrees.
    const GEODESIC_PROJ: [(f64, f64, f64, f64, f64, f64); 30] = [
        (0.0, 0.0, 2000.0, 2000.0, 0.0180873892, 0.0179663063),
        (0.0, 0.0, 10000.0, 0.0, 0.0, 0.0898315284),
        (0.0, 0.0, 0.0, 10000.0, 0.090436947, 0.0),
        (0.0, 0.0, -7071.0678, 7071.0678, 0.0639485654, -0.063520509),
        (0.0, 0.0, 6000.0, -8000.0, -0.072349547, 0.0538989455),
        (42.39, -72.53, 2000.0, 2000.0, 42.4080022994, -72.5057043919),
        (42.39, -72.53, 10000.0, 0.0, 42.3899356789, -72.4085567606),
        (42.39, -72.53, 0.0, 10000.0, 42.4800237988, -72.53),
        (
            42.39,
            -72.53,
            -7071.0678,
            7071.0678,
            42.4536243796,
            -72.6159602594,
        ),
        (
            42.39,
            -72.53,
            6000.0,
            -8000.0,
            42.3179568206,
            -72.4572171898,
        ),
        (-33.9, 151.2, 2000.0, 2000.0, -33.8819671577, 151.2216187306),
        (-33.9, 151.2, 10000.0, 0.0, -33.8999525581, 151.3081163637),
        (-33.9, 151.2, 0.0, 10000.0, -33.809844745, 151.2),
        (
            -33.9,
            151.2,
            -7071.0678,
            7071.0678,
            -33.8362270542,
            151.1236069923,
        ),
        (
            -33.9,
            151.2,
            6000.0,
            -8000.0,
            -33.9721061485,
            151.2649245319,
        ),
        (60.0, 10.0, 2000.0, 2000.0, 60.0179464512, 10.0358617189),
        (60.0, 10.0, 10000.0, 0.0, 59.9998784346, 10.1792110262),
        (60.0, 10.0, 0.0, 10000.0, 60.0897560925, 10.0),
        (
            60.0,
            10.0,
            -7071.0678,
            7071.0678,
            60.0634063569,
            9.8730352744,
        ),
        (60.0, 10.0, 6000.0, -8000.0, 59.9281505823, 10.1072943311),
        (80.0, -45.0, 2000.0, 2000.0, 80.0178956138, -44.8966895668),
        (80.0, -45.0, 10000.0, 0.0, 79.9996031403, -44.4843764333),
        (80.0, -45.0, 0.0, 10000.0, 80.0895573921, -45.0),
        (
            80.0,
            -45.0,
            -7071.0678,
            7071.0678,
            80.0631269935,
            -45.3669051665,
        ),
        (80.0, -45.0, 6000.0, -8000.0, 79.9282118824, -44.6927986159),
        (-80.0, 170.0, 2000.0, 2000.0, -79.9820726173, 170.1029448324),
        (-80.0, 170.0, 10000.0, 0.0, -79.9996031403, 170.5156235667),
        (-80.0, 170.0, 0.0, 10000.0, -79.910442124, 170.0),
        (
            -80.0,
            170.0,
            -7071.0678,
            7071.0678,
            -79.936475885,
            169.6376648447,
        ),
        (
            -80.0,
            170.0,
            6000.0,
            -8000.0,
            -80.0715020506,
            170.3115886929,
        ),
    ];

    /// Metres between two nearby points given in degrees (a local scale is plenty at 1 cm).
    fn metres_apart(a: (f64, f64), b: (f64, f64)) -> f64 {
        let north = (a.0 - b.0) * 111_320.0;
        let east = (a.1 - b.1) * 111_320.0 * a.0.to_radians().cos();
        north.hypot(east)
    }

    #[test]
    fn geographic_conversion_matches_geographiclib_to_a_centimetre() {
        let mut g = Grid::new(2, 2, 10.0, 10.0);
        assert!(g.to_geo(0.0, 0.0).is_none() && g.from_geo(0.0, 0.0).is_none());
        for (lat0, lon0, x, y, lat, lon) in GEODESIC_PROJ {
            g.origin = Some(GeoOrigin::new(lat0, lon0).unwrap());
            let got = g.to_geo(x, y).unwrap();
            let error = metres_apart(got, (lat, lon));
            assert!(
                error < 0.01,
                "origin {lat0},{lon0} point {x},{y}: {got:?} is {error} m off"
            );
            let (bx, by) = g.from_geo(lat, lon).unwrap();
            assert!(
                (bx - x).hypot(by - y) < 0.01,
                "origin {lat0},{lon0}: back to {bx},{by} instead of {x},{y}"
            );
        }
    }

    #[test]
    fn geographic_round_trip_holds_over_ten_km_up_to_eighty_degrees() {
        for i in 0..200 {
            let f = i as f64;
            let lat0 = -80.0 + 160.0 * ((f * 0.618_034) % 1.0);
            let lon0 = -180.0 + 360.0 * ((f * 0.414_214) % 1.0);
            let origin = GeoOrigin::new(lat0, lon0).unwrap();
            let (x, y) = (
                -10_000.0 + 20_000.0 * ((f * 0.732_051) % 1.0),
                -10_000.0 + 20_000.0 * ((f * 0.236_068) % 1.0),
            );
            let (lat, lon) = origin.to_geo(x, y);
            let (bx, by) = origin.from_geo(lat, lon);
            assert!((bx - x).hypot(by - y) < 1e-6, "{lat0},{lon0}: {x},{y}");
        }
    }

    #[test]
    fn bad_origin_is_refused() {
        assert!(GeoOrigin::new(91.0, 0.0).is_err());
        assert!(GeoOrigin::new(0.0, f64::NAN).is_err());
        let mut a = paper_area();
        a.origin = Some(GeoOrigin {
            lat_deg: 120.0,
            lon_deg: 0.0,
        });
        assert!(a.grid().unwrap_err().to_string().contains("origin.lat_deg"));
    }
}
