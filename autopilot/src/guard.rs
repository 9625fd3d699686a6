//! Where the vehicle may be sent: inside the search grid (the area cut into whole cells, which
//! may reach a little past the area's edge), and inside the geofence when the mission gives
//! one. A waypoint outside either is never sent to the autopilot.

use messages::Waypoint;
use mission::grid::GeoOrigin;

/// Metres a waypoint may lie outside the area's edge (the planner aims at cell centres, all
/// well inside; this only absorbs rounding).
const EDGE_TOLERANCE_M: f64 = 0.5;

/// Why a waypoint was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// Outside the search area.
    #[error(
        "waypoint {sequence} at ({x_m:.1}, {y_m:.1}) m lies outside the search area \
         (0..{width_m:.1} × 0..{height_m:.1} m of whole cells)"
    )]
    OutsideArea {
        /// The waypoint's sequence.
        sequence: u64,
        /// East, metres.
        x_m: f64,
        /// North, metres.
        y_m: f64,
        /// The area's width, metres.
        width_m: f64,
        /// The area's height, metres.
        height_m: f64,
    },
    /// Outside the geofence.
    #[error("waypoint {sequence} at ({lat:.6}, {lon:.6}) lies outside the geofence")]
    OutsideGeofence {
        /// The waypoint's sequence.
        sequence: u64,
        /// Latitude, degrees.
        lat: f64,
        /// Longitude, degrees.
        lon: f64,
    },
    /// Not a position at all.
    #[error("waypoint {sequence} has no finite position or altitude")]
    NotAPosition {
        /// The waypoint's sequence.
        sequence: u64,
    },
}

/// The search area and the optional geofence, with the area's projection.
#[derive(Debug, Clone)]
pub struct Guard {
    width_m: f64,
    height_m: f64,
    origin: GeoOrigin,
    geofence: Vec<[f64; 2]>,
}

impl Guard {
    /// The grid's `width_m` × `height_m` east and north of `origin`, and a (latitude,
    /// longitude) polygon that may be empty (no geofence beyond the area).
    pub fn new(width_m: f64, height_m: f64, origin: GeoOrigin, geofence: Vec<[f64; 2]>) -> Guard {
        Guard {
            width_m,
            height_m,
            origin,
            geofence,
        }
    }

    /// The area's projection (local metres ↔ WGS84).
    pub fn origin(&self) -> &GeoOrigin {
        &self.origin
    }

    /// Where `w` is in WGS84 (latitude, longitude), or why it may not be flown to. The
    /// position comes from the local metres through the area's own projection, so a waypoint
    /// whose latitude and longitude disagree with its metres cannot slip past the check.
    pub fn check(&self, w: &Waypoint) -> Result<(f64, f64), Refusal> {
        let sequence = w.sequence;
        if !(w.x_m.is_finite() && w.y_m.is_finite() && w.altitude_m.is_finite()) {
            return Err(Refusal::NotAPosition { sequence });
        }
        let inside = |v: f64, max: f64| (-EDGE_TOLERANCE_M..=max + EDGE_TOLERANCE_M).contains(&v);
        if !(inside(w.x_m, self.width_m) && inside(w.y_m, self.height_m)) {
            return Err(Refusal::OutsideArea {
                sequence,
                x_m: w.x_m,
                y_m: w.y_m,
                width_m: self.width_m,
                height_m: self.height_m,
            });
        }
        let (lat, lon) = self.origin.to_geo(w.x_m, w.y_m);
        if !self.geofence.is_empty() && !inside_polygon(&self.geofence, lat, lon) {
            return Err(Refusal::OutsideGeofence { sequence, lat, lon });
        }
        Ok((lat, lon))
    }
}

/// Whether (lat, lon) lies inside `polygon` (even-odd rule, the polygon taken as plane
/// coordinates: exact enough for a fence of a few kilometres away from the poles and the
/// antimeridian).
pub fn inside_polygon(polygon: &[[f64; 2]], lat: f64, lon: f64) -> bool {
    let mut inside = false;
    let mut j = polygon.len().saturating_sub(1);
    for i in 0..polygon.len() {
        let [ai, oi] = polygon[i];
        let [aj, oj] = polygon[j];
        if (ai > lat) != (aj > lat) && lon < (oj - oi) * (lat - ai) / (aj - ai) + oi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard(fence: Vec<[f64; 2]>) -> Guard {
        let origin = GeoOrigin::new(47.0, 8.0).expect("origin");
        Guard::new(1000.0, 500.0, origin, fence)
    }

    fn at(x_m: f64, y_m: f64) -> Waypoint {
        Waypoint {
            sequence: 3,
            x_m,
            y_m,
            altitude_m: 60.0,
            ..Waypoint::default()
        }
    }

    #[test]
    fn a_waypoint_inside_the_area_is_placed_by_the_areas_projection() {
        let g = guard(Vec::new());
        let (lat, lon) = g.check(&at(500.0, 250.0)).expect("inside");
        assert_eq!((lat, lon), g.origin().to_geo(500.0, 250.0));
        assert!(lat > 47.0 && lon > 8.0);
    }

    #[test]
    fn waypoints_outside_the_area_or_not_positions_are_refused() {
        let g = guard(Vec::new());
        for (x, y) in [(-10.0, 10.0), (10.0, 600.0), (1001.0, 0.0)] {
            let e = g.check(&at(x, y)).expect_err("outside");
            assert!(matches!(e, Refusal::OutsideArea { sequence: 3, .. }), "{e}");
        }
        let e = g.check(&at(f64::NAN, 1.0)).expect_err("NaN");
        assert_eq!(e, Refusal::NotAPosition { sequence: 3 });
    }

    #[test]
    fn a_geofence_narrower_than_the_area_refuses_what_lies_beyond_it() {
        let origin = GeoOrigin::new(47.0, 8.0).expect("origin");
        // The western half of the area.
        let corners = [(0.0, 0.0), (500.0, 0.0), (500.0, 500.0), (0.0, 500.0)]
            .map(|(x, y)| {
                let (lat, lon) = origin.to_geo(x, y);
                [lat, lon]
            })
            .to_vec();
        let g = guard(corners);
        assert!(g.check(&at(250.0, 250.0)).is_ok());
        let e = g.check(&at(750.0, 250.0)).expect_err("east half");
        assert!(matches!(e, Refusal::OutsideGeofence { .. }), "{e}");
    }
}
