//! Where a vehicle's cells lie: local metres of a cell, and WGS84 latitude and longitude when
//! the area has a geographic origin (the vehicle's azimuthal equidistant projection,
//! [`mission::grid::GeoOrigin`], so the station places cells exactly where the vehicle flies
//! them).
//!
//! The web page draws the map from a [`Lattice`]: the latitude and longitude of a coarse set of
//! cell corners (at most [`LATTICE_STEPS`] steps per side), between which it interpolates
//! bilinearly. The projection is smooth, so the interpolation's error grows as the square of
//! the step: the unit test below measures it on a million-cell grid.

use groundlink::wire::GridInfo;
use mission::grid::GeoOrigin;
use serde::Serialize;

/// Most lattice steps per side; a grid with fewer cells per side gets one step per cell.
pub const LATTICE_STEPS: usize = 64;

/// The centre of `cell`, metres east and north of the area's south-west corner.
pub fn cell_centre_m(grid: &GridInfo, cell: u32) -> (f64, f64) {
    let cols = grid.cols.max(1);
    let (col, row) = (cell as usize % cols, cell as usize / cols);
    (
        (col as f64 + 0.5) * grid.cell_w_m,
        (row as f64 + 0.5) * grid.cell_h_m,
    )
}

/// The area's geographic origin, when it has a valid one.
pub fn origin(grid: &GridInfo) -> Option<GeoOrigin> {
    GeoOrigin::new(grid.origin_lat_deg?, grid.origin_lon_deg?).ok()
}

/// Latitude and longitude, degrees, of the local point `(x, y)`; `None` without an origin.
pub fn to_geo(grid: &GridInfo, x: f64, y: f64) -> Option<(f64, f64)> {
    Some(origin(grid)?.to_geo(x, y))
}

/// Latitude and longitude of `cell`'s centre; `None` without an origin.
pub fn cell_geo(grid: &GridInfo, cell: u32) -> Option<(f64, f64)> {
    let (x, y) = cell_centre_m(grid, cell);
    to_geo(grid, x, y)
}

/// Cell corners at which the page knows the exact position, and their latitude and longitude.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Lattice {
    /// Corner columns (0 ..= cols), increasing.
    pub cols: Vec<usize>,
    /// Corner rows (0 ..= rows), increasing; row 0 is the south edge.
    pub rows: Vec<usize>,
    /// Latitude of corner `(cols[i], rows[j])` at `j * cols.len() + i`.
    pub lat: Vec<f64>,
    /// Longitude, same order.
    pub lon: Vec<f64>,
}

/// Corner indices `0, step, 2·step, …, n` (always ending at `n`) with at most
/// [`LATTICE_STEPS`] steps.
fn corner_steps(n: usize) -> Vec<usize> {
    let step = n.div_ceil(LATTICE_STEPS).max(1);
    let mut out: Vec<usize> = (0..n).step_by(step).collect();
    out.push(n);
    out
}

/// The lattice of `grid`; `None` without an origin.
pub fn lattice(grid: &GridInfo) -> Option<Lattice> {
    let origin = origin(grid)?;
    let cols = corner_steps(grid.cols);
    let rows = corner_steps(grid.rows);
    let mut lat = Vec::with_capacity(cols.len() * rows.len());
    let mut lon = Vec::with_capacity(cols.len() * rows.len());
    for &r in &rows {
        for &c in &cols {
            let (la, lo) = origin.to_geo(c as f64 * grid.cell_w_m, r as f64 * grid.cell_h_m);
            lat.push(la);
            lon.push(lo);
        }
    }
    Some(Lattice {
        cols,
        rows,
        lat,
        lon,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(cols: usize, rows: usize, origin: Option<(f64, f64)>) -> GridInfo {
        GridInfo {
            cols,
            rows,
            cell_w_m: 30.0,
            cell_h_m: 20.0,
            altitude_m: 50.0,
            origin_lat_deg: origin.map(|o| o.0),
            origin_lon_deg: origin.map(|o| o.1),
        }
    }

    #[test]
    fn cells_and_corners_are_placed_by_the_vehicles_projection() {
        let g = grid(3, 2, Some((42.38, -72.53)));
        assert_eq!(cell_centre_m(&g, 4), (45.0, 30.0));
        let o = GeoOrigin::new(42.38, -72.53).expect("origin");
        assert_eq!(cell_geo(&g, 4), Some(o.to_geo(45.0, 30.0)));
        let l = lattice(&g).expect("lattice");
        assert_eq!(
            (l.cols.clone(), l.rows.clone()),
            (vec![0, 1, 2, 3], vec![0, 1, 2])
        );
        assert_eq!((l.lat[0], l.lon[0]), (42.38, -72.53));
        let ne = o.to_geo(90.0, 40.0);
        assert_eq!((l.lat[11], l.lon[11]), ne);
        assert!(l.lat[4] > l.lat[0] && l.lon[1] > l.lon[0], "north and east");
        assert_eq!(cell_geo(&grid(3, 2, None), 4), None);
        assert_eq!(
            lattice(&grid(3, 2, Some((91.0, 0.0)))),
            None,
            "a bad origin"
        );
    }

    #[test]
    fn a_large_grid_gets_a_coarse_lattice_that_ends_on_its_edges() {
        let l = lattice(&grid(1000, 130, Some((10.0, 20.0)))).expect("lattice");
        assert!(l.cols.len() <= LATTICE_STEPS + 1 && l.rows.len() <= LATTICE_STEPS + 1);
        assert_eq!((l.cols[0], *l.cols.last().expect("a corner")), (0, 1000));
        assert_eq!(*l.rows.last().expect("a corner"), 130);
        assert_eq!(l.lat.len(), l.cols.len() * l.rows.len());
    }

    /// Bilinear interpolation in a lattice patch, as the page does it.
    fn interpolate(l: &Lattice, i: usize, j: usize, fx: f64, fy: f64) -> (f64, f64) {
        let n = l.cols.len();
        let at = |a: usize, b: usize| (l.lat[b * n + a], l.lon[b * n + a]);
        let (p00, p10, p01, p11) = (at(i, j), at(i + 1, j), at(i, j + 1), at(i + 1, j + 1));
        let mix = |a: f64, b: f64, c: f64, d: f64| {
            (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy
        };
        (
            mix(p00.0, p10.0, p01.0, p11.0),
            mix(p00.1, p10.1, p01.1, p11.1),
        )
    }

    #[test]
    fn interpolating_the_lattice_of_a_million_cells_is_off_by_under_a_hundredth_of_a_cell() {
        // 1000 × 1000 cells of 31.7 × 25.3 m (the default mission's cells), 31.7 km × 25.3 km.
        let g = GridInfo {
            cell_w_m: 31.7,
            cell_h_m: 25.3,
            ..grid(1000, 1000, Some((42.38, -72.53)))
        };
        let l = lattice(&g).expect("lattice");
        let o = origin(&g).expect("origin");
        let mut worst_m = 0.0_f64;
        for j in 0..l.rows.len() - 1 {
            for i in 0..l.cols.len() - 1 {
                let (fx, fy) = (0.5, 0.5);
                let x = (l.cols[i] as f64 + fx * (l.cols[i + 1] - l.cols[i]) as f64) * g.cell_w_m;
                let y = (l.rows[j] as f64 + fy * (l.rows[j + 1] - l.rows[j]) as f64) * g.cell_h_m;
                let (lat, lon) = interpolate(&l, i, j, fx, fy);
                let (ex, ey) = o.from_geo(lat, lon);
                worst_m = worst_m.max((ex - x).hypot(ey - y));
            }
        }
        assert!(worst_m < 0.253, "worst interpolation error {worst_m} m");
    }
}
