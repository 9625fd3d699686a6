//! Several online missions of one fleet exchanging their records directly, as the planner
//! stages do through telemetry (no transport): every look reaches every map once, in any order
//! and with repeats; claims steer the others' decisions; another vehicle's confirmation ends
//! the search and its rejection rules the cell out; a journal with fleet records replays to
//! the same state; bad records are refused with their reason; a resend gives the own
//! observations from a sequence on.

use messages::{FleetKind, FleetRecord, WIRE_VERSION};
use mission::grid::{CellId, Grid};
use planner::belief::SensorModel;
use planner::energy::{FlightEnergy, PowerModel};
use planner::evidence::LookPolicy;
use planner::fleet::{Evidence, FleetRefused, FleetSpec, Ledger, Observation};
use planner::journal::Journal;
use planner::node::{RESEND_BATCH, resend_records, result};
use planner::online::{
    GroundCommand, LookRecord, MissionEnd, MissionParams, MissionSpec, OnlineMission, PriorUpdate,
    Verdict, prior_from_update,
};
use planner::planners::{Kinematics, PlannerKind};
use planner::prior::Prior;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The search's fingerprint every vehicle of these tests shares.
const SEARCH: u64 = 0x5ea7_0000_0000_0022;

/// A 12 × 10 grid whose prior rises towards its middle.
fn grid() -> Grid {
    Grid::new(12, 10, 30.0, 22.0)
}

fn prior(grid: &Grid) -> Prior {
    let weights = (0..grid.len())
        .map(|c| {
            let (col, row) = grid.col_row(c);
            1.0 + (6.0 - (col as f64 - 6.0).abs()) * (5.0 - (row as f64 - 5.0).abs())
        })
        .collect();
    Prior::from_weights(grid, weights, "test").expect("prior")
}

fn params() -> MissionParams {
    let kinematics = Kinematics {
        speed_mps: 10.0,
        hover_s: 2.0,
    };
    MissionParams {
        kinematics,
        false_alarm_delay_s: 30.0,
        time_limit_s: 1e7,
        energy_budget_j: 1e12,
        energy: FlightEnergy::new(&PowerModel::zeng_table1(), kinematics.speed_mps),
    }
}

fn sensor() -> SensorModel {
    SensorModel::new(0.2, 0.05).expect("sensor")
}

fn spec(grid: Grid, prior: Prior, start: CellId) -> MissionSpec {
    MissionSpec {
        grid,
        prior,
        planner: PlannerKind::gain_rate(),
        sensor: sensor(),
        policy: LookPolicy::EveryPositive,
        params: params(),
        start,
    }
}

fn fleet_spec(vehicle: &str, claim_ttl_s: f64) -> FleetSpec {
    FleetSpec {
        vehicle: vehicle.into(),
        search: "valley".into(),
        search_fingerprint: SEARCH,
        claim_ttl_s,
    }
}

/// One vehicle: its mission, the records it applied (its journal) and what it has sent.
struct Vehicle {
    mission: OnlineMission,
    journal: Vec<LookRecord>,
    sent: Vec<FleetRecord>,
}

impl Vehicle {
    fn new(id: &str, start: CellId, claim_ttl_s: f64) -> Vehicle {
        Vehicle::on(spec(grid(), prior(&grid()), start), id, claim_ttl_s)
    }

    fn on(spec: MissionSpec, id: &str, claim_ttl_s: f64) -> Vehicle {
        let mission = OnlineMission::new(spec)
            .expect("set up")
            .with_fleet(fleet_spec(id, claim_ttl_s));
        let mut v = Vehicle {
            mission,
            journal: Vec::new(),
            sent: Vec::new(),
        };
        v.collect();
        v
    }

    fn id(&self) -> String {
        self.mission
            .fleet()
            .expect("a fleet")
            .spec()
            .vehicle
            .clone()
    }

    /// Journals and applies `record`, then, as the node does, asks for the next look at once
    /// (its waypoint goes out) and collects what it would publish.
    fn apply(&mut self, record: LookRecord) {
        self.mission.replay(&record).expect("applies");
        self.journal.push(record);
        self.mission.pending();
        self.collect();
    }

    fn collect(&mut self) {
        for obs in self.mission.take_unsent_observations() {
            let r = self.mission.observation_record(&obs).expect("in a fleet");
            self.sent.push(r);
        }
        if let Some(cells) = self.mission.take_claim() {
            let r = self.mission.claim_record(&cells).expect("in a fleet");
            self.sent.push(r);
        }
    }

    /// Takes another vehicle's record as the node does: checked, journaled once, applied.
    /// True when it was new.
    fn receive(&mut self, record: &FleetRecord) -> bool {
        match self.mission.fleet_record(record).expect("a valid record") {
            Some(r) => {
                self.apply(r);
                true
            }
            None => false,
        }
    }

    /// Flies one step: the ground's rejection of a held positive, or the pending look (a
    /// false alarm with probability `positive`).
    fn step(&mut self, rng: &mut ChaCha8Rng, positive: f64) {
        if let Some(look) = self.mission.awaiting_verdict() {
            self.apply(LookRecord::Verdict {
                sequence: look.sequence,
                verdict: Verdict::Rejected,
                command: None,
            });
            return;
        }
        let look = self.mission.pending().expect("a look");
        self.apply(LookRecord::Look {
            sequence: look.sequence,
            cell: look.cell,
            detected: rng.gen_bool(positive),
            score: None,
            person: None,
        });
    }

    fn own_count(&self) -> u64 {
        self.mission.fleet().expect("a fleet").own_count()
    }
}

/// Flies `vehicles` for `rounds` steps each; after each round every record sent reaches the
/// others in a shuffled order, some twice, some a round late. Then everything is delivered.
fn fly_and_exchange(vehicles: &mut [Vehicle], rounds: usize, rng: &mut ChaCha8Rng) {
    let mut in_flight: Vec<(usize, FleetRecord)> = Vec::new();
    let mut delivered = vec![0usize; vehicles.len()];
    for _ in 0..rounds {
        for v in vehicles.iter_mut() {
            v.step(rng, 0.08);
        }
        for (from, v) in vehicles.iter().enumerate() {
            for r in &v.sent[delivered[from]..] {
                for to in (0..vehicles.len()).filter(|&to| to != from) {
                    in_flight.push((to, *r));
                    if rng.gen_bool(0.3) {
                        in_flight.push((to, *r));
                    }
                }
            }
            delivered[from] = v.sent.len();
        }
        in_flight.shuffle(rng);
        let late = in_flight.split_off(in_flight.len() * 2 / 3);
        for (to, r) in in_flight.drain(..) {
            vehicles[to].receive(&r);
        }
        in_flight = late;
    }
    for (to, r) in in_flight {
        vehicles[to].receive(&r);
    }
}

/// The map of every observation of `vehicles` applied to the prior in one canonical order.
fn fused(vehicles: &[Vehicle]) -> Vec<f64> {
    let g = grid();
    let mut belief = PlannerKind::gain_rate()
        .belief(&g, &prior(&g), sensor())
        .expect("belief");
    let mut ledger = Ledger::new();
    for v in vehicles {
        for obs in v.mission.fleet().expect("a fleet").own_from(1) {
            ledger.apply(&mut belief, obs).expect("valid");
        }
    }
    belief.probabilities()
}

fn assert_maps_agree(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len());
    for (cell, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-12, "{what}, cell {cell}: {x} vs {y}");
    }
}

fn three_vehicles() -> Vec<Vehicle> {
    let g = grid();
    vec![
        Vehicle::new("uav1", g.id(0, 0), 1e9),
        Vehicle::new("uav2", g.id(11, 0), 1e9),
        Vehicle::new("uav3", g.id(5, 9), 1e9),
    ]
}

#[test]
fn every_look_of_each_vehicle_is_applied_once_in_every_mission() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let mut vehicles = three_vehicles();
    fly_and_exchange(&mut vehicles, 40, &mut rng);
    let counts: Vec<(String, u64)> = vehicles.iter().map(|v| (v.id(), v.own_count())).collect();
    let total: u64 = counts.iter().map(|c| c.1).sum();
    assert!(counts.iter().all(|c| c.1 >= 40), "{counts:?}");
    let rejections: u32 = vehicles.iter().map(|v| v.mission.false_alarms()).sum();
    assert!(rejections > 0, "the test should share a rejection too");
    for v in &vehicles {
        let fleet = v.mission.fleet().expect("a fleet");
        assert_eq!(fleet.ledger().len() as u64, total, "{}", v.id());
        for (id, count) in &counts {
            assert_eq!(
                fleet.ledger().contiguous(id),
                *count,
                "{} has {id}'s",
                v.id()
            );
            if *id == v.id() {
                continue;
            }
            let mut journaled: Vec<u64> = v
                .journal
                .iter()
                .filter_map(|r| match r {
                    LookRecord::Fleet(o) if o.vehicle == *id => Some(o.seq),
                    _ => None,
                })
                .collect();
            journaled.sort_unstable();
            let expected: Vec<u64> = (1..=*count).collect();
            assert_eq!(
                journaled,
                expected,
                "{}'s journal: each of {id}'s once",
                v.id()
            );
        }
    }
    // Each received the others' in its own order, with repeats: the same map all the same.
    let reference = fused(&vehicles);
    for v in &vehicles {
        assert_maps_agree(&v.mission.belief().probabilities(), &reference, &v.id());
    }
}

#[test]
fn the_order_of_arrival_and_repeats_do_not_change_the_map() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut vehicles = three_vehicles();
    fly_and_exchange(&mut vehicles, 25, &mut rng);
    let records: Vec<FleetRecord> = vehicles.iter().flat_map(|v| v.sent.clone()).collect();
    let observations = records
        .iter()
        .filter(|r| r.kind != FleetKind::Claim as u32)
        .count();
    // Two observers that never fly take every record, each in its own order with repeats.
    let observe = |rng: &mut ChaCha8Rng| {
        let mut order = records.clone();
        order.extend(records.iter().filter(|_| rng.gen_bool(0.5)).copied());
        order.shuffle(rng);
        let mut observer = Vehicle::new("uav9", 0, 1e9);
        for r in &order {
            observer.receive(r);
        }
        let journaled = observer
            .journal
            .iter()
            .filter(|r| matches!(r, LookRecord::Fleet(_)))
            .count();
        (observer, journaled)
    };
    let (first, journaled_first) = observe(&mut rng);
    let (second, journaled_second) = observe(&mut rng);
    assert_eq!(
        journaled_first, observations,
        "each observation journaled once"
    );
    assert_eq!(journaled_second, observations);
    let a = first.mission.belief().probabilities();
    assert_maps_agree(&a, &second.mission.belief().probabilities(), "two orders");
    assert_maps_agree(&a, &fused(&vehicles), "against the fusion");
    assert_eq!(
        first.mission.fleet().expect("fleet").ledger(),
        second.mission.fleet().expect("fleet").ledger()
    );
}

/// Two bumps of 4 × 4 cells, the nearer one richer: alone, two vehicles at the same start
/// would both fly to it.
fn two_bumps() -> (Grid, Prior) {
    let grid = Grid::new(40, 40, 30.0, 30.0);
    let mut w = vec![1e-9; grid.len()];
    for c in 0..4 {
        for r in 0..4 {
            w[grid.id(10 + c, 10 + r)] = 1.0;
            w[grid.id(30 + c, 30 + r)] = 0.8;
        }
    }
    let prior = Prior::from_weights(&grid, w, "two bumps").expect("prior");
    (grid, prior)
}

/// The second vehicle's next decision after its first look, given the first vehicle's
/// claim; `ttl` is the claim's time to live.
fn second_decision(claim: Option<&FleetRecord>, ttl: f64) -> (CellId, Vec<CellId>) {
    let (grid, prior) = two_bumps();
    let mut second = Vehicle::on(spec(grid, prior, 0), "uav2", ttl);
    if let Some(r) = claim {
        assert!(second.receive(r));
    }
    let look = second.mission.pending().expect("first look");
    second.apply(LookRecord::Look {
        sequence: 1,
        cell: look.cell,
        detected: false,
        score: None,
        person: None,
    });
    let next = second.mission.pending().expect("second look").cell;
    (next, second.mission.claim())
}

#[test]
fn a_second_vehicle_leaves_the_first_vehicles_claim_to_it() {
    let (grid, prior) = two_bumps();
    let first = Vehicle::on(spec(grid, prior, 0), "uav1", 1e9);
    let claim = first.sent.last().copied().expect("the first claim is sent");
    assert_eq!(FleetKind::from_raw(claim.kind), Some(FleetKind::Claim));
    let claimed: Vec<CellId> = claim.claim().iter().map(|&c| c as CellId).collect();
    assert_eq!(claimed, first.mission.claim());
    assert!(
        claimed.len() > 1,
        "the gain-rate planner claims its plan: {claimed:?}"
    );
    let (alone, _) = second_decision(None, 1e9);
    assert!(
        claimed.contains(&alone),
        "without the claim it takes {alone}"
    );
    let (next, own_claim) = second_decision(Some(&claim), 1e9);
    assert!(!claimed.contains(&next), "took claimed cell {next}");
    assert!(
        own_claim.iter().all(|c| !claimed.contains(c)),
        "{own_claim:?}"
    );
    // A claim heard longer ago than its time to live (on the second's clock) binds no more.
    let (lapsed, _) = second_decision(Some(&claim), 1.0);
    assert_eq!(lapsed, alone);
}

#[test]
fn a_claim_lives_from_the_receivers_clock_and_any_record_keeps_it_alive() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut v = Vehicle::new("uav1", 0, 30.0);
    for _ in 0..6 {
        v.step(&mut rng, 0.0);
    }
    let heard_at = v.mission.clock().time_s;
    assert!(heard_at > 30.0, "{heard_at}");
    let mut claim = FleetRecord::new(FleetKind::Claim, "uav2", SEARCH);
    claim.set_claim(&[40, 41]);
    assert!(v.receive(&claim));
    let claims = |v: &Vehicle, at: f64| v.mission.fleet().expect("fleet").claimed(at);
    assert_eq!(claims(&v, heard_at), vec![40, 41]);
    assert_eq!(claims(&v, heard_at + 29.9), vec![40, 41]);
    assert!(claims(&v, heard_at + 30.1).is_empty(), "lapsed");
    while v.mission.clock().time_s < heard_at + 20.0 {
        v.step(&mut rng, 0.0);
    }
    let later = v.mission.clock().time_s;
    assert!(v.receive(&look_record("uav2", 1, 3, 0.5)));
    assert!(later + 29.9 > heard_at + 30.1);
    assert_eq!(claims(&v, later + 29.9), vec![40, 41], "heard again");
}

#[test]
fn another_vehicles_confirmation_ends_the_mission_found_by_it() {
    let mut finder = Vehicle::new("uav1", 0, 1e9);
    let look = finder.mission.pending().expect("look");
    finder.apply(LookRecord::Look {
        sequence: 1,
        cell: look.cell,
        detected: true,
        score: None,
        person: None,
    });
    // A positive awaiting its verdict is shared at ratio 1 (every positive), its cell claimed.
    let held = finder
        .sent
        .iter()
        .find(|r| r.kind == FleetKind::Look as u32);
    assert_eq!(
        held.map(|r| (r.ratio, r.cell)),
        Some((1.0, look.cell as u32))
    );
    assert_eq!(finder.mission.claim(), vec![look.cell]);
    finder.apply(LookRecord::Verdict {
        sequence: 1,
        verdict: Verdict::Confirmed,
        command: None,
    });
    let confirmed = *finder
        .sent
        .iter()
        .rev()
        .find(|r| r.sequence == 2)
        .expect("sent");
    assert_eq!(
        FleetKind::from_raw(confirmed.kind),
        Some(FleetKind::Confirmed)
    );
    assert_eq!(finder.mission.claim(), Vec::<CellId>::new(), "released");

    let mut other = Vehicle::new("uav2", grid().id(11, 9), 1e9);
    assert!(other.receive(&confirmed));
    let m = &other.mission;
    assert_eq!(m.end(), Some(MissionEnd::Found));
    assert_eq!(m.found_cell(), Some(look.cell));
    assert_eq!(m.found_by(), Some("uav1"));
    let r = result(m, "uav2", &other.journal, look.cell, (0.2, 0.05));
    assert!(r.found);
    assert_eq!(r.found_by.as_deref(), Some("uav1"));
    assert_eq!(r.found_cell, Some(look.cell));
    assert_eq!(r.looks, 0, "it found nothing itself");
    let own = result(
        &finder.mission,
        "uav1",
        &finder.journal,
        look.cell,
        (0.2, 0.05),
    );
    assert_eq!(own.found_by.as_deref(), Some("uav1"));
    // Nothing more is taken once the search is over.
    let mut late = confirmed;
    late.sequence = 3;
    assert!(matches!(
        other.mission.fleet_record(&late),
        Err(FleetRefused::Ended { .. })
    ));
}

#[test]
fn another_vehicles_rejection_rules_the_cell_out() {
    let mut v = Vehicle::new("uav2", 0, 1e9);
    let cell = grid().id(6, 5);
    assert!(v.mission.belief().p(cell) > 0.0);
    let mut r = FleetRecord::new(FleetKind::Rejected, "uav1", SEARCH);
    r.sequence = 4;
    r.cell = cell as u32;
    assert!(v.receive(&r));
    assert_eq!(
        v.journal,
        vec![LookRecord::Fleet(Observation {
            vehicle: "uav1".into(),
            seq: 4,
            cell,
            evidence: Evidence::Verdict(Verdict::Rejected),
        })]
    );
    assert_eq!(v.mission.belief().p(cell), 0.0);
    assert!(!v.receive(&r), "a repeat is not journaled again");
    assert_eq!(v.journal.len(), 1);
}

#[test]
fn the_others_looks_and_rejections_count_once_toward_the_searched_probability() {
    let mut v = Vehicle::new("uav2", 0, 1e9);
    let e_d = sensor().e_d;
    let (looked, ruled_out) = (grid().id(6, 5), grid().id(3, 4));
    let p_look = v.mission.belief().p(looked);
    assert_eq!(v.mission.searched(), 0.0);
    let mut r = FleetRecord::new(FleetKind::Look, "uav1", SEARCH);
    (r.sequence, r.cell, r.ratio) = (1, looked as u32, 0.2);
    assert!(v.receive(&r));
    let after_look = (1.0 - e_d) * p_look;
    assert!((v.mission.searched() - after_look).abs() < 1e-12);
    assert!(!v.receive(&r), "a repeat");
    assert!((v.mission.searched() - after_look).abs() < 1e-12);
    let mut held = FleetRecord::new(FleetKind::Look, "uav1", SEARCH);
    (held.sequence, held.cell, held.ratio) = (2, ruled_out as u32, 1.0);
    assert!(v.receive(&held));
    assert!(
        (v.mission.searched() - after_look).abs() < 1e-12,
        "a look held for its verdict moved nothing"
    );
    let p_ruled = v.mission.belief().p(ruled_out);
    let mut rejected = FleetRecord::new(FleetKind::Rejected, "uav1", SEARCH);
    (rejected.sequence, rejected.cell) = (3, ruled_out as u32);
    assert!(v.receive(&rejected));
    let expected = 1.0 - (1.0 - after_look) * (1.0 - p_ruled);
    assert!((v.mission.searched() - expected).abs() < 1e-12);
}

#[test]
fn replaying_a_journal_with_fleet_records_rebuilds_the_same_state() {
    let dir = testkit::TempDir::new("fleet-replay");
    let path = dir.join("journal.jsonl");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut vehicles = three_vehicles();
    fly_and_exchange(&mut vehicles, 15, &mut rng);
    let update = PriorUpdate {
        x_m: 200.0,
        y_m: 100.0,
        sigma_m: 60.0,
        uniform_weight: 0.3,
    };
    let new_prior = vehicles[0]
        .mission
        .command_record(41, &GroundCommand::NewPrior(update))
        .expect("accepted")
        .expect("a record");
    vehicles[0].apply(new_prior);
    fly_and_exchange(&mut vehicles, 10, &mut rng);
    let live = &mut vehicles[0];
    let (mut journal, _) = Journal::open(&path, "fleet-test").expect("journal");
    for r in &live.journal {
        journal.append(r).expect("append");
    }
    drop(journal);
    let (_, recovered) = Journal::open(&path, "fleet-test").expect("reopen");
    assert_eq!(recovered.records, live.journal);
    assert!(
        recovered
            .records
            .iter()
            .any(|r| matches!(r, LookRecord::Claim(_)))
    );
    let mut rebuilt = OnlineMission::new(spec(grid(), prior(&grid()), grid().id(0, 0)))
        .expect("set up")
        .with_fleet(fleet_spec("uav1", 1e9));
    for r in &recovered.records {
        rebuilt.replay(r).expect("replays");
    }
    assert_eq!(live.mission.pending(), rebuilt.pending());
    let (a, b) = (&live.mission, &rebuilt);
    assert_eq!(a.belief().probabilities(), b.belief().probabilities());
    assert_eq!((a.path(), a.clock()), (b.path(), b.clock()));
    let (fa, fb) = (a.fleet().expect("fleet"), b.fleet().expect("fleet"));
    assert_eq!(fa.ledger(), fb.ledger());
    assert_eq!(fa.claims(), fb.claims());
    assert_eq!(fa.applied(), fb.applied());
    assert_eq!(a.claim(), b.claim());
}

#[test]
fn a_new_prior_in_a_fleet_keeps_every_vehicles_evidence_and_the_vehicles_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut vehicles = three_vehicles();
    fly_and_exchange(&mut vehicles, 20, &mut rng);
    let update = PriorUpdate {
        x_m: 100.0,
        y_m: 150.0,
        sigma_m: 50.0,
        uniform_weight: 0.2,
    };
    for v in vehicles.iter_mut() {
        let record = v
            .mission
            .command_record(7, &GroundCommand::NewPrior(update))
            .expect("accepted")
            .expect("a record");
        v.apply(record);
    }
    let g = grid();
    let mut expected = PlannerKind::gain_rate()
        .belief(
            &g,
            &prior_from_update(&update, &g).expect("prior"),
            sensor(),
        )
        .expect("belief");
    let mut ledger = Ledger::new();
    for v in &vehicles {
        for obs in v.mission.fleet().expect("fleet").own_from(1) {
            ledger.apply(&mut expected, obs).expect("valid");
        }
    }
    for v in &vehicles {
        assert_maps_agree(
            &v.mission.belief().probabilities(),
            &expected.probabilities(),
            &v.id(),
        );
    }
}

/// A valid look record of `vehicle`#`seq` at `cell`.
fn look_record(vehicle: &str, seq: u64, cell: u32, ratio: f64) -> FleetRecord {
    let mut r = FleetRecord::new(FleetKind::Look, vehicle, SEARCH);
    r.sequence = seq;
    r.cell = cell;
    r.ratio = ratio;
    r
}

#[test]
fn bad_records_are_refused_with_their_reason_and_change_nothing() {
    let v = Vehicle::new("uav1", 0, 1e9);
    let before = v.mission.belief().probabilities();
    let mut other_search = look_record("uav2", 5, 3, 0.5);
    other_search.search = 99;
    let mut unknown = look_record("uav2", 5, 3, 0.5);
    unknown.kind = 42;
    let mut old = look_record("uav2", 5, 3, 0.5);
    old.version = WIRE_VERSION + 1;
    let mut resend = FleetRecord::new(FleetKind::Resend, "uav2", SEARCH);
    resend.sequence = 5;
    let mut off_grid_claim = FleetRecord::new(FleetKind::Claim, "uav2", SEARCH);
    off_grid_claim.set_claim(&[1, 2, 120]);
    let cases = [
        (other_search, "uav2#5: search fingerprint 0000000000000063"),
        (look_record("uav1", 5, 3, 0.5), "uav1#5: this vehicle's own"),
        (
            look_record("uav2", 5, 120, 0.5),
            "uav2#5: cell 120 is not on the grid of 120 cells",
        ),
        (
            look_record("uav2", 5, 3, f64::NAN),
            "uav2#5: likelihood ratio NaN",
        ),
        (
            look_record("uav2", 5, 3, -2.0),
            "uav2#5: likelihood ratio -2",
        ),
        (
            look_record("uav/2", 5, 3, 0.5),
            "vehicle id \"uav/2\" is not valid",
        ),
        (
            look_record("uav2", 0, 3, 0.5),
            "uav2#0: sequence numbers start at 1",
        ),
        (unknown, "uav2#5: unknown kind 42"),
        (
            resend,
            "uav2#5: a resend request is neither an observation nor a claim",
        ),
        (old, "uav2#5: wire version 3"),
        (off_grid_claim, "claim of uav2: cell 120 is not on the grid"),
    ];
    for (record, want) in cases {
        let e = v.mission.fleet_record(&record).expect_err(want).to_string();
        assert!(e.contains(want), "{e}");
    }
    assert!(v.mission.fleet().expect("fleet").ledger().is_empty());
    assert_eq!(v.mission.belief().probabilities(), before);
    // A vehicle alone takes no fleet record at all.
    let alone = OnlineMission::new(spec(grid(), prior(&grid()), 0)).expect("set up");
    assert!(matches!(
        alone.fleet_record(&look_record("uav2", 5, 3, 0.5)),
        Err(FleetRefused::Alone { .. })
    ));
}

#[test]
fn a_resend_gives_the_own_observations_from_a_sequence_on() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut v = Vehicle::new("uav1", 0, 1e9);
    for _ in 0..14 {
        v.step(&mut rng, 0.2);
    }
    let own = v.own_count();
    assert!(own >= 14, "{own}");
    let sent_looks: Vec<u64> = v
        .sent
        .iter()
        .filter(|r| r.kind != FleetKind::Claim as u32)
        .map(|r| r.sequence)
        .collect();
    assert_eq!(
        sent_looks,
        (1..=own).collect::<Vec<_>>(),
        "each sent once, in order"
    );
    let from_3 = v.mission.own_observations_from(3);
    assert_eq!(from_3.first().map(|o| o.seq), Some(3));
    assert_eq!(from_3.len() as u64, own - 2);
    let batch = resend_records(&v.mission, 3);
    assert_eq!(batch.len(), RESEND_BATCH);
    let seqs: Vec<u64> = batch.iter().map(|r| r.sequence).collect();
    assert_eq!(seqs, (3..3 + RESEND_BATCH as u64).collect::<Vec<_>>());
    let sent_from_3: Vec<&FleetRecord> = v.sent.iter().filter(|r| r.sequence >= 3).collect();
    for (r, sent) in batch.iter().zip(sent_from_3) {
        assert_eq!(
            (r.kind, r.cell, r.search),
            (sent.kind, sent.cell, sent.search)
        );
        assert_eq!(r.vehicle(), "uav1");
    }
    assert_eq!(resend_records(&v.mission, 0)[0].sequence, 1);
    assert_eq!(resend_records(&v.mission, own).len(), 1);
    assert!(resend_records(&v.mission, own + 1).is_empty());
}
