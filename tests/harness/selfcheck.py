#!/usr/bin/env python3
# Self-check of the test harness mavlink_vehicle.py; run by hand, not by CI.
"""Self-check of mavlink_vehicle.py, the simulated PX4-like vehicle.

    python3 tests/harness/selfcheck.py [--keep DIR]

1. Wire: a plain UDP socket stands where the companion listens and checks what arrives:
   MAVLink 2 frames from system 1 component 1, the HEARTBEAT and GLOBAL_POSITION_INT
   contents, the publish rate; it also times the start-up to "ready", the idle CPU use and
   the exit on SIGTERM.
2. Protocol: MAVSDK's client side (a companion-computer Mavsdk on udpin://) uploads a
   DO_CHANGE_SPEED + NAV_WAYPOINT mission with MissionRaw and flies it with the exact
   COMMAND_LONG DO_SET_MODE the Rust autopilot stage sends (MavlinkDirect), sets the current
   item and clears the mission, switches to Hold and RTL, tries MISSION_START,
   NAV_RETURN_TO_LAUNCH, arming, take-off and landing, then kills the harness with SIGKILL
   and checks that a restart on the same state file resumes where it was.

Exits 0 when every check passes.
"""

import argparse
import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter

from mavsdk import ComponentType, Configuration, LogLevel, Mavsdk, log_subscribe
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw

HARNESS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "mavlink_vehicle.py")
HOME = (47.397742, 8.545594, 488.0)
ALTITUDE = 30.0
TIME_SCALE = 50.0
PX4_HOLD, PX4_MISSION, PX4_RTL = (4 << 16 | sub << 24 for sub in (3, 4, 5))
MESSAGE_NAMES = {0: "HEARTBEAT", 1: "SYS_STATUS", 4: "PING", 30: "ATTITUDE",
                 33: "GLOBAL_POSITION_INT", 42: "MISSION_CURRENT", 77: "COMMAND_ACK",
                 147: "BATTERY_STATUS", 148: "AUTOPILOT_VERSION", 242: "HOME_POSITION",
                 245: "EXTENDED_SYS_STATE"}

failures = []


def check(ok, what, detail=""):
    print(f"{'PASS' if ok else 'FAIL'} {what}{': ' + str(detail) if detail != '' else ''}",
          flush=True)
    if not ok:
        failures.append(what)
    return ok


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def metres(lat, lon, lat2, lon2):
    north = math.radians(lat2 - lat) * 6_371_000.0
    east = math.radians(lon2 - lon) * 6_371_000.0 * math.cos(math.radians(lat))
    return math.hypot(north, east)


def start_harness(port, workdir):
    """Start the harness; return it and the seconds it took to print "ready"."""
    started = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, HARNESS, "--connect", f"udpout://127.0.0.1:{port}",
         "--home", ",".join(map(str, HOME)), "--altitude", str(ALTITUDE), "--speed", "5",
         "--time-scale", str(TIME_SCALE), "--log", os.path.join(workdir, "events.jsonl"),
         "--state", os.path.join(workdir, "state.json")],
        stdout=subprocess.PIPE, text=True)
    if not select.select([proc.stdout], [], [], 10.0)[0]:
        proc.kill()
        raise RuntimeError("the harness printed nothing in 10 s")
    line = proc.stdout.readline().strip()
    if line != "ready":
        raise RuntimeError(f"the harness printed {line!r}, not 'ready'")
    return proc, time.monotonic() - started


def stop_harness(proc, log):
    mark = log.mark()
    started = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(5.0)
    took = time.monotonic() - started
    check(rc == 0 and took < 1.0, "SIGTERM: exit 0 within 1 s", f"rc {rc} in {took:.3f} s")
    stop = log.wait(lambda e: e["event"] == "stop", 1.0, mark)
    check(stop is not None and stop["reason"] == "signal", "log: stop event", stop)


class EventLog:
    """Follows the harness' JSON-lines log."""

    def __init__(self, path):
        self._path = path
        self._offset = 0
        self.events = []

    def _read(self):
        if not os.path.exists(self._path):
            return
        with open(self._path, encoding="utf-8") as f:
            f.seek(self._offset)
            for line in f:
                if line.endswith("\n"):
                    self.events.append(json.loads(line))
                    self._offset += len(line.encode())

    def mark(self):
        """How many events are logged so far."""
        self._read()
        return len(self.events)

    def since(self, mark, event):
        """The events of one kind logged after mark."""
        self._read()
        return [e for e in self.events[mark:] if e["event"] == event]

    def wait(self, predicate, timeout, since=0):
        """The first event at index >= since that matches, waiting up to timeout s."""
        deadline = time.monotonic() + timeout
        while True:
            self._read()
            for event in self.events[since:]:
                if predicate(event):
                    return event
            if time.monotonic() > deadline:
                return None
            time.sleep(0.02)


# --- 1. the wire -----------------------------------------------------------------------------


def frames(datagram):
    """(magic, msgid, sysid, compid, payload) for each MAVLink frame in a datagram."""
    i = 0
    while i + 8 <= len(datagram):
        magic = datagram[i]
        if magic == 0xFD:
            length, incompat = datagram[i + 1], datagram[i + 2]
            msgid = int.from_bytes(datagram[i + 7:i + 10], "little")
            yield magic, msgid, datagram[i + 5], datagram[i + 6], datagram[i + 10:i + 10 + length]
            i += 12 + length + (13 if incompat & 1 else 0)
        elif magic == 0xFE:
            length = datagram[i + 1]
            payload = datagram[i + 6:i + 6 + length]
            yield magic, datagram[i + 5], datagram[i + 3], datagram[i + 4], payload
            i += 8 + length
        else:
            yield magic, None, None, None, b""
            return


def unpack(fmt, payload):
    """struct.unpack of a MAVLink 2 payload, whose trailing zero bytes are cut off."""
    size = struct.calcsize(fmt)
    return struct.unpack(fmt, payload[:size].ljust(size, b"\0"))


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def check_wire(workdir):
    print("== 1. wire (raw UDP listener)")
    port = free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.2)
    proc, startup = start_harness(port, workdir)
    check(startup < 2.0, "start-up to 'ready'", f"{startup * 1000:.0f} ms")
    log = EventLog(os.path.join(workdir, "events.jsonl"))

    seen, magics, sources, latest = Counter(), set(), set(), {}
    cpu_before, listen_from = cpu_seconds(proc.pid), time.monotonic()
    while time.monotonic() - listen_from < 10.0:
        try:
            datagram = sock.recv(4096)
        except socket.timeout:
            continue
        for magic, msgid, sysid, compid, payload in frames(datagram):
            magics.add(magic)
            sources.add((sysid, compid))
            seen[msgid] += 1
            latest[msgid] = payload
    listened = time.monotonic() - listen_from
    cpu = (cpu_seconds(proc.pid) - cpu_before) / listened * 100.0
    rss = subprocess.run(["ps", "-o", "rss=,%cpu=", "-p", str(proc.pid)], capture_output=True,
                         text=True).stdout.split()
    sock.close()

    check(magics == {0xFD}, "every frame is MAVLink 2 (0xFD)", sorted(hex(m) for m in magics))
    check(sources == {(1, 1)}, "every frame from sysid 1 compid 1", sources)
    print("   message ids seen in", f"{listened:.1f} s:",
          ", ".join(f"{i} {MESSAGE_NAMES.get(i, '?')} x{n}" for i, n in sorted(seen.items())))
    hb = unpack("<IBBBBB", latest.get(0, b""))
    check(hb == (PX4_HOLD, 2, 12, 157, 4, 3),
          "HEARTBEAT custom_mode/type/autopilot/base_mode/system_status/version", hb)
    gpi = unpack("<IiiiihhhH", latest.get(33, b""))
    check(abs(gpi[1] / 1e7 - HOME[0]) < 1e-6 and abs(gpi[2] / 1e7 - HOME[1]) < 1e-6
          and gpi[3] == round((HOME[2] + ALTITUDE) * 1000) and gpi[4] == ALTITUDE * 1000,
          "GLOBAL_POSITION_INT lat/lon/alt/relative_alt", gpi[1:5])
    rate = seen[33] / listened
    check(18.0 <= rate <= 21.0, "GLOBAL_POSITION_INT rate", f"{rate:.1f} Hz")
    check(seen[0] >= 9 and seen[30] >= seen[33] - 2, "HEARTBEAT 1 Hz, ATTITUDE with each position",
          f"{seen[0]} heartbeats, {seen[30]} attitudes")
    battery = unpack("<30xb", latest.get(1, b""))[0], unpack("<35xb", latest.get(147, b""))[0]
    with open(os.path.join(workdir, "state.json"), encoding="utf-8") as f:
        expected = json.load(f)["battery"] * 100.0  # draining 1/3600 of it per simulated s
    check(all(abs(b - expected) <= 2.0 for b in battery),
          "SYS_STATUS and BATTERY_STATUS battery_remaining", f"{battery} %, state {expected:.1f} %")
    check(cpu < 15.0, "idle CPU while publishing at 20 Hz",
          f"{cpu:.1f} % of one core over {listened:.0f} s (ps: rss {rss[0]} KiB, %cpu {rss[1]})")
    stop_harness(proc, log)


# --- 2. the protocol -------------------------------------------------------------------------


def waypoint_100m_north():
    return HOME[0] + math.degrees(100.0 / 6_371_000.0), HOME[1]


def mission_items():
    lat, lon = waypoint_100m_north()
    speed = MissionItem(0, 2, 178, 1, 1, 1.0, 10.0, -1.0, 0.0, 0, 0, 0.0, 0)
    waypoint = MissionItem(1, 6, 16, 0, 1, 1.0, 2.0, 0.0, float("nan"), round(lat * 1e7),
                           round(lon * 1e7), 40.0, 0)
    return [speed, waypoint]


class Companion:
    """MAVSDK's client side, set up as the companion computer."""

    def __init__(self, port):
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self.ids = (config.system_id, config.component_id)
        self.mavsdk = Mavsdk(config)
        self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        self.received = []

    def connect(self):
        system = self.mavsdk.first_autopilot(10.0)
        if system is None:
            raise RuntimeError("MAVSDK found no autopilot in 10 s")
        self.mission = MissionRaw(system)
        self.action = Action(system)
        self.direct = MavlinkDirect(system)
        self.direct.subscribe_message("", lambda message, _: self.received.append(message))

    def command(self, command, *params):
        """COMMAND_LONG to 1/1, as the Rust stage sends it; the ack's MAV_RESULT."""
        fields = {"target_system": 1, "target_component": 1, "command": command}
        fields.update({f"param{i + 1}": float(p) for i, p in enumerate(params)})
        ack = self.direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1,
                                                      json.dumps(fields)))
        return json.loads(ack.fields_json)["result"]

    def wait_message(self, name, predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for message in list(self.received):
                if message.message_name == name and predicate(json.loads(message.fields_json)):
                    return json.loads(message.fields_json)
            time.sleep(0.02)
        return None


def check_mission(companion, log):
    mark = log.mark()
    companion.mission.upload_mission(mission_items())
    upload = log.wait(lambda e: e["event"] == "upload", 3.0, mark)
    lat, lon = waypoint_100m_north()
    check(upload is not None and upload["items"] == [
        {"seq": 0, "command": 178, "speed": 10.0},
        {"seq": 1, "command": 16, "lat": round(lat * 1e7) / 1e7, "lon": round(lon * 1e7) / 1e7,
         "rel_alt": 40.0, "hold_s": 1.0, "radius_m": 2.0}],
        "MissionRaw upload of DO_CHANGE_SPEED + NAV_WAYPOINT", upload and upload["items"])

    started = time.monotonic()
    check(companion.command(176, 1, 4, 4) == 0, "DO_SET_MODE 1,4,4 (mission) ACCEPTED")
    reached = log.wait(lambda e: e["event"] == "reached" and e["seq"] == 1, 10.0, mark)
    took = time.monotonic() - started
    check(reached is not None and metres(reached["lat"], reached["lon"], lat, lon) <= 2.0
          and abs(reached["rel_alt"] - 40.0) <= 2.0,
          "log: reached seq 1 within its 2 m radius", f"{reached} after {took:.2f} s real")
    check([e["seq"] for e in log.since(mark, "reached")] == [0, 1],
          "log: reached seq 0, then seq 1")
    check(companion.wait_message("MISSION_ITEM_REACHED", lambda f: f["seq"] == 1, 2.0)
          is not None, "MISSION_ITEM_REACHED seq 1 received by the companion")
    current = companion.wait_message("MISSION_CURRENT", lambda f: f["mission_state"] == 5, 2.0)
    check(current is not None and current["total"] == 2, "MISSION_CURRENT: complete, total 2",
          current)


def check_mission_edits(companion, log):
    mark = log.mark()
    companion.command(176, 1, 4, 3)
    companion.mission.set_current_mission_item(1)
    check(log.wait(lambda e: e["event"] == "set_current" and e["seq"] == 1, 2.0, mark)
          is not None, "MISSION_SET_CURRENT 1 (MissionRaw.set_current_mission_item)")
    companion.received.clear()
    companion.mission.clear_mission()
    cleared = companion.wait_message("MISSION_CURRENT", lambda f: f["total"] == 0xFFFF, 3.0)
    check(log.wait(lambda e: e["event"] == "clear", 2.0, mark) is not None
          and cleared is not None, "MISSION_CLEAR_ALL empties the mission", cleared)


def check_modes(companion, log):
    def heartbeat_mode(custom_mode):
        companion.received.clear()
        return companion.wait_message("HEARTBEAT", lambda f: f["custom_mode"] == custom_mode,
                                      3.0)

    check(companion.command(176, 1, 4, 3) == 0 and heartbeat_mode(PX4_HOLD) is not None,
          "DO_SET_MODE 1,4,3 (hold) ACCEPTED, heartbeat says AUTO.LOITER")
    mark = log.mark()
    check(companion.command(176, 1, 4, 5) == 0 and heartbeat_mode(PX4_RTL) is not None,
          "DO_SET_MODE 1,4,5 (rtl) ACCEPTED, heartbeat says AUTO.RTL")
    home = log.wait(lambda e: e["event"] == "rtl_arrived", 10.0, mark)
    check(home is not None and metres(home["lat"], home["lon"], HOME[0], HOME[1]) < 0.1,
          "log: RTL arrived over home", home)
    check(companion.command(300, 0) == 0 and heartbeat_mode(PX4_MISSION) is not None,
          "MISSION_START ACCEPTED, heartbeat says AUTO.MISSION")
    check(companion.command(20) == 0 and heartbeat_mode(PX4_RTL) is not None,
          "NAV_RETURN_TO_LAUNCH ACCEPTED, heartbeat says AUTO.RTL")
    modes = [(e["mode"], e["via"]) for e in log.since(mark, "mode")]
    check(modes == [("rtl", "do_set_mode"), ("mission", "mission_start"),
                    ("rtl", "rtl_command")], "log: mode events", modes)


def check_refusals(companion, log):
    mark = log.mark()
    try:
        companion.action.arm()
        arm = "accepted"
    except ActionError as error:
        arm = error.result.name
    check(arm == "COMMAND_DENIED", "MAVSDK Action.arm() is denied", arm)
    check(companion.command(22, 0, 0, 0, 0, 0, 0, 10) == 2, "NAV_TAKEOFF DENIED")
    check(companion.command(21) == 2, "NAV_LAND DENIED")
    refused = [e["what"] for e in log.since(mark, "refused")]
    check(refused == ["arm", "takeoff", "land"], "log: refused arm, takeoff, land", refused)


def check_restart(companion, port, workdir, proc, log):
    proc.kill()
    proc.wait()
    with open(os.path.join(workdir, "state.json"), encoding="utf-8") as f:
        state = json.load(f)
    mark = log.mark()
    proc, startup = start_harness(port, workdir)
    start = log.wait(lambda e: e["event"] == "start", 2.0, mark)
    check(start is not None and start["resumed"] and start["mode"] == "hold"
          and start["lat"] == state["lat"] and start["lon"] == state["lon"]
          and start["rel_alt"] == state["rel_alt"] and start["battery"] == state["battery"],
          "restart after SIGKILL resumes the state file, in hold",
          f"{start}; ready after {startup * 1000:.0f} ms")
    companion.received.clear()
    position = companion.wait_message("GLOBAL_POSITION_INT", lambda f: True, 5.0)
    check(position is not None and abs(position["lat"] / 1e7 - state["lat"]) < 1e-6,
          "the companion hears the restarted vehicle where it was", position)
    attitude = companion.wait_message("ATTITUDE", lambda f: True, 3.0)
    yaw = attitude and math.degrees(attitude["yaw"]) % 360.0
    check(attitude is not None and attitude["roll"] == attitude["pitch"] == 0.0
          and position is not None and abs(yaw - position["hdg"] / 100.0) < 0.01,
          "ATTITUDE level, yaw = GLOBAL_POSITION_INT hdg",
          f"yaw {yaw}, hdg {position and position['hdg']}")
    current = companion.wait_message("MISSION_CURRENT", lambda f: True, 3.0)
    check(current is not None and current["total"] == 0xFFFF,
          "the restarted vehicle has no mission", current)
    return proc


def check_protocol(workdir):
    print("== 2. protocol (MAVSDK client as the companion)")
    port = free_udp_port()
    companion = Companion(port)
    print("   companion MAVSDK ids", companion.ids)
    proc, _ = start_harness(port, workdir)
    log = EventLog(os.path.join(workdir, "events.jsonl"))
    try:
        companion.connect()
        check_mission(companion, log)
        check_mission_edits(companion, log)
        check_modes(companion, log)
        check_refusals(companion, log)
        proc = check_restart(companion, port, workdir, proc, log)
        stop_harness(proc, log)
    finally:
        if proc.poll() is None:
            proc.kill()
        companion.mavsdk.destroy()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", help="directory for the harness' log and state files")
    args = parser.parse_args()
    log_subscribe(lambda level, *_: level < LogLevel.WARN)
    with tempfile.TemporaryDirectory() as tmp:
        workdir = args.keep or tmp
        for phase, sub in ((check_wire, "wire"), (check_protocol, "protocol")):
            phase_dir = os.path.join(workdir, sub)
            os.makedirs(phase_dir, exist_ok=True)
            for name in ("events.jsonl", "state.json"):
                if os.path.exists(os.path.join(phase_dir, name)):
                    os.remove(os.path.join(phase_dir, name))
            phase(phase_dir)
    print(f"selfcheck: {'FAILED ' + ', '.join(failures) if failures else 'all checks passed'}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
