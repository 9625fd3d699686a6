//! The end-of-mission report launch prints: how the mission ended, where the target was
//! confirmed (and by which vehicle, when another vehicle of the fleet found it), the course's
//! time and energy, and the detector's and loop's figures.

use crate::supervise::Outcome;
use mission::result::MissionResult;
use std::fmt::Write;

/// The report of `outcome` after `wall_s` seconds of wall time; `simulated` when the world
/// (and so the target's cell) is the simulator's.
pub fn report(outcome: &Outcome, wall_s: f64, simulated: bool) -> String {
    match outcome {
        Outcome::Finished(r) => finished(r, wall_s, simulated),
        Outcome::Interrupted => "mission interrupted; every stage stopped\n".to_owned(),
        Outcome::Failed(why) => format!("mission failed: {why}\n"),
        Outcome::Refused(why) => format!("mission refused: {why}\n"),
    }
}

fn finished(r: &MissionResult, wall_s: f64, simulated: bool) -> String {
    let mut t = String::new();
    let verdict = if r.found {
        "TARGET FOUND"
    } else {
        "target not found"
    };
    match r.found_by.as_deref() {
        Some(by) if by != r.vehicle => {
            let _ = writeln!(t, "mission {}: {verdict}, found by {by}", r.vehicle);
        }
        _ => {
            let _ = writeln!(t, "mission {}: {verdict}", r.vehicle);
        }
    }
    if let (Some(cell), Some((c, row)), Some((x, y))) =
        (r.found_cell, r.found_col_row, r.found_xy_m)
    {
        let _ = write!(
            t,
            "  where: cell {cell} (column {c}, row {row}), {x:.1} m east, {y:.1} m north"
        );
        match r.found_lat_lon {
            Some((lat, lon)) => {
                let _ = writeln!(t, ", {lat:.6}°, {lon:.6}°");
            }
            None => t.push('\n'),
        }
        if let Some(p) = &r.found_person {
            let _ = write!(
                t,
                "  person seen at {:.1} m east, {:.1} m north",
                p.east_m, p.north_m
            );
            if let (Some(lat), Some(lon)) = (p.latitude_deg, p.longitude_deg) {
                let _ = write!(t, ", {lat:.6}°, {lon:.6}°");
            }
            let _ = writeln!(t, " (score {:.2}): send the ground team there", p.score);
        }
        if simulated && cell != r.target_cell {
            let _ = writeln!(
                t,
                "  NOTE: the ground confirmed cell {cell}, but the simulated target is in cell {}: the confirmed photo was a false alarm",
                r.target_cell
            );
        }
    }
    let _ = writeln!(
        t,
        "  ended: {:?} at mission time {:.0} s ({:.1} min), wall time {wall_s:.1} s",
        r.end,
        r.time_s,
        r.time_s / 60.0
    );
    let _ = writeln!(t, "  energy: {:.1} kJ", r.energy_j / 1e3);
    let _ = writeln!(
        t,
        "  photos: {} ({} false alarms checked by the ground team), planner {}",
        r.looks, r.false_alarms, r.planner
    );
    let f = &r.in_flight;
    let _ = writeln!(
        t,
        "  detector in flight: e_d {:.3} ({} missed of {} photos of the target), e_f {:.3} ({} of {} empty photos); model card: e_d {:.3}, e_f {:.3}",
        f.e_d,
        f.missed,
        f.target_looks,
        f.e_f,
        f.false_alarms,
        f.empty_looks,
        r.card_e_d,
        r.card_e_f
    );
    let m = &r.timing;
    let _ = writeln!(
        t,
        "  loop per cell (frame published → next waypoint, {} looks): median {:.2} ms, p99 {:.2} ms; detector {:.2} ms median, {:.2} ms p99; IPC and planning {:.2} ms median, {:.2} ms p99",
        m.looks,
        m.loop_median_ms,
        m.loop_p99_ms,
        m.detector_median_ms,
        m.detector_p99_ms,
        m.overhead_median_ms,
        m.overhead_p99_ms
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use mission::result::{InFlightRates, LoopTiming, MissionEnd, PersonPoint};

    /// The ground confirmed cell 1361 (column 33, row 21) while the hiker is in cell 2983.
    fn confirmed_false_alarm() -> MissionResult {
        MissionResult {
            vehicle: "uav1".into(),
            planner: "gain-rate".into(),
            end: MissionEnd::Found,
            found: true,
            target_cell: 2983,
            found_cell: Some(1361),
            found_col_row: Some((17, 21)),
            found_xy_m: Some((554.5, 544.6)),
            found_lat_lon: None,
            found_person: Some(PersonPoint {
                east_m: 560.25,
                north_m: 541.0,
                latitude_deg: Some(42.391),
                longitude_deg: None,
                score: 0.93,
            }),
            found_by: Some("uav1".into()),
            time_s: 1200.0,
            energy_j: 2e5,
            looks: 96,
            false_alarms: 1,
            visited: vec![],
            final_map: vec![],
            in_flight: InFlightRates::default(),
            card_e_d: 0.4,
            card_e_f: 0.04,
            timing: LoopTiming::default(),
        }
    }

    #[test]
    fn the_report_names_the_confirmed_cell_and_says_when_it_is_not_the_target() {
        let r = confirmed_false_alarm();
        let text = report(&Outcome::Finished(Box::new(r.clone())), 10.0, true);
        assert!(
            text.contains("where: cell 1361 (column 17, row 21), 554.5 m east"),
            "{text}"
        );
        assert!(!text.contains("cell 2983 (column"), "{text}");
        // Where the person was seen: metres, and no half of a latitude/longitude pair.
        assert!(
            text.contains("person seen at 560.2 m east, 541.0 m north (score 0.93)"),
            "{text}"
        );
        assert!(
            text.contains("the simulated target is in cell 2983"),
            "{text}"
        );
        // A real world has no simulated target to compare with.
        let text = report(&Outcome::Finished(Box::new(r.clone())), 10.0, false);
        assert!(!text.contains("simulated target"), "{text}");
        // The right cell confirmed: no note.
        let right = MissionResult {
            found_cell: Some(2983),
            ..r
        };
        let text = report(&Outcome::Finished(Box::new(right)), 10.0, true);
        assert!(
            text.contains("where: cell 2983") && !text.contains("NOTE"),
            "{text}"
        );
    }

    #[test]
    fn the_report_names_another_vehicle_that_found_the_target() {
        let own = confirmed_false_alarm();
        let text = report(&Outcome::Finished(Box::new(own.clone())), 10.0, true);
        assert!(text.starts_with("mission uav1: TARGET FOUND\n"), "{text}");
        assert!(!text.contains("found by"), "{text}");
        let other = MissionResult {
            found_by: Some("uav3".into()),
            found_person: None,
            ..own
        };
        let text = report(&Outcome::Finished(Box::new(other)), 10.0, true);
        assert!(
            text.starts_with("mission uav1: TARGET FOUND, found by uav3\n"),
            "{text}"
        );
    }
}
