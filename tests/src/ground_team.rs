//! A ground station for the process tests: the ground crate's own [`GroundLink`] and
//! [`Fleet`], pumped by the test, with a ground team that answers alerts like the simulated
//! one (confirm the target's cell, reject every other), so that a mission answered over zenoh
//! can be compared with the same mission answered in process.

use ground::fleet::{Fleet, GroundEvent};
use ground::link::{GroundLink, GroundSettings};
use groundlink::wire::{AlertMsg, CommandKind, CommandMsg, MissionState, ReplyMsg};
use std::time::{Duration, Instant};
use testkit::mission::{Mission, Stage, Telemetry};

/// Makes test mission `m` answered by a ground station: `planner.ground = "remote"` with
/// `verdict_wait_ms`, a `[telemetry]` section listening on `tcp/127.0.0.1:<port>` under
/// `prefix`, and its telemetry stage.
pub fn remote_ground(m: &mut Mission, port: u16, prefix: &str, verdict_wait_ms: u64) {
    m.planner.ground = Some("remote".into());
    m.planner.verdict_wait_ms = Some(verdict_wait_ms);
    m.telemetry = Some(Telemetry {
        connect: Vec::new(),
        prefix: Some(prefix.into()),
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        map_rate_hz: Some(20.0),
        tls: None,
    });
    m.set_stage(Stage {
        backoff_ms: Some(20),
        ..Stage::new("telemetry", crate::bin_dir().join("telemetry-stage"))
    });
}

/// A test's ground station.
pub struct TestGround {
    /// The zenoh side.
    pub link: GroundLink,
    /// What it knows.
    pub fleet: Fleet,
    /// Every event received, in order.
    pub events: Vec<GroundEvent>,
    last_catch_up: Option<Instant>,
}

impl TestGround {
    /// Connects to a vehicle listening on `port` under `prefix`.
    pub fn connect(port: u16, prefix: &str) -> TestGround {
        let link = GroundLink::open(&GroundSettings {
            mode: "peer".into(),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            prefix: prefix.into(),
            ..GroundSettings::default()
        })
        .expect("ground session");
        TestGround {
            link,
            fleet: Fleet::new("test-ground"),
            events: Vec::new(),
            last_catch_up: None,
        }
    }

    /// Receives for about `timeout`, applies what came, and catches up a vehicle that needs
    /// it (at most once a second).
    pub fn pump(&mut self, vehicle: &str, timeout: Duration) {
        for e in self.link.events(timeout).into_iter().flatten() {
            if let GroundEvent::Stage {
                stage, alive: true, ..
            } = &e
            {
                if stage == "telemetry" {
                    self.fleet.vehicle_mut(vehicle).needs_catch_up = true;
                }
            }
            let _ = self.fleet.apply(&e);
            self.events.push(e);
        }
        let due = self
            .fleet
            .vehicles
            .get(vehicle)
            .is_none_or(|v| v.needs_catch_up);
        if due
            && self
                .last_catch_up
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            self.last_catch_up = Some(Instant::now());
            if let Ok(c) = self.link.catch_up(vehicle, Duration::from_secs(2)) {
                let e = GroundEvent::CatchUp(c);
                self.fleet.apply(&e).expect("catch-up applies");
                self.events.push(e);
            }
        }
    }

    /// The vehicle's open alerts now.
    pub fn open_alerts(&self, vehicle: &str) -> Vec<AlertMsg> {
        self.fleet
            .vehicles
            .get(vehicle)
            .map(|v| v.open_alerts().cloned().collect())
            .unwrap_or_default()
    }

    /// Sends a new command (resent by [`TestGround::resend`] until answered).
    pub fn command(
        &mut self,
        vehicle: &str,
        kind: CommandKind,
        alert: Option<(u64, u32)>,
    ) -> CommandMsg {
        let c = self.fleet.command(vehicle, kind, alert, None);
        self.link.send(vehicle, &c).expect("send");
        c
    }

    /// Sends the pending commands again.
    pub fn resend(&mut self) {
        for p in self.fleet.to_resend(Duration::from_secs(60)) {
            self.link.send(&p.vehicle, &p.command).expect("resend");
        }
    }

    /// The reply to command `id`, if received.
    pub fn reply(&self, id: u64) -> Option<&ReplyMsg> {
        self.events.iter().rev().find_map(|e| match e {
            GroundEvent::Reply(r) if r.id == id => Some(r),
            _ => None,
        })
    }

    /// The mission state the ground last heard.
    pub fn state(&self, vehicle: &str) -> Option<MissionState> {
        self.fleet
            .vehicles
            .get(vehicle)?
            .status
            .as_ref()
            .map(|s| s.state)
    }
}
