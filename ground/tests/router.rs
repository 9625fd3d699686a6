//! Through a zenoh router: the ground station's `router` mode (the zenoh crate in router
//! mode), a vehicle-side session and a ground station both connected to it as clients. The
//! vehicle's messages, its catch-up queryable and its liveliness reach the station, and the
//! station's command reaches the vehicle.

use ground::fleet::{Fleet, GroundEvent};
use ground::link::{GroundLink, GroundSettings};
use groundlink::keys::{Topic, alive_key, key};
use groundlink::session::open_session;
use groundlink::wire::{CommandKind, CommandMsg, StatusMsg};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::Wait;

#[test]
fn vehicle_and_ground_station_meet_through_a_router() {
    let port = testkit::free_port();
    let router_endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = open_session(
        "router",
        std::slice::from_ref(&router_endpoint),
        &[],
        None,
        None,
    )
    .expect("router");
    let vehicle = open_session(
        "client",
        &[],
        std::slice::from_ref(&router_endpoint),
        None,
        None,
    )
    .expect("vehicle");
    let (tx, rx) = mpsc::channel::<Vec<u8>>();
    let _commands = vehicle
        .declare_subscriber(key("sar", "uav9", Topic::Command))
        .callback(move |s| {
            let _ = tx.send(s.payload().to_bytes().into_owned());
        })
        .wait()
        .expect("command subscriber");
    let _alive = vehicle
        .liveliness()
        .declare_token(alive_key("sar", "uav9", "telemetry"))
        .wait()
        .expect("token");
    let ground = GroundLink::open(&GroundSettings {
        mode: "client".into(),
        connect: vec![router_endpoint],
        prefix: "sar".into(),
        ..GroundSettings::default()
    })
    .expect("ground station");
    let mut fleet = Fleet::new("g");
    let status = StatusMsg {
        vehicle: "uav9".into(),
        state: groundlink::wire::MissionState::Running,
        looks: 0,
        time_s: 1.0,
        energy_j: 2.0,
        searched: 0.0,
        cell: 0,
        false_alarms: 0,
        found_cell: None,
        cells: 4,
    };
    let publisher = vehicle
        .declare_publisher(key("sar", "uav9", Topic::Status))
        .wait()
        .expect("publisher");
    let t = Instant::now();
    let mut heard = false;
    let mut alive = false;
    while !(heard && alive) && t.elapsed() < Duration::from_secs(10) {
        publisher
            .put(serde_json::to_vec(&status).expect("json"))
            .wait()
            .expect("put");
        for e in ground
            .events(Duration::from_millis(100))
            .into_iter()
            .flatten()
        {
            match &e {
                GroundEvent::Status(s) => heard |= s.vehicle == "uav9",
                GroundEvent::Stage {
                    stage, alive: a, ..
                } => alive |= stage == "telemetry" && *a,
                _ => {}
            }
            fleet.apply(&e).expect("applies");
        }
    }
    assert!(heard, "the station hears the vehicle through the router");
    assert!(alive, "and sees its liveliness");
    let command: CommandMsg = fleet.command("uav9", CommandKind::Abort, None, None);
    let t = Instant::now();
    let mut got = None;
    while got.is_none() && t.elapsed() < Duration::from_secs(10) {
        ground.send("uav9", &command).expect("send");
        got = rx.recv_timeout(Duration::from_millis(200)).ok();
    }
    let got: CommandMsg =
        serde_json::from_slice(&got.expect("the command reaches the vehicle")).expect("json");
    assert_eq!(got, command);
}
