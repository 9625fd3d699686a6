//! The telemetry stage and a ground station over zenoh on loopback: the ground team's
//! verdicts fly the mission exactly as the simulated team does, commands are checked and
//! applied once, the ground sees stages die and come back, and a telemetry that is killed or
//! a ground that is gone loses no alert and never stops the search.

use ground::fleet::GroundEvent;
use groundlink::unix_ms;
use groundlink::wire::{AlertState, CommandKind, CommandMsg, MissionState, ReplyOutcome};
use mission::result::MissionEnd;
use planner::online::LookRecord;
use std::time::{Duration, Instant};
use vehicle_tests::ground_team::{TestGround, remote_ground};
use vehicle_tests::*;

const PREFIX: &str = "sartest";

/// A remote-ground mission with a telemetry stage listening on a fresh port.
fn remote_mission(name: &str, seed: u64, wait_ms: u64) -> (TestMission, u16) {
    let port = testkit::free_port();
    let m = write_mission_with(name, seed, |m| remote_ground(m, port, PREFIX, wait_ms));
    (m, port)
}

/// Answers every open alert as the simulated team would; returns when the mission ends or
/// `limit` passes.
fn answer_alerts(g: &mut TestGround, m: &TestMission, target: u32, limit: Duration) {
    let vehicle = &m.file.vehicle;
    let t = Instant::now();
    let mut answered = std::collections::BTreeSet::new();
    let mut last_resend = Instant::now();
    while t.elapsed() < limit && !m.file.output.result().exists() {
        g.pump(vehicle, Duration::from_millis(20));
        for a in g.open_alerts(vehicle) {
            if answered.insert(a.look) {
                let kind = if a.cell == target {
                    CommandKind::Confirm
                } else {
                    CommandKind::Reject
                };
                g.command(vehicle, kind, Some((a.look, a.cell)));
            }
        }
        if last_resend.elapsed() > Duration::from_millis(500) {
            g.resend();
            last_resend = Instant::now();
        }
    }
}

fn target_cell(m: &TestMission) -> u32 {
    planner::setup::vehicle_setup(&m.file)
        .expect("set-up")
        .target as u32
}

#[test]
fn the_ground_teams_verdicts_over_zenoh_fly_the_mission_of_the_simulated_team() {
    let _serial = serial();
    let shm_before = shm_entries();
    let (m, port) = remote_mission("tlm", 1, 60_000);
    let reference = fly_in_process(&m.file, 2_000);
    assert!(reference.found);
    let vehicle = m.file.vehicle.clone();
    let target = target_cell(&m);
    let running = launch(&m);
    let mut g = TestGround::connect(port, PREFIX);

    // The first alert: bad commands first, each refused with a reason and changing nothing.
    let t = Instant::now();
    while g.open_alerts(&vehicle).is_empty() && t.elapsed() < Duration::from_secs(60) {
        g.pump(&vehicle, Duration::from_millis(20));
    }
    let first = g.open_alerts(&vehicle).first().cloned().expect("an alert");
    assert_eq!(first.state, AlertState::Open);
    let jpeg = g.fleet.vehicles[&vehicle]
        .alert_jpeg(first.look)
        .expect("the alert carries its photo");
    let photo = image::load_from_memory(&jpeg).expect("a JPEG");
    assert_eq!((photo.width(), photo.height()), (640, 512));
    g.link
        .send_raw(
            &vehicle,
            b"{\"id\": 77, \"kind\": \"confirm\", \"look\": \"x\"}".to_vec(),
        )
        .expect("send");
    let stale = CommandMsg {
        id: 78,
        kind: CommandKind::Confirm,
        look: Some(first.look),
        cell: Some(first.cell),
        prior: None,
        issued_unix_ms: unix_ms() - 3_600_000,
        from: None,
    };
    g.link.send(&vehicle, &stale).expect("send");
    let wrong_cell = CommandMsg {
        id: 79,
        cell: Some((first.cell + 1) % 100),
        issued_unix_ms: unix_ms(),
        ..stale.clone()
    };
    g.link.send(&vehicle, &wrong_cell).expect("send");
    let t = Instant::now();
    while (g.reply(77).is_none() || g.reply(78).is_none() || g.reply(79).is_none())
        && t.elapsed() < Duration::from_secs(10)
    {
        g.pump(&vehicle, Duration::from_millis(20));
    }
    for (id, why) in [(77, "unreadable"), (78, "stale"), (79, "cell")] {
        let r = g
            .reply(id)
            .unwrap_or_else(|| panic!("no reply to command {id}"));
        assert_eq!(r.outcome, ReplyOutcome::Refused, "command {id}");
        assert!(
            r.reason.as_deref().unwrap_or("").contains(why),
            "command {id}: {:?}",
            r.reason
        );
    }
    assert_eq!(g.open_alerts(&vehicle).len(), 1, "refusals change nothing");

    // Then the ground team answers every alert; the first reject is sent twice.
    let kind = if first.cell == target {
        CommandKind::Confirm
    } else {
        CommandKind::Reject
    };
    let c = g.command(&vehicle, kind, Some((first.look, first.cell)));
    g.link.send(&vehicle, &c).expect("resend");
    answer_alerts(&mut g, &m, target, Duration::from_secs(150));
    let code = running.wait(Duration::from_secs(30), &m);
    // What telemetry sent before launch stopped it is still on its way in.
    let t = Instant::now();
    let mut quiet_since = Instant::now();
    while t.elapsed() < Duration::from_secs(10) && quiet_since.elapsed() < Duration::from_secs(1) {
        let before = g.events.len();
        g.pump(&vehicle, Duration::from_millis(50));
        if g.events.len() != before {
            quiet_since = Instant::now();
        }
    }
    assert_eq!(code, 0, "found; log:\n{}", log(&m));
    let r = result(&m);
    assert!(r.found);
    assert_eq!(
        r.visited, reference.visited,
        "the same course as the simulated team's"
    );
    assert_eq!(r.time_s, reference.time_s);
    assert_eq!(r.final_map, reference.final_map);
    let replies: Vec<_> = g
        .events
        .iter()
        .filter_map(|e| match e {
            GroundEvent::Reply(r) if r.id == c.id => Some(r.outcome),
            _ => None,
        })
        .collect();
    assert!(
        replies.contains(&ReplyOutcome::Applied),
        "{replies:?}; log:\n{}",
        log(&m)
    );
    let records = journal_records(&m);
    let verdicts_of_first = records
        .iter()
        .filter(|r| matches!(r, LookRecord::Verdict { sequence, .. } if *sequence == first.look))
        .count();
    assert_eq!(verdicts_of_first, 1, "a resent command is applied once");
    let positives = records
        .iter()
        .filter(|r| matches!(r, LookRecord::Look { detected: true, .. }))
        .count();
    let alerts_seen: std::collections::BTreeSet<u64> = g
        .events
        .iter()
        .filter_map(|e| match e {
            GroundEvent::Alert(a) => Some(a.look),
            _ => None,
        })
        .collect();
    assert_eq!(
        alerts_seen.len(),
        positives,
        "every positive look reached the ground"
    );

    // What the ground drew matches the planner's final map and path.
    let seen = &g.fleet.vehicles[&vehicle];
    assert_eq!(seen.state(), Some(MissionState::Found));
    assert_eq!(
        seen.path.iter().map(|&c| c as usize).collect::<Vec<_>>(),
        r.visited
    );
    for (cell, &p) in r.final_map.iter().enumerate() {
        assert!(
            (seen.map[cell] - p).abs() <= 1e-6 * p.max(1e-3),
            "cell {cell}: ground {} planner {p}",
            seen.map[cell]
        );
    }
    for stage in ["camera", "detector", "planner", "telemetry"] {
        assert!(
            g.events.iter().any(
                |e| matches!(e, GroundEvent::Stage { stage: s, alive: true, .. } if s == stage)
            ),
            "the ground saw {stage} alive"
        );
    }
    drop(g);
    assert_nothing_left(&m);
    assert_eq!(shm_entries(), shm_before, "something left in /dev/shm");
}

#[test]
fn without_a_ground_the_search_goes_on_and_alerts_wait_for_a_late_verdict() {
    let _serial = serial();
    let (mut m, port) = remote_mission("tlmnognd", 2, 150);
    let text = std::fs::read_to_string(&m.path).expect("mission");
    std::fs::write(
        &m.path,
        text.replace("time_limit_s = 200000.0", "time_limit_s = 1500.0"),
    )
    .expect("mission");
    m.file = mission::MissionFile::load(&m.path).expect("mission");
    let running = launch(&m);
    // Nobody answers: every positive look is deferred and the search goes on to its limit.
    let code = running.wait(Duration::from_secs(120), &m);
    assert_eq!(code, 1, "not found; log:\n{}", log(&m));
    let r = result(&m);
    assert_eq!(r.end, MissionEnd::TimeLimit);
    let records = journal_records(&m);
    let positives: Vec<u64> = records
        .iter()
        .filter_map(|r| match r {
            LookRecord::Look {
                sequence,
                detected: true,
                ..
            } => Some(*sequence),
            _ => None,
        })
        .collect();
    let deferred: Vec<u64> = records
        .iter()
        .filter_map(|r| match r {
            LookRecord::Deferred { sequence } => Some(*sequence),
            _ => None,
        })
        .collect();
    assert!(!positives.is_empty(), "the detector fired at least once");
    assert_eq!(deferred, positives, "each unanswered alert deferred once");
    // The alerts are still kept for the ground: a ground station that shows up now gets them
    // from the store a restarted telemetry reads.
    let kept = std::fs::read_dir(m.file.output.alerts())
        .expect("alert store")
        .count();
    assert_eq!(kept, positives.len(), "no alert lost");
    let _ = port;
    assert_nothing_left(&m);
}

#[test]
fn telemetry_killed_loses_no_alert_and_the_ground_sees_stages_come_back() {
    let _serial = serial();
    let (m, port) = remote_mission("tlmkill", 3, 60_000);
    let reference = fly_in_process(&m.file, 2_000);
    let vehicle = m.file.vehicle.clone();
    let target = target_cell(&m);
    let needle = m.path.display().to_string();
    let running = launch(&m);
    let mut g = TestGround::connect(port, PREFIX);
    let mut telemetry_kills = 0;
    let mut camera_killed = false;
    let mut killed_for = std::collections::BTreeSet::new();
    let mut answered = std::collections::BTreeSet::new();
    let mut last_resend = Instant::now();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(150) && !m.file.output.result().exists() {
        g.pump(&vehicle, Duration::from_millis(20));
        for a in g.open_alerts(&vehicle) {
            if telemetry_kills < 2 && killed_for.insert(a.look) {
                // Telemetry dies with this alert open; the answer below goes out while it is
                // dead and is resent until the restarted telemetry hands it over.
                if let Some(&pid) = pids_with(&needle, Some("telemetry-stage")).first() {
                    sigkill(pid);
                    telemetry_kills += 1;
                }
            }
            if answered.insert(a.look) {
                let kind = if a.cell == target {
                    CommandKind::Confirm
                } else {
                    CommandKind::Reject
                };
                g.command(&vehicle, kind, Some((a.look, a.cell)));
            }
        }
        if telemetry_kills == 2 && !camera_killed && journal_looks(&m) > 5 {
            if let Some(&pid) = pids_with(&needle, Some("camera-stage")).first() {
                sigkill(pid);
                camera_killed = true;
            }
        }
        if last_resend.elapsed() > Duration::from_millis(300) {
            g.resend();
            last_resend = Instant::now();
        }
    }
    let code = running.wait(Duration::from_secs(30), &m);
    assert_eq!(code, 0, "log:\n{}", log(&m));
    assert_eq!(telemetry_kills, 2, "telemetry was killed with alerts open");
    let r = result(&m);
    assert_eq!(
        r.visited, reference.visited,
        "kills change nothing of the course"
    );
    assert_eq!(r.final_map, reference.final_map);
    let records = journal_records(&m);
    for rec in &records {
        if let LookRecord::Look {
            sequence,
            detected: true,
            ..
        } = rec
        {
            let verdicts = records
                .iter()
                .filter(|v| matches!(v, LookRecord::Verdict { sequence: s, .. } if s == sequence))
                .count();
            assert_eq!(
                verdicts, 1,
                "look {sequence}: its alert reached the ground and was answered once"
            );
        }
    }
    if camera_killed {
        let camera: Vec<bool> = g
            .events
            .iter()
            .filter_map(|e| match e {
                GroundEvent::Stage { stage, alive, .. } if stage == "camera" => Some(*alive),
                _ => None,
            })
            .collect();
        let died = camera
            .iter()
            .position(|a| !a)
            .expect("the ground saw the camera die");
        assert!(camera[died..].contains(&true), "and come back: {camera:?}");
    }
    drop(g);
    assert_nothing_left(&m);
}
