//! Several vehicles, one search, over zenoh on loopback: each vehicle under its own `launch`
//! (its own id, start, output folder), a router between them. Three vehicles find the target
//! with every look in every journal once; a vehicle killed with all its stages leaves its cells
//! to the others; a vehicle whose telemetry is down for a while catches up in both directions,
//! and every planner's map is the in-process fusion of the observations it holds.

use mission::result::MissionEnd;
use std::time::Duration;
use vehicle_tests::fleet::{
    FleetVehicle, Router, assert_once_each, fleet_missions, fused_map, others_in_journal, replayed,
};
use vehicle_tests::*;

const STARTS: [(f64, f64); 3] = [(20.0, 20.0), (280.0, 20.0), (150.0, 230.0)];

fn unchanged(_: &mut testkit::mission::Mission) {}

/// Launches every mission, waits for all (at most `limit` each) and returns their exit codes.
fn fly_all(missions: &[TestMission], limit: Duration) -> Vec<i32> {
    let launched: Vec<Launched> = missions.iter().map(launch).collect();
    launched
        .into_iter()
        .zip(missions)
        .map(|(l, m)| l.wait(limit, m))
        .collect()
}

/// Every other vehicle's observations in `m`'s journal: each once, none missing below the
/// highest; returns how many per vehicle.
fn assert_others_once(m: &TestMission) -> Vec<(String, usize)> {
    others_in_journal(m)
        .into_iter()
        .map(|(vehicle, obs)| {
            let seqs: Vec<u64> = obs.iter().map(|o| o.seq).collect();
            assert_once_each(&seqs, &format!("{vehicle} in {}'s journal", m.file.vehicle));
            (vehicle, seqs.len())
        })
        .collect()
}

#[test]
fn three_vehicles_find_the_target_and_every_look_is_in_every_journal_once() {
    let _serial = serial();
    let shm_before = shm_entries();
    let dir = std::env::temp_dir().join(format!("fleet-three-{}", std::process::id()));
    let router = Router::start(&dir);
    let vehicles: Vec<FleetVehicle> = STARTS
        .iter()
        .map(|&start| FleetVehicle {
            start,
            edit: &unchanged,
        })
        .collect();
    let missions = fleet_missions("three", 3, &router, &vehicles);
    let codes = fly_all(&missions, Duration::from_secs(180));
    assert_eq!(codes, vec![0, 0, 0], "every launch ends well");
    let results: Vec<_> = missions.iter().map(result).collect();
    assert!(
        results.iter().all(|r| r.end == MissionEnd::Found),
        "{results:?}"
    );
    let finders: Vec<&str> = results
        .iter()
        .filter(|r| r.found_by.as_ref() == Some(&r.vehicle))
        .map(|r| r.vehicle.as_str())
        .collect();
    assert_eq!(finders.len(), 1, "one vehicle found it: {results:?}");
    for (m, r) in missions.iter().zip(&results) {
        assert_journal_exactly_once(m);
        let others = assert_others_once(m);
        assert_eq!(others.len(), 2, "{}: heard from both others", r.vehicle);
        assert_eq!(
            r.found_by.as_deref(),
            Some(finders[0]),
            "{}: ended by the finder",
            r.vehicle
        );
    }
    // Every look a vehicle shared reached the others, except those still in flight at the end.
    for m in &missions {
        let own = replayed(m).fleet().expect("fleet").own_count() as usize;
        for other in missions.iter().filter(|o| o.file.vehicle != m.file.vehicle) {
            let heard = others_in_journal(other)
                .get(&m.file.vehicle)
                .map_or(0, Vec::len);
            assert!(
                heard + 8 >= own && heard <= own,
                "{} shared {own} observations, {} holds {heard}",
                m.file.vehicle,
                other.file.vehicle
            );
        }
    }
    for m in &missions {
        assert_nothing_left(m);
    }
    drop(router);
    assert_eq!(shm_entries(), shm_before, "nothing left in /dev/shm");
}

/// Sends SIGKILL to every process of `m` (launch and its stages), then waits for them to go.
fn kill_vehicle(m: &TestMission) {
    let needle = m.path.display().to_string();
    for pid in pids_with(&needle, None) {
        sigkill(pid);
    }
    assert!(
        wait_for(Duration::from_secs(10), || pids_with(&needle, None)
            .is_empty()),
        "{}'s processes survive SIGKILL",
        m.file.vehicle
    );
}

#[test]
fn a_vehicle_killed_with_all_its_stages_leaves_its_cells_to_the_others() {
    let _serial = serial();
    let dir = std::env::temp_dir().join(format!("fleet-kill-{}", std::process::id()));
    let router = Router::start(&dir);
    let fleet = |target: &dyn Fn(&mut testkit::mission::Mission)| {
        let vehicles: Vec<FleetVehicle> = STARTS
            .iter()
            .map(|&start| FleetVehicle {
                start,
                edit: target,
            })
            .collect();
        fleet_missions("kill", 5, &router, &vehicles)
    };
    // The third vehicle's first plan, as its planner makes it before any look (the planner's
    // decisions do not depend on where the target is): the target goes in its last cell, which
    // the others leave to it until its claim lapses.
    let first = fleet(&unchanged);
    let plan = replayed(&first[2]).claim();
    assert!(plan.len() > 2, "the victim plans several looks: {plan:?}");
    let target_cell = *plan.last().expect("a plan");
    let (x, y) = first[2].file.grid().expect("grid").centre(target_cell);
    let target = move |m: &mut testkit::mission::Mission| {
        m.world.target_x_m = x;
        m.world.target_y_m = y;
    };
    let missions = fleet(&target);
    let (survivors, victim) = missions.split_at(2);
    let victim = &victim[0];
    let mut launched: Vec<Launched> = missions.iter().map(launch).collect();
    let killed = launched.pop().expect("three launched");
    // Killed once the others have heard its claim.
    let victim_id = victim.file.vehicle.clone();
    let claim_heard = |m: &TestMission| {
        journal_records(m)
            .iter()
            .any(|r| matches!(r, planner::online::LookRecord::Claim(c) if c.vehicle == victim_id))
    };
    assert!(
        wait_for(Duration::from_secs(60), || survivors
            .iter()
            .all(claim_heard)),
        "the survivors never heard the victim's claim; log:\n{}",
        log(victim)
    );
    kill_vehicle(victim);
    drop(killed);
    let victim_looks: Vec<usize> = journal_records(victim)
        .into_iter()
        .filter_map(|r| match r {
            planner::online::LookRecord::Look { cell, .. } => Some(cell),
            _ => None,
        })
        .collect();
    assert!(
        !victim_looks.contains(&target_cell),
        "killed too late: the victim looked at the target {victim_looks:?}"
    );
    let codes: Vec<i32> = launched
        .into_iter()
        .zip(survivors)
        .map(|(l, m)| l.wait(Duration::from_secs(180), m))
        .collect();
    assert_eq!(codes, vec![0, 0], "the survivors end well");
    let victim_id = &victim.file.vehicle;
    for m in survivors {
        let r = result(m);
        assert_eq!(r.end, MissionEnd::Found, "{}: {r:?}", r.vehicle);
        assert_eq!(r.found_cell, Some(target_cell), "{}", r.vehicle);
        let by = r.found_by.as_ref().expect("found by someone");
        assert_ne!(by, victim_id, "the victim found nothing");
    }
    for m in survivors {
        assert_nothing_left(m);
    }
    transport::clean_dead_nodes().expect("cleaning the victim's dead nodes");
    assert_nothing_left(victim);
}

/// A 600 × 450 m area (about 350 cells) with the target in a corner the prior hardly favours.
fn wide_area(m: &mut testkit::mission::Mission) {
    m.area = testkit::mission::Area::thermal(600.0, 450.0);
    m.prior = testkit::mission::Prior::GaussianMixture {
        uniform_weight: Some(0.3),
        components: vec![testkit::mission::Gaussian {
            x_m: 300.0,
            y_m: 225.0,
            sigma_x_m: 120.0,
            sigma_y_m: 100.0,
            weight: 1.0,
        }],
    };
    m.world.target_x_m = 590.0;
    m.world.target_y_m = 440.0;
}

#[test]
fn a_vehicle_whose_link_was_down_catches_up_both_ways_and_every_map_is_the_fusion_of_its_looks() {
    let _serial = serial();
    let shm_before = shm_entries();
    let dir = std::env::temp_dir().join(format!("fleet-partition-{}", std::process::id()));
    let router = Router::start(&dir);
    // The partitioned vehicle's telemetry comes back only 2 s after it dies.
    let slow_telemetry = |m: &mut testkit::mission::Mission| {
        m.set_stage(testkit::mission::Stage {
            backoff_ms: Some(2000),
            ..testkit::mission::Stage::new("telemetry", bin_dir().join("telemetry-stage"))
        });
    };
    let wide = |m: &mut testkit::mission::Mission| wide_area(m);
    let wide_and_slow = |m: &mut testkit::mission::Mission| {
        wide_area(m);
        slow_telemetry(m);
    };
    let vehicles = [
        FleetVehicle {
            start: (20.0, 20.0),
            edit: &wide,
        },
        FleetVehicle {
            start: (580.0, 20.0),
            edit: &wide_and_slow,
        },
        FleetVehicle {
            start: (300.0, 430.0),
            edit: &wide,
        },
    ];
    let missions = fleet_missions("part", 11, &router, &vehicles);
    assert!(
        missions
            .iter()
            .all(|m| m.file.grid().expect("grid").len() >= 300),
        "a search long enough to outlast the cut"
    );
    let cut = &missions[1];
    let launched: Vec<Launched> = missions.iter().map(launch).collect();
    assert!(
        wait_for(Duration::from_secs(60), || journal_looks(cut) >= 2),
        "no looks before the partition; log:\n{}",
        log(cut)
    );
    let needle = cut.path.display().to_string();
    for pid in pids_with(&needle, Some("telemetry-stage")) {
        sigkill(pid);
    }
    let codes: Vec<i32> = launched
        .into_iter()
        .zip(&missions)
        .map(|(l, m)| l.wait(Duration::from_secs(180), m))
        .collect();
    assert_eq!(codes, vec![0, 0, 0], "every launch ends well");
    assert!(
        log(cut).contains("telemetry") && journal_looks(cut) >= 2,
        "the partitioned vehicle flew on"
    );
    for m in &missions {
        // Nothing lost on either side of the cut: every other vehicle's observations once each,
        // none missing below the highest heard (a gap left by the cut would fail here).
        let others = assert_others_once(m);
        let r = result(m);
        assert_eq!(
            others.len(),
            2,
            "{} heard from both others: {others:?}; {:?} by {:?} after {} looks",
            m.file.vehicle,
            r.end,
            r.found_by,
            r.looks
        );
        let flown = replayed(m);
        let map = flown.belief().probabilities();
        let fused = fused_map(m, &flown);
        let worst = map
            .iter()
            .zip(&fused)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-12,
            "{}: map against fusion {worst}",
            m.file.vehicle
        );
    }
    for m in &missions {
        assert_nothing_left(m);
    }
    drop(router);
    assert_eq!(shm_entries(), shm_before, "nothing left in /dev/shm");
}
