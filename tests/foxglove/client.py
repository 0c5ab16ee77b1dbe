"""A Foxglove WebSocket client that is not the station's code: Python's `websockets`
speaking the `foxglove.websocket.v1` subprotocol, as the Foxglove app does. It reads the
server's `serverInfo` and `advertise`, subscribes to the topics asked for, reads the binary
message data for a while, decodes each message with its channel's advertised encoding and
validates it against the advertised JSON Schema (`jsonschema`), and prints one JSON document:

    {"server": …, "channels": {topic: channel}, "counts": {topic: n}, "seconds": s,
     "invalid": [why, …], "first": {topic: message}, "last": {topic: message},
     "log": [the /log lines' messages]}

Usage: client.py URL SECONDS TOPIC [TOPIC …]
"""

import json
import struct
import sys
import time

import jsonschema
from websockets.sync.client import connect


def main():
    url, seconds, topics = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    out = {"counts": {t: 0 for t in topics}, "invalid": [], "first": {}, "last": {}}
    with connect(url, subprotocols=["foxglove.websocket.v1"], max_size=None, open_timeout=10) as ws:
        assert ws.subprotocol == "foxglove.websocket.v1", ws.subprotocol
        channels = {}
        while not channels:
            m = json.loads(ws.recv(timeout=10))
            if m["op"] == "serverInfo":
                out["server"] = m
            elif m["op"] == "advertise":
                channels = {c["topic"]: c for c in m["channels"]}
        out["channels"] = channels
        missing = [t for t in topics if t not in channels]
        if missing:
            out["invalid"].append(f"not advertised: {missing}")
        subs = {i: t for i, t in enumerate(t for t in topics if t in channels)}
        validators = {}
        for t in subs.values():
            c = channels[t]
            if c.get("schemaEncoding") == "jsonschema":
                validators[t] = jsonschema.Draft7Validator(json.loads(c["schema"]))
        ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()],
        }))
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            try:
                m = ws.recv(timeout=max(0.01, seconds - (time.monotonic() - start)))
            except TimeoutError:
                break
            if isinstance(m, str):
                op = json.loads(m)
                if op.get("op") == "status" and op.get("level", 0) >= 1:
                    out["invalid"].append(f"status: {op}")
                continue
            opcode, sub, log_time_ns = struct.unpack_from("<BIQ", m)
            if opcode != 1:
                continue
            t = subs.get(sub)
            if t is None:
                out["invalid"].append(f"message for unknown subscription {sub}")
                continue
            payload = m[13:]
            out["counts"][t] += 1
            if channels[t]["encoding"] != "json":
                continue
            value = json.loads(payload)
            if t in validators:
                errors = [e.message for e in validators[t].iter_errors(value)]
                if errors:
                    out["invalid"].append(f"{t}: {errors[:3]}")
            out["first"].setdefault(t, {"log_time_ns": log_time_ns, "value": value})
            if t == "/log":
                out.setdefault("log", []).append(value.get("message"))
            out["last"][t] = {"log_time_ns": log_time_ns, "value": value}
        out["seconds"] = time.monotonic() - start
    print(json.dumps(out))


if __name__ == "__main__":
    main()
