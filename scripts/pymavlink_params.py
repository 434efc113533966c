#!/usr/bin/env python3
"""A simulator's live parameters through pymavlink, as any third-party ground station sees them.

Reads a groundctl configuration (ground-station.toml: the simulator's command socket, the
station's system id, the signing key file and link id), signs every message with the link
key, then:

  1. lists every parameter (PARAM_REQUEST_LIST -> PARAM_VALUE burst);
  2. sets NAME to VALUE (pymavlink's param_set_send) and waits for the PARAM_VALUE that
     confirms it;
  3. sets NAME to an out-of-range value and waits for the refusal (a STATUSTEXT
     "refused NAME: ..." and a PARAM_VALUE with the value unchanged).

Prints one JSON object; exit 0 when every step behaved, 1 otherwise.

    scripts/pymavlink_params.py out/rt/ground-station.toml 1 ATT_KP 15 --bad 1000
"""

import argparse
import json
import os
import sys
import time
import tomllib

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def wait_for(conn, deadline, accept):
    """The first received message for which accept(msg) is not None, or None at the deadline."""
    while time.time() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        got = accept(msg)
        if got is not None:
            return got
    return None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("station_file")
    parser.add_argument("simulator", type=int)
    parser.add_argument("name")
    parser.add_argument("value", type=float)
    parser.add_argument("--bad", type=float, required=True, help="an out-of-range value")
    parser.add_argument("--timeout-s", type=float, default=5.0)
    args = parser.parse_args()

    with open(args.station_file, "rb") as f:
        station = tomllib.load(f)
    sim = next(s for s in station["simulators"] if s["id"] == args.simulator)
    with open(station["key_file"]) as f:
        key = bytes.fromhex(f.read().strip())

    conn = mavutil.mavlink_connection(
        "udpout:" + sim["address"],
        source_system=station["system_id"],
        source_component=station["component_id"],
        dialect="common",
    )
    conn.setup_signing(key, sign_outgoing=True, link_id=station["link_id"])
    out = {"simulator": args.simulator}
    ok = True

    # The command link sends its answers to a station it has heard from.
    conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    # 1. The list.
    conn.mav.param_request_list_send(args.simulator, 0)
    params = {}
    count = None
    deadline = time.time() + args.timeout_s

    def on_value(msg):
        nonlocal count
        if msg.get_type() == "PARAM_VALUE" and msg.get_srcSystem() == args.simulator:
            params[msg.param_id] = msg.param_value
            count = msg.param_count
            if len(params) >= count:
                return True
        return None

    wait_for(conn, deadline, on_value)
    out["listed"] = len(params)
    out["count"] = count
    ok &= count is not None and len(params) == count and args.name in params
    out["before"] = params.get(args.name)

    # 2. A set in range.
    conn.param_set_send(args.name, args.value)
    got = wait_for(
        conn,
        time.time() + args.timeout_s,
        lambda m: m.param_value
        if m.get_type() == "PARAM_VALUE" and m.param_id == args.name and m.param_value == args.value
        else None,
    )
    out["set"] = got
    ok &= got == args.value

    # 3. A set out of range: refused with a reason, the value unchanged.
    conn.param_set_send(args.name, args.bad)
    reason = None
    unchanged = None
    deadline = time.time() + args.timeout_s
    while time.time() < deadline and (reason is None or unchanged is None):
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT" and msg.text.startswith("refused " + args.name + ":"):
            reason = msg.text
        if msg.get_type() == "PARAM_VALUE" and msg.param_id == args.name:
            unchanged = msg.param_value
    out["refusal"] = reason
    out["after_refusal"] = unchanged
    ok &= reason is not None and unchanged == args.value

    out["ok"] = bool(ok)
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
