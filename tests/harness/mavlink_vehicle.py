#!/usr/bin/env python3
# TEST HARNESS, not flight software. A simulated PX4-like multicopter on the vehicle side of
# MAVLink 2, built on the server plug-ins of MAVSDK (PyPI `mavsdk` 4.x, the ctypes binding of
# the C++ library): MissionRawServer runs the mission-upload protocol, TelemetryServer and
# MavlinkDirectServer encode what the vehicle sends, MavlinkDirectServer receives the commands.
# The Rust process tests start it in place of PX4 SITL.
"""Simulated PX4-like multicopter for the autopilot stage's process tests.

    python3 tests/harness/mavlink_vehicle.py --connect udpout://127.0.0.1:PORT \\
        --home LAT,LON,ALT_AMSL --altitude M --speed M_S --time-scale K \\
        --log FILE.jsonl [--state FILE.json] [--rate HZ] [--battery-s SECONDS]

The vehicle (system 1, component 1) starts armed and airborne, hovering --altitude m above
home in Hold (PX4 AUTO.LOITER). Simulated time runs --time-scale times real time. It flies
an uploaded mission in Mission mode, flies home and hovers there in RTL, and stops where it
is in Hold. It never arms, disarms, takes off or lands: such requests are refused and logged.

Sent, all MAVLink 2 from 1/1: HEARTBEAT, MISSION_CURRENT, HOME_POSITION, SYS_STATUS,
BATTERY_STATUS and EXTENDED_SYS_STATE once a second (HEARTBEAT and MISSION_CURRENT also on
every change), GLOBAL_POSITION_INT and ATTITUDE at --rate, MISSION_ITEM_REACHED per item and
a COMMAND_ACK per handled command; MAVSDK adds what it sends by itself: MISSION_REQUEST_INT
and MISSION_ACK while a mission comes in, a MISSION_CURRENT (seq only) after an upload or a
MISSION_SET_CURRENT, AUTOPILOT_VERSION, PING.

Handled: the mission upload (MISSION_COUNT ... MISSION_ACK), MISSION_CLEAR_ALL and
MISSION_SET_CURRENT; COMMAND_LONG/COMMAND_INT DO_SET_MODE to PX4 AUTO.LOITER / AUTO.MISSION /
AUTO.RTL, NAV_RETURN_TO_LAUNCH and MISSION_START (ACCEPTED); COMPONENT_ARM_DISARM,
NAV_TAKEOFF, NAV_LAND and DO_SET_MODE to any other mode (DENIED). Other commands get what
MAVSDK makes of them: SET_MESSAGE_INTERVAL and REQUEST_MESSAGE are ACCEPTED (the rates stay
as they are), unknown ones get no answer at all.

Events (--log, JSON lines, each with "t" unix seconds and "sim_t" simulated seconds):
start, upload, upload_failed, clear, set_current, mode, reached, rtl_arrived, refused, stop.
--state keeps the vehicle across a restart. SIGTERM or SIGINT logs "stop" and exits 0, and
so does the harness within a second of its parent process going away. "ready" goes to stdout
once the vehicle is publishing.
"""

import argparse
import json
import math
import os
import re
import select
import signal
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass

from mavsdk import ComponentType, Configuration, ConnectionResult, LogLevel, Mavsdk, log_subscribe
from mavsdk.plugins.mavlink_direct_server import MavlinkDirectServer, MavlinkMessage
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult
from mavsdk.plugins.telemetry_server import (
    AngularVelocityBody,
    Battery,
    EulerAngle,
    Heading,
    LandedState,
    Position,
    TelemetryServer,
    VelocityNed,
    VtolState,
)

# --- MAVLink and PX4 numbers -----------------------------------------------------------------

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_ACTIVE = 4
# What PX4 puts in an armed vehicle's base_mode in an AUTO mode: SAFETY_ARMED | STABILIZE_ENABLED
# | GUIDED_ENABLED | AUTO_ENABLED | CUSTOM_MODE_ENABLED.
PX4_AUTO_ARMED_BASE_MODE = 128 | 16 | 8 | 4 | 1
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

PX4_MAIN_MODE_AUTO = 4
# PX4 AUTO sub-modes, by the harness' name for the flight mode.
PX4_AUTO_SUB_MODES = {"hold": 3, "mission": 4, "rtl": 5}
# AUTO sub-modes that would take off or land, which the harness refuses under those names.
PX4_REFUSED_SUB_MODES = {2: "takeoff", 6: "land"}

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2

MAV_FRAMES_AMSL = (0, 5)  # MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT; other frames: above home.

MISSION_STATE_NO_MISSION = 1
MISSION_STATE_NOT_STARTED = 2
MISSION_STATE_ACTIVE = 3
MISSION_STATE_PAUSED = 4
MISSION_STATE_COMPLETE = 5
NO_MISSION_TOTAL = 0xFFFF

# --- the simulation --------------------------------------------------------------------------

EARTH_RADIUS_M = 6_371_000.0
CLIMB_RATE_M_S = 3.0
DEFAULT_ACCEPTANCE_RADIUS_M = 1.0
SLOW_PERIOD_S = 1.0  # real seconds between the once-a-second messages


def offset_m(lat, lon, to_lat, to_lon):
    """North and east metres from (lat, lon) to (to_lat, to_lon), flat earth around lat."""
    north = math.radians(to_lat - lat) * EARTH_RADIUS_M
    east = math.radians(to_lon - lon) * EARTH_RADIUS_M * math.cos(math.radians(lat))
    return north, east


def moved(lat, lon, north, east):
    """(lat, lon) moved by north and east metres; the inverse of offset_m."""
    lat_to = lat + math.degrees(north / EARTH_RADIUS_M)
    lon_to = lon + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat))))
    return lat_to, lon_to


@dataclass
class Item:
    """One mission item as the vehicle flies it."""

    seq: int
    command: int
    param1: float
    param2: float
    lat: float
    lon: float
    rel_alt: float

    @classmethod
    def from_raw(cls, raw, home_alt):
        rel_alt = raw.z - home_alt if raw.frame in MAV_FRAMES_AMSL else raw.z
        return cls(raw.seq, raw.command, raw.param1, raw.param2, raw.x / 1e7, raw.y / 1e7, rel_alt)

    @property
    def radius_m(self):
        return self.param2 if self.param2 > 0 else DEFAULT_ACCEPTANCE_RADIUS_M

    def describe(self):
        """The item as the upload event logs it."""
        if self.command == MAV_CMD_DO_CHANGE_SPEED:
            return {"seq": self.seq, "command": self.command, "speed": self.param2}
        if self.command == MAV_CMD_NAV_WAYPOINT:
            return {"seq": self.seq, "command": self.command, "lat": self.lat, "lon": self.lon,
                    "rel_alt": self.rel_alt, "hold_s": self.param1, "radius_m": self.radius_m}
        return {"seq": self.seq, "command": self.command, "param1": self.param1,
                "param2": self.param2}


class Vehicle:
    """The simulated multicopter: position, flight mode, mission, battery; no MAVLink."""

    def __init__(self, home, lat, lon, rel_alt, speed, battery, battery_s, sim_t, heading):
        self.home = home  # (lat, lon, alt AMSL)
        self.lat, self.lon, self.rel_alt = lat, lon, rel_alt
        self.speed = speed
        self.battery = battery  # remaining fraction, 0..1
        self.battery_s = battery_s
        self.sim_t = sim_t
        self.heading = heading  # degrees, 0..360
        self.velocity = (0.0, 0.0, 0.0)  # north, east, down m/s
        self.mode = "hold"
        self.items = []
        self.index = 0  # the current mission item; len(items) once the mission is done
        self.arrived_at = None  # sim time the current waypoint's acceptance radius was reached
        self.rtl_alt = rel_alt
        self.rtl_done = False

    def set_mode(self, mode):
        """Switch flight mode; return whether it changed."""
        changed = mode != self.mode
        self.mode = mode
        self.arrived_at = None
        if mode == "rtl" and changed:
            self.rtl_alt, self.rtl_done = self.rel_alt, False
        return changed

    def load_mission(self, items):
        """Replace the mission; it starts over at item 0."""
        self.items, self.index, self.arrived_at = items, 0, None

    def set_current(self, seq):
        """Make item seq the current one, if there is such an item."""
        if 0 <= seq < len(self.items):
            self.index, self.arrived_at = seq, None

    def mission_state(self):
        """MISSION_CURRENT's (seq, total, mission_state)."""
        if not self.items:
            return 0, NO_MISSION_TOTAL, MISSION_STATE_NO_MISSION
        total = len(self.items)
        if self.index >= total:
            return total - 1, total, MISSION_STATE_COMPLETE
        if self.mode == "mission":
            return self.index, total, MISSION_STATE_ACTIVE
        return self.index, total, MISSION_STATE_PAUSED if self.index else MISSION_STATE_NOT_STARTED

    def step(self, dt):
        """Advance dt simulated seconds; return the items completed and whether RTL arrived."""
        self.sim_t += dt
        self.battery = max(0.0, self.battery - dt / self.battery_s)
        reached = self._complete_items()
        self._fly(self._target(), dt)
        reached += self._complete_items()
        return reached, self._rtl_arrived()

    def _target(self):
        if self.mode == "rtl":
            return self.home[0], self.home[1], self.rtl_alt
        if self.mode == "mission" and self.index < len(self.items):
            item = self.items[self.index]
            if item.command == MAV_CMD_NAV_WAYPOINT:
                return item.lat, item.lon, item.rel_alt
        return None

    def _fly(self, target, dt):
        """Straight at target at the current speed, climbing or sinking at CLIMB_RATE_M_S."""
        if target is None or dt <= 0:
            self.velocity = (0.0, 0.0, 0.0)
            return
        north, east = offset_m(self.lat, self.lon, target[0], target[1])
        distance = math.hypot(north, east)
        fraction = min(1.0, self.speed * dt / distance) if distance > 0 else 0.0
        self.lat, self.lon = moved(self.lat, self.lon, north * fraction, east * fraction)
        if distance * fraction > 0.01:
            self.heading = math.degrees(math.atan2(east, north)) % 360.0
        climb = max(-CLIMB_RATE_M_S * dt, min(CLIMB_RATE_M_S * dt, target[2] - self.rel_alt))
        self.rel_alt += climb
        self.velocity = (north * fraction / dt, east * fraction / dt, -climb / dt)

    def _distance_to(self, lat, lon, rel_alt):
        north, east = offset_m(self.lat, self.lon, lat, lon)
        return math.sqrt(north * north + east * east + (rel_alt - self.rel_alt) ** 2)

    def _complete_items(self):
        """Complete the items due now: a waypoint once reached and held, anything else at once."""
        done = []
        while self.mode == "mission" and self.index < len(self.items):
            item = self.items[self.index]
            if item.command == MAV_CMD_NAV_WAYPOINT and not self._waypoint_done(item):
                break
            if item.command == MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
                self.speed = item.param2
            done.append(item)
            self.index, self.arrived_at = self.index + 1, None
        return done

    def _waypoint_done(self, item):
        if self._distance_to(item.lat, item.lon, item.rel_alt) > item.radius_m:
            return False
        if self.arrived_at is None:
            self.arrived_at = self.sim_t
        return self.sim_t - self.arrived_at >= item.param1

    def _rtl_arrived(self):
        if self.mode != "rtl" or self.rtl_done:
            return False
        self.rtl_done = self._distance_to(self.home[0], self.home[1], self.rtl_alt) < 0.01
        return self.rtl_done

    def state(self):
        """What the state file keeps."""
        return {"t": time.time(), "sim_t": self.sim_t, "lat": self.lat, "lon": self.lon,
                "rel_alt": self.rel_alt, "mode": self.mode, "speed": self.speed,
                "battery": self.battery, "heading": self.heading}


# --- files -----------------------------------------------------------------------------------


class EventLog:
    """The JSON-lines event log the Rust tests read; one flushed line per event."""

    def __init__(self, path):
        self._file = open(path, "a", encoding="utf-8")
        self._lock = threading.Lock()

    def write(self, sim_t, event, **fields):
        line = json.dumps({"t": round(time.time(), 3), "sim_t": round(sim_t, 3), "event": event,
                           **fields})
        with self._lock:
            self._file.write(line + "\n")
            self._file.flush()

    def close(self):
        self._file.close()


def save_state(path, state):
    """Write the state file atomically: a reader sees the old file or the new one."""
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(state, f)
    os.replace(tmp, path)


def load_state(path):
    """The saved state, or None without a --state file or before the first run wrote it."""
    if path is None or not os.path.exists(path):
        return None
    with open(path, encoding="utf-8") as f:
        return json.load(f)


# --- the MAVLink side ------------------------------------------------------------------------


def is_mavsdk_heartbeat(frame):
    """MAVSDK's own HEARTBEAT from its server component (it always says MAV_AUTOPILOT_GENERIC).

    MAVSDK 4.1 sends that heartbeat on its own, with autopilot GENERIC and system_status
    UNINIT, and has no way to change either, so the link drops it and the harness sends a
    PX4 heartbeat through MavlinkDirectServer instead (autopilot is payload byte 5).
    """
    msgid = frame[7:10] if len(frame) > 15 and frame[0] == 0xFD else None
    return msgid == b"\0\0\0" and frame[15] != MAV_AUTOPILOT_PX4


class UdpOutLink:
    """MAVSDK's raw:// byte stream carried over UDP to host:port, the udpout role.

    A raw connection rather than MAVSDK's own udpout:// so that its GENERIC heartbeat can be
    held back (see is_mavsdk_heartbeat); everything else passes through unchanged. Replies
    are read from the same socket, from whichever address sends them.
    """

    def __init__(self, host, port):
        self._peer = (socket.gethostbyname(host), port)  # resolved once, not per datagram
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    def send(self, frame):
        """Called by MAVSDK's threads with one MAVLink frame to send."""
        if is_mavsdk_heartbeat(frame):
            return
        try:
            self._sock.sendto(frame, self._peer)
        except OSError:
            pass  # a full buffer or a network error drops the frame, as a radio link would

    def pump(self, mavsdk, timeout):
        """Wait up to timeout seconds for datagrams and hand all that came to MAVSDK."""
        if not select.select([self._sock], [], [], timeout)[0]:
            return
        while True:
            try:
                data = self._sock.recv(65535)
            except BlockingIOError:
                return
            except ConnectionError:  # some systems report an earlier send's ICMP error here
                continue
            mavsdk.pass_received_raw_bytes(data)

    def close(self):
        self._sock.close()


def quiet_mavsdk_log(level, message, _file, _line):
    """MAVSDK log filter: warnings and errors only (True suppresses a line)."""
    # Subscribing to the raw bytes before adding the raw:// connection (so that its first
    # heartbeat has somewhere to go) is what this warning is about; it is expected.
    return level < LogLevel.WARN or message.startswith("No raw connection available")


def int_param(fields, name):
    """A command parameter from MAVSDK's JSON as an int; -1 if it is absent or NaN (null)."""
    value = fields.get(name)
    return int(value) if isinstance(value, (int, float)) and math.isfinite(value) else -1


def guarded(handler):
    """A MAVSDK callback that reports its exceptions on stderr (the binding prints to stdout)."""

    def callback(*args):
        try:
            handler(*args)
        except Exception:  # noqa: BLE001 - a callback must not die silently
            traceback.print_exc()

    return callback


class Harness:
    """Couples the Vehicle to MAVSDK's server plug-ins and runs the publish loop."""

    def __init__(self, args, vehicle, log):
        self._args = args
        self._vehicle = vehicle
        self._log = log
        self._lock = threading.Lock()  # the vehicle, between the loop and MAVSDK's callbacks
        self._link = UdpOutLink(args.connect[0], args.connect[1])
        log_subscribe(quiet_mavsdk_log)
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        self._mavsdk.subscribe_raw_bytes_to_be_sent(self._link.send)
        result = self._mavsdk.add_any_connection("raw://")
        if result != ConnectionResult.SUCCESS:
            raise RuntimeError(f"MAVSDK raw connection: {result.name}")
        component = self._mavsdk.server_component()
        self._telemetry = TelemetryServer(component)
        self._mission = MissionRawServer(component)
        self._direct = MavlinkDirectServer(component)
        self._subscribe()

    def _subscribe(self):
        self._mission.subscribe_incoming_mission(guarded(self._on_upload))
        self._mission.subscribe_clear_all(guarded(self._on_clear_all))
        self._direct.subscribe_message("MISSION_SET_CURRENT", guarded(self._on_set_current))
        for command in (MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_MISSION_START,
                        MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND):
            self._direct.subscribe_command(command, guarded(self._on_command))

    # -- the loop --

    def run(self, stop):
        """Simulate and publish at --rate until stop is set or the parent process is gone.

        Returns why it stopped. Without the parent check, a harness whose test process died
        would go on publishing forever, holding the test's pipes open.
        """
        parent = os.getppid()
        period = 1.0 / self._args.rate
        last = next_tick = time.monotonic()
        next_slow = last
        ready = False
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_tick:
                self._tick((now - last) * self._args.time_scale)
                last, next_tick = now, next_tick + period
                if next_tick <= now:  # fell behind: skip the missed ticks
                    next_tick = now + period
                if now >= next_slow:
                    if os.getppid() != parent:
                        return "parent_gone"
                    self._publish_slow()
                    next_slow = now + SLOW_PERIOD_S
                if not ready:
                    print("ready", flush=True)
                    ready = True
            self._link.pump(self._mavsdk, max(0.0, next_tick - time.monotonic()))
        return "signal"

    def close(self):
        self._mavsdk.destroy()
        self._link.close()

    def _tick(self, dt):
        with self._lock:
            vehicle = self._vehicle
            reached, rtl_arrived = vehicle.step(dt)
            for item in reached:
                self._log_reached(item)
            if rtl_arrived:
                self._log_event("rtl_arrived", **self._position())
            position = (vehicle.lat, vehicle.lon, vehicle.rel_alt)
            velocity, heading = vehicle.velocity, vehicle.heading
            state = vehicle.state()
        for item in reached:
            self._send("MISSION_ITEM_REACHED", seq=item.seq)
        if reached:
            self._send_mission_current()
        self._publish_fast(position, velocity, heading)
        if self._args.state:
            save_state(self._args.state, state)

    # -- what the vehicle sends --

    def _send(self, name, **fields):
        self._direct.send_message(MavlinkMessage(name, 0, 0, 0, 0, json.dumps(fields)))

    def _send_heartbeat(self):
        with self._lock:
            mode = self._vehicle.mode
        custom_mode = (PX4_MAIN_MODE_AUTO << 16) | (PX4_AUTO_SUB_MODES[mode] << 24)
        self._send("HEARTBEAT", type=MAV_TYPE_QUADROTOR, autopilot=MAV_AUTOPILOT_PX4,
                   base_mode=PX4_AUTO_ARMED_BASE_MODE, custom_mode=custom_mode,
                   system_status=MAV_STATE_ACTIVE, mavlink_version=3)

    def _send_mission_current(self):
        with self._lock:
            seq, total, state = self._vehicle.mission_state()
            in_mission = self._vehicle.mode == "mission"
        self._send("MISSION_CURRENT", seq=seq, total=total, mission_state=state,
                   mission_mode=1 if in_mission else 2)

    def _publish_fast(self, position, velocity, heading):
        lat, lon, rel_alt = position
        amsl = self._args.home[2] + rel_alt
        self._telemetry.publish_position(Position(lat, lon, amsl, rel_alt),
                                         VelocityNed(*velocity), Heading(heading))
        yaw = (heading + 180.0) % 360.0 - 180.0
        self._telemetry.publish_attitude(EulerAngle(0.0, 0.0, yaw, 0),
                                         AngularVelocityBody(0.0, 0.0, 0.0))

    def _publish_slow(self):
        self._send_heartbeat()
        self._send_mission_current()
        home_lat, home_lon, home_alt = self._args.home
        self._telemetry.publish_home(Position(home_lat, home_lon, home_alt, 0.0))
        with self._lock:
            remaining = self._vehicle.battery
        # A 4S pack, 16.8 V full. MAVSDK multiplies remaining_percent by 100 into the
        # messages' battery_remaining (%), so despite its name it takes the 0..1 fraction.
        battery = Battery(14.0 + 2.8 * remaining, remaining)
        self._telemetry.publish_sys_status(battery, True, True, True, True, True)
        self._telemetry.publish_battery(battery)
        self._telemetry.publish_extended_sys_state(VtolState.UNDEFINED, LandedState.IN_AIR)

    # -- what the vehicle receives (MAVSDK's callback thread) --

    def _on_upload(self, result, plan, _user_data):
        if result != MissionRawServerResult.SUCCESS:
            with self._lock:
                self._log_event("upload_failed", result=result.name)
            return
        items = [Item.from_raw(raw, self._args.home[2]) for raw in plan.mission_items]
        with self._lock:
            self._vehicle.load_mission(items)
            self._log_event("upload", items=[item.describe() for item in items])
        self._send_mission_current()

    def _on_clear_all(self, _mission_type, _user_data):
        with self._lock:
            self._vehicle.load_mission([])
            self._log_event("clear")
        self._send_mission_current()

    def _on_set_current(self, message, _user_data):
        seq = json.loads(message.fields_json)["seq"]
        with self._lock:
            self._vehicle.set_current(seq)
            self._log_event("set_current", seq=seq)
        self._send_mission_current()

    def _on_command(self, message, _user_data):
        fields = json.loads(message.fields_json)
        command = fields["command"]
        with self._lock:
            mode_before = self._vehicle.mode
            result = self._apply_command(command, fields)
            mode_changed = self._vehicle.mode != mode_before
        self._direct.send_message(MavlinkMessage(
            "COMMAND_ACK", 0, 0, message.system_id, message.component_id,
            json.dumps({"command": command, "result": result})))
        if mode_changed or command == MAV_CMD_MISSION_START:
            self._send_heartbeat()
            self._send_mission_current()

    def _apply_command(self, command, fields):
        """Act on a command (the lock held); return the MAV_RESULT to ack it with."""
        param1, param2, param3 = (int_param(fields, f"param{i}") for i in (1, 2, 3))
        if command == MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(param1, param2, param3)
        if command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._change_mode("rtl", "rtl_command")
        if command == MAV_CMD_MISSION_START:
            self._vehicle.set_current(param1)
            return self._change_mode("mission", "mission_start")
        if command == MAV_CMD_COMPONENT_ARM_DISARM:
            return self._refuse("arm" if param1 == 1 else "disarm", command=command)
        return self._refuse("takeoff" if command == MAV_CMD_NAV_TAKEOFF else "land",
                            command=command)

    def _do_set_mode(self, base_mode, main_mode, sub_mode):
        custom = base_mode >= 0 and base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if custom and main_mode == PX4_MAIN_MODE_AUTO:
            for mode, sub in PX4_AUTO_SUB_MODES.items():
                if sub == sub_mode:
                    return self._change_mode(mode, "do_set_mode")
        what = "mode"
        if main_mode == PX4_MAIN_MODE_AUTO:
            what = PX4_REFUSED_SUB_MODES.get(sub_mode, "mode")
        return self._refuse(what, command=MAV_CMD_DO_SET_MODE, base_mode=base_mode,
                            main_mode=main_mode, sub_mode=sub_mode)

    def _change_mode(self, mode, via):
        changed = self._vehicle.set_mode(mode)
        self._log_event("mode", mode=mode, via=via, changed=changed)
        return MAV_RESULT_ACCEPTED

    def _refuse(self, what, **fields):
        self._log_event("refused", what=what, **fields)
        return MAV_RESULT_DENIED

    # -- the event log (the lock held) --

    def _position(self):
        vehicle = self._vehicle
        return {"lat": round(vehicle.lat, 8), "lon": round(vehicle.lon, 8),
                "rel_alt": round(vehicle.rel_alt, 3)}

    def _log_event(self, event, **fields):
        self._log.write(self._vehicle.sim_t, event, **fields)

    def _log_reached(self, item):
        where = self._position() if item.command == MAV_CMD_NAV_WAYPOINT else {}
        self._log_event("reached", seq=item.seq, command=item.command, **where)


# --- start-up --------------------------------------------------------------------------------


def udpout_url(text):
    """--connect: udpout://HOST:PORT, as (host, port)."""
    match = re.fullmatch(r"udpout://([^:/]+):(\d+)", text)
    if not match:
        raise argparse.ArgumentTypeError(f"expected udpout://HOST:PORT, got {text!r}")
    return match.group(1), int(match.group(2))


def home_triple(text):
    """--home: LAT,LON,ALT_AMSL, as three floats."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT_AMSL, got {text!r}")
    return tuple(float(part) for part in parts)


def positive(text):
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", type=udpout_url, required=True,
                        help="udpout://HOST:PORT where the companion listens")
    parser.add_argument("--home", type=home_triple, required=True, help="LAT,LON,ALT_AMSL")
    parser.add_argument("--altitude", type=float, required=True,
                        help="starting height above home, m")
    parser.add_argument("--speed", type=positive, required=True,
                        help="horizontal speed until a DO_CHANGE_SPEED, m/s")
    parser.add_argument("--time-scale", type=positive, required=True,
                        help="simulated seconds per real second")
    parser.add_argument("--log", required=True, help="JSON-lines event log (appended to)")
    parser.add_argument("--state", help="state file, resumed from if it exists")
    parser.add_argument("--rate", type=positive, default=20.0,
                        help="position publish rate, Hz (default 20)")
    parser.add_argument("--battery-s", type=positive, default=3600.0,
                        help="simulated seconds from full to empty (default 3600)")
    return parser.parse_args(argv)


def make_vehicle(args, saved):
    """The vehicle at home and --altitude, or where the state file left it.

    A restart resumes position, battery and the simulated clock, but comes up in Hold with no
    mission and the --speed cruise speed. (A rebooted PX4 would keep its mission in storage;
    the harness drops it on purpose so that the companion has to upload it again.)
    """
    home = args.home
    if saved is None:
        return Vehicle(home, home[0], home[1], args.altitude, args.speed, 1.0, args.battery_s,
                       0.0, 0.0)
    return Vehicle(home, saved["lat"], saved["lon"], saved["rel_alt"], args.speed,
                   saved["battery"], args.battery_s, saved["sim_t"], saved["heading"])


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    saved = load_state(args.state)
    vehicle = make_vehicle(args, saved)
    log = EventLog(args.log)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    harness = Harness(args, vehicle, log)
    log.write(vehicle.sim_t, "start", resumed=saved is not None, lat=vehicle.lat,
              lon=vehicle.lon, rel_alt=vehicle.rel_alt, mode=vehicle.mode,
              battery=vehicle.battery, speed=vehicle.speed)
    reason = "error"
    try:
        reason = harness.run(stop)
    finally:
        harness.close()  # first, so that no MAVSDK callback comes after the log is closed
        log.write(vehicle.sim_t, "stop", reason=reason)
        log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
