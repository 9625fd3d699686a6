//! The MAVLink conversations the stage holds with the autopilot, as state machines that take
//! what arrives and the time and say what to send: a mission upload (MAVLink's mission
//! protocol: MISSION_COUNT, MISSION_REQUEST_INT, MISSION_ITEM_INT, MISSION_ACK) and a command
//! with its acknowledgement (COMMAND_LONG, COMMAND_ACK). No I/O here: the node sends what they
//! return, so every answer, timeout and retry is testable without a socket.

use mavlink::dialects::common::{
    COMMAND_LONG_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MavAutopilot, MavCmd, MavFrame,
    MavMessage, MavMissionResult, MavMissionType, MavModeFlag, MavResult,
};
use std::time::{Duration, Instant};

/// Which system and component the stage talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    /// The autopilot's system id.
    pub system: u8,
    /// The autopilot's component id.
    pub component: u8,
}

/// How long to wait for each answer, and how often to ask again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetryPolicy {
    /// Time to wait for an answer before sending again.
    pub timeout: Duration,
    /// Sends after the first before the exchange fails.
    pub retries: u32,
}

/// Where an exchange stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Waiting for an answer.
    Pending,
    /// The autopilot accepted.
    Accepted,
    /// It refused, or did not answer after every retry; the reason, for the log.
    Failed(String),
}

/// The last message sent, when, and how many times.
#[derive(Debug, Clone)]
struct Resend {
    message: MavMessage,
    at: Instant,
    sends: u32,
}

impl Resend {
    fn new(message: MavMessage, now: Instant) -> Resend {
        Resend {
            message,
            at: now,
            sends: 1,
        }
    }

    /// The message again when its answer is overdue; `Err` once every retry is spent.
    fn poll(&mut self, policy: RetryPolicy, now: Instant) -> Result<Option<MavMessage>, ()> {
        if now.duration_since(self.at) < policy.timeout {
            return Ok(None);
        }
        if self.sends > policy.retries {
            return Err(());
        }
        self.sends += 1;
        self.at = now;
        Ok(Some(self.message.clone()))
    }
}

/// The two items that fly the vehicle to one of the planner's waypoints: the cruise speed
/// (MAV_CMD_DO_CHANGE_SPEED), then the waypoint itself (MAV_CMD_NAV_WAYPOINT, altitude above
/// the launch point, hold = the photo's hover time, the acceptance radius).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    /// WGS84 latitude, degrees.
    pub lat_deg: f64,
    /// WGS84 longitude, degrees.
    pub lon_deg: f64,
    /// Height above the launch point, metres.
    pub altitude_m: f64,
    /// Ground speed, m/s.
    pub speed_mps: f64,
    /// Hover at the waypoint before it counts as reached, seconds.
    pub hold_s: f64,
    /// Reached within this horizontal distance, metres.
    pub radius_m: f64,
}

/// Sequence of the waypoint item in [`Leg::items`]: its MISSION_ITEM_REACHED is the arrival.
pub const WAYPOINT_ITEM: u16 = 1;

impl Leg {
    /// The mission items of this leg, for `target`.
    pub fn items(&self, target: Target) -> Vec<MISSION_ITEM_INT_DATA> {
        let item = |seq: u16, command, frame, params: [f32; 4], x: i32, y: i32, z: f32| {
            MISSION_ITEM_INT_DATA {
                param1: params[0],
                param2: params[1],
                param3: params[2],
                param4: params[3],
                x,
                y,
                z,
                seq,
                command,
                target_system: target.system,
                target_component: target.component,
                frame,
                current: u8::from(seq == 0),
                autocontinue: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }
        };
        // DO_CHANGE_SPEED: type 1 (ground speed), the speed, throttle -1 (unchanged).
        let speed = item(
            0,
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            MavFrame::MAV_FRAME_MISSION,
            [1.0, self.speed_mps as f32, -1.0, 0.0],
            0,
            0,
            0.0,
        );
        // NAV_WAYPOINT: hold, acceptance radius, pass radius 0, yaw NaN (the autopilot's own).
        let waypoint = item(
            WAYPOINT_ITEM,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            [self.hold_s as f32, self.radius_m as f32, 0.0, f32::NAN],
            degrees_e7(self.lat_deg),
            degrees_e7(self.lon_deg),
            self.altitude_m as f32,
        );
        vec![speed, waypoint]
    }
}

/// Degrees as MAVLink's integer 1e-7 degrees (rounded; the callers' angles are in range).
pub fn degrees_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

/// Uploading a mission, item by item as the autopilot asks for them.
#[derive(Debug)]
pub struct MissionUpload {
    target: Target,
    items: Vec<MISSION_ITEM_INT_DATA>,
    policy: RetryPolicy,
    resend: Resend,
    outcome: Outcome,
}

impl MissionUpload {
    /// Starts uploading `items`: returns the exchange and its first message (MISSION_COUNT).
    pub fn start(
        target: Target,
        items: Vec<MISSION_ITEM_INT_DATA>,
        policy: RetryPolicy,
        now: Instant,
    ) -> (MissionUpload, MavMessage) {
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: target.system,
            target_component: target.component,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        });
        let upload = MissionUpload {
            target,
            items,
            policy,
            resend: Resend::new(count.clone(), now),
            outcome: Outcome::Pending,
        };
        (upload, count)
    }

    /// Where the upload stands.
    pub fn outcome(&self) -> &Outcome {
        &self.outcome
    }

    /// Answers a request for an item, or ends the upload on its acknowledgement; returns what
    /// to send. Messages of other conversations are ignored.
    pub fn on_message(&mut self, message: &MavMessage, now: Instant) -> Option<MavMessage> {
        if self.outcome != Outcome::Pending {
            return None;
        }
        let requested = match message {
            MavMessage::MISSION_REQUEST_INT(r) if self.is_mission(r.mission_type) => r.seq,
            #[allow(deprecated)] // MAVLink 1's request, answered with the INT item as it asks
            MavMessage::MISSION_REQUEST(r) if self.is_mission(r.mission_type) => r.seq,
            MavMessage::MISSION_ACK(a) if self.is_mission(a.mission_type) => {
                self.outcome = match a.mavtype {
                    MavMissionResult::MAV_MISSION_ACCEPTED => Outcome::Accepted,
                    other => {
                        Outcome::Failed(format!("the autopilot refused the mission: {other:?}"))
                    }
                };
                return None;
            }
            _ => return None,
        };
        let Some(item) = self.items.get(usize::from(requested)) else {
            self.outcome = Outcome::Failed(format!(
                "the autopilot asked for item {requested} of {}",
                self.items.len()
            ));
            return None;
        };
        let reply = MavMessage::MISSION_ITEM_INT(item.clone());
        self.resend = Resend::new(reply.clone(), now);
        Some(reply)
    }

    /// The last message again when its answer is overdue; fails the upload once every retry
    /// is spent.
    pub fn poll(&mut self, now: Instant) -> Option<MavMessage> {
        if self.outcome != Outcome::Pending {
            return None;
        }
        match self.resend.poll(self.policy, now) {
            Ok(again) => again,
            Err(()) => {
                self.outcome = Outcome::Failed(format!(
                    "no answer to the mission upload after {} sends of {} ms",
                    self.resend.sends,
                    self.policy.timeout.as_millis()
                ));
                None
            }
        }
    }

    fn is_mission(&self, t: MavMissionType) -> bool {
        let _ = self.target;
        t == MavMissionType::MAV_MISSION_TYPE_MISSION
    }
}

/// A flight mode the stage asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// Fly the uploaded mission.
    Mission,
    /// Hold position (PX4 AUTO.LOITER, ArduPilot LOITER).
    Hold,
    /// Return to the launch point (the autopilot's RTL).
    ReturnHome,
}

/// The command that switches `autopilot` to `mode`: MAV_CMD_DO_SET_MODE with the autopilot's
/// own custom mode for PX4 (main mode AUTO, sub mode MISSION / LOITER / RTL) and ArduPilot
/// (copter modes AUTO 3, LOITER 5, RTL 6); for any other autopilot the generic commands
/// (MAV_CMD_MISSION_START, MAV_CMD_DO_PAUSE_CONTINUE, MAV_CMD_NAV_RETURN_TO_LAUNCH).
pub fn mode_command(
    autopilot: MavAutopilot,
    mode: FlightMode,
    target: Target,
) -> COMMAND_LONG_DATA {
    let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
    let (command, params) = match autopilot {
        MavAutopilot::MAV_AUTOPILOT_PX4 => {
            let sub = match mode {
                FlightMode::Mission => 4.0,
                FlightMode::Hold => 3.0,
                FlightMode::ReturnHome => 5.0,
            };
            (MavCmd::MAV_CMD_DO_SET_MODE, [custom, 4.0, sub])
        }
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => {
            let number = match mode {
                FlightMode::Mission => 3.0,
                FlightMode::Hold => 5.0,
                FlightMode::ReturnHome => 6.0,
            };
            (MavCmd::MAV_CMD_DO_SET_MODE, [custom, number, 0.0])
        }
        _ => match mode {
            FlightMode::Mission => (MavCmd::MAV_CMD_MISSION_START, [0.0, 0.0, 0.0]),
            FlightMode::Hold => (MavCmd::MAV_CMD_DO_PAUSE_CONTINUE, [0.0, 0.0, 0.0]),
            FlightMode::ReturnHome => (MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0, 0.0, 0.0]),
        },
    };
    COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        command,
        target_system: target.system,
        target_component: target.component,
        ..Default::default()
    }
}

/// A command waiting for its COMMAND_ACK.
#[derive(Debug)]
pub struct CommandRequest {
    command: COMMAND_LONG_DATA,
    policy: RetryPolicy,
    resend: Resend,
    outcome: Outcome,
}

impl CommandRequest {
    /// Sends `command`: returns the exchange and its first message.
    pub fn start(
        command: COMMAND_LONG_DATA,
        policy: RetryPolicy,
        now: Instant,
    ) -> (CommandRequest, MavMessage) {
        let message = MavMessage::COMMAND_LONG(command.clone());
        let request = CommandRequest {
            command,
            policy,
            resend: Resend::new(message.clone(), now),
            outcome: Outcome::Pending,
        };
        (request, message)
    }

    /// Where the command stands.
    pub fn outcome(&self) -> &Outcome {
        &self.outcome
    }

    /// Takes the command's acknowledgement; an IN_PROGRESS answer restarts the wait.
    pub fn on_message(&mut self, message: &MavMessage, now: Instant) {
        let MavMessage::COMMAND_ACK(ack) = message else {
            return;
        };
        if self.outcome != Outcome::Pending || ack.command != self.command.command {
            return;
        }
        self.outcome = match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => Outcome::Accepted,
            MavResult::MAV_RESULT_IN_PROGRESS => {
                self.resend.at = now;
                Outcome::Pending
            }
            other => Outcome::Failed(format!(
                "the autopilot answered {:?} with {other:?}",
                self.command.command
            )),
        };
    }

    /// The command again, with its confirmation count raised as MAVLink asks, when its
    /// acknowledgement is overdue; fails it once every retry is spent.
    pub fn poll(&mut self, now: Instant) -> Option<MavMessage> {
        if self.outcome != Outcome::Pending {
            return None;
        }
        match self.resend.poll(self.policy, now) {
            Ok(Some(_)) => {
                self.command.confirmation = self.command.confirmation.saturating_add(1);
                let again = MavMessage::COMMAND_LONG(self.command.clone());
                self.resend.message = again.clone();
                Some(again)
            }
            Ok(None) => None,
            Err(()) => {
                self.outcome = Outcome::Failed(format!(
                    "no answer to {:?} after {} sends of {} ms",
                    self.command.command,
                    self.resend.sends,
                    self.policy.timeout.as_millis()
                ));
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{COMMAND_ACK_DATA, MISSION_ACK_DATA, MISSION_REQUEST_INT_DATA};

    const TARGET: Target = Target {
        system: 1,
        component: 1,
    };
    const POLICY: RetryPolicy = RetryPolicy {
        timeout: Duration::from_millis(100),
        retries: 2,
    };

    fn leg() -> Leg {
        Leg {
            lat_deg: 47.123_456_7,
            lon_deg: 8.5,
            altitude_m: 60.0,
            speed_mps: 12.0,
            hold_s: 2.0,
            radius_m: 3.0,
        }
    }

    fn request(seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 191,
            target_component: 191,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        })
    }

    fn ack(result: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            mavtype: result,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        })
    }

    #[test]
    fn a_leg_is_a_speed_item_then_a_waypoint_in_1e7_degrees() {
        let items = leg().items(TARGET);
        assert_eq!(items.len(), 2);
        assert_eq!(items[0].command, MavCmd::MAV_CMD_DO_CHANGE_SPEED);
        assert_eq!(items[0].param2, 12.0);
        let w = &items[usize::from(WAYPOINT_ITEM)];
        assert_eq!(w.command, MavCmd::MAV_CMD_NAV_WAYPOINT);
        assert_eq!((w.x, w.y, w.z), (471_234_567, 85_000_000, 60.0));
        assert_eq!((w.param1, w.param2), (2.0, 3.0));
        assert_eq!(w.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
    }

    #[test]
    fn an_upload_answers_each_request_and_ends_on_the_acknowledgement() {
        let t0 = Instant::now();
        let (mut up, first) = MissionUpload::start(TARGET, leg().items(TARGET), POLICY, t0);
        assert!(matches!(first, MavMessage::MISSION_COUNT(ref c) if c.count == 2));
        for seq in 0..2 {
            let sent = up.on_message(&request(seq), t0).expect("an item");
            assert!(matches!(sent, MavMessage::MISSION_ITEM_INT(ref i) if i.seq == seq));
        }
        assert_eq!(up.outcome(), &Outcome::Pending);
        up.on_message(&ack(MavMissionResult::MAV_MISSION_ACCEPTED), t0);
        assert_eq!(up.outcome(), &Outcome::Accepted);
    }

    #[test]
    fn an_unanswered_upload_is_sent_again_then_fails() {
        let t0 = Instant::now();
        let (mut up, _) = MissionUpload::start(TARGET, leg().items(TARGET), POLICY, t0);
        assert!(
            up.poll(t0 + Duration::from_millis(50)).is_none(),
            "not yet due"
        );
        let later = |ms| t0 + Duration::from_millis(ms);
        assert!(matches!(
            up.poll(later(100)),
            Some(MavMessage::MISSION_COUNT(_))
        ));
        assert!(matches!(
            up.poll(later(200)),
            Some(MavMessage::MISSION_COUNT(_))
        ));
        assert!(up.poll(later(300)).is_none());
        assert!(matches!(up.outcome(), Outcome::Failed(r) if r.contains("3 sends")));
    }

    #[test]
    fn a_refused_mission_or_a_request_past_the_end_fails_the_upload() {
        let t0 = Instant::now();
        let (mut up, _) = MissionUpload::start(TARGET, leg().items(TARGET), POLICY, t0);
        up.on_message(&ack(MavMissionResult::MAV_MISSION_NO_SPACE), t0);
        assert!(matches!(up.outcome(), Outcome::Failed(r) if r.contains("NO_SPACE")));
        let (mut up, _) = MissionUpload::start(TARGET, leg().items(TARGET), POLICY, t0);
        assert!(up.on_message(&request(5), t0).is_none());
        assert!(matches!(up.outcome(), Outcome::Failed(r) if r.contains("item 5 of 2")));
    }

    #[test]
    fn modes_use_each_autopilots_own_numbers() {
        let px4 = mode_command(MavAutopilot::MAV_AUTOPILOT_PX4, FlightMode::Hold, TARGET);
        assert_eq!(px4.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((px4.param1, px4.param2, px4.param3), (1.0, 4.0, 3.0));
        let apm = mode_command(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            FlightMode::ReturnHome,
            TARGET,
        );
        assert_eq!((apm.param1, apm.param2), (1.0, 6.0));
        let other = mode_command(
            MavAutopilot::MAV_AUTOPILOT_GENERIC,
            FlightMode::ReturnHome,
            TARGET,
        );
        assert_eq!(other.command, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH);
    }

    #[test]
    fn a_command_is_resent_with_a_rising_confirmation_until_acknowledged() {
        let t0 = Instant::now();
        let cmd = mode_command(MavAutopilot::MAV_AUTOPILOT_PX4, FlightMode::Mission, TARGET);
        let (mut req, _) = CommandRequest::start(cmd, POLICY, t0);
        let again = req.poll(t0 + Duration::from_millis(100)).expect("resent");
        assert!(matches!(again, MavMessage::COMMAND_LONG(ref c) if c.confirmation == 1));
        let answer = |result| {
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                result,
                ..Default::default()
            })
        };
        req.on_message(&answer(MavResult::MAV_RESULT_IN_PROGRESS), t0);
        assert_eq!(req.outcome(), &Outcome::Pending);
        req.on_message(&answer(MavResult::MAV_RESULT_ACCEPTED), t0);
        assert_eq!(req.outcome(), &Outcome::Accepted);
        let (mut denied, _) = CommandRequest::start(cmd_of(), POLICY, t0);
        denied.on_message(&answer(MavResult::MAV_RESULT_DENIED), t0);
        assert!(matches!(denied.outcome(), Outcome::Failed(r) if r.contains("DENIED")));
    }

    fn cmd_of() -> COMMAND_LONG_DATA {
        mode_command(MavAutopilot::MAV_AUTOPILOT_PX4, FlightMode::Hold, TARGET)
    }
}
