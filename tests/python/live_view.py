"""An independent check of the robot station's live view with a WebSocket client nobody
here wrote (the `websockets` package), speaking Foxglove's WebSocket protocol as its public
spec says (subprotocol foxglove.sdk.v1: serverInfo and advertise as JSON text, subscribe,
then binary MessageData frames: opcode 1, subscription id u32, log time u64, payload).

    target/pyenv/bin/python tests/python/live_view.py HOST:PORT SECONDS [--monitor ROBOT]

Connects to a running station's `--foxglove HOST:PORT` (with --monitor: an operator
station monitor's, which serves `/dexlink/ROBOT/{scene,tf,status,log}`), subscribes to every
advertised channel, counts what arrives for SECONDS and checks it: every channel expected is
advertised with its schema, the tick payloads parse as JSON with the fields of their schema,
the status payloads as JSON naming the robot, the log times are wall-clock and rise per
channel (but the log's: its records keep their events' times and safety events go first). Prints one JSON object: per
topic the messages received, their rate (Hz) over the window, and the largest gap (ms).
"""

import asyncio
import json
import struct
import sys
import time

import websockets

TOPICS = {
    "/dexlink/tick": "dexlink.Tick",
    "/dexlink/scene": "foxglove.SceneUpdate",
    "/dexlink/tf": "foxglove.FrameTransforms",
    "/dexlink/joints": "dexlink.JointState",
    "/dexlink/log": "foxglove.Log",
    "/dexlink/status": "dexlink.StationStatus",
    "/dexlink/session": "dexlink.SessionNote",
    "/dexlink/frames": "dexlink.Frame",
}


async def main(addr, seconds, robot=None):
    global TOPICS
    if robot is not None:
        TOPICS = {
            f"/dexlink/{robot}/scene": "foxglove.SceneUpdate",
            f"/dexlink/{robot}/tf": "foxglove.FrameTransforms",
            f"/dexlink/{robot}/status": "dexlink.StationStatus",
            f"/dexlink/{robot}/log": "foxglove.Log",
        }
    url = f"ws://{addr}"
    deadline = time.monotonic() + 20
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
    async with ws:
        assert ws.subprotocol == "foxglove.sdk.v1", ws.subprotocol
        channels = {}
        info = None
        # the server's greeting, then its channels (possibly in several advertise messages)
        t_adv = time.monotonic() + 5
        while time.monotonic() < t_adv and set(channels_by_topic(channels)) != set(TOPICS):
            m = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if m["op"] == "serverInfo":
                info = m
            elif m["op"] == "advertise":
                for c in m["channels"]:
                    channels[c["id"]] = c
        assert info is not None, "no serverInfo"
        by_topic = channels_by_topic(channels)
        for topic, schema in TOPICS.items():
            assert topic in by_topic, f"{topic} not advertised: {sorted(by_topic)}"
            c = by_topic[topic]
            assert c["schemaName"] == schema, c
            assert c["schema"], f"{topic}: no schema"
        tick_fields = (set(json.loads(by_topic["/dexlink/tick"]["schema"])["properties"])
                       if robot is None else None)
        subs = {}
        for k, (cid, c) in enumerate(sorted(channels.items())):
            subs[k + 1] = c["topic"]
        await ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [{"id": k, "channelId": c["id"]} for k, c in
                              ((k, by_topic[t]) for k, t in subs.items())],
        }))
        got = {t: [] for t in subs.values()}
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                m = await asyncio.wait_for(ws.recv(), max(0.01, t_end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(m, str):
                continue
            assert m[0] == 1, f"binary opcode {m[0]}"
            sub, log_time = struct.unpack_from("<IQ", m, 1)
            topic = subs[sub]
            assert log_time > 1_577_836_800 * 10**9, f"{topic}: log time {log_time} not wall-clock"
            if topic == "/dexlink/tick":
                rec = json.loads(m[13:])
                assert set(rec) == tick_fields, set(rec) ^ tick_fields
                assert rec["wall_ns"] == log_time, (rec["wall_ns"], log_time)
            if topic.endswith("/status"):
                st = json.loads(m[13:])
                assert robot is None or st["robot"] == robot, st
            got[topic].append((time.monotonic(), log_time))
    out = {}
    for topic, v in got.items():
        if not v:
            out[topic] = {"messages": 0}
            continue
        logs = [x[1] for x in v]
        # a log record is stamped with its event's time, and the station sends safety
        # events first (their own queue), so the log channel is in the order of sending
        if not topic.endswith("/log"):
            assert logs == sorted(logs), f"{topic}: log times out of order"
        span = (logs[-1] - logs[0]) / 1e9
        gaps = [(b[0] - a[0]) * 1e3 for a, b in zip(v, v[1:])]
        out[topic] = {
            "messages": len(v),
            "rate_hz": (len(v) - 1) / span if span > 0 else 0.0,
            "largest_gap_ms": max(gaps) if gaps else 0.0,
        }
    print(json.dumps(out))


def channels_by_topic(channels):
    return {c["topic"]: c for c in channels.values()}


if __name__ == "__main__":
    robot = sys.argv[sys.argv.index("--monitor") + 1] if "--monitor" in sys.argv else None
    asyncio.run(main(sys.argv[1], float(sys.argv[2]), robot))
