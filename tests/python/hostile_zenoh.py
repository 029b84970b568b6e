"""An independent check of a secured robot station with a Zenoh client nobody here wrote
(the Python eclipse-zenoh package): strangers and a valid user attack it, and the station's
own counts must show that only what access control allows reached it.

    pip install eclipse-zenoh==1.10.2
    python3 tests/python/hostile_zenoh.py target/release

Starts `robot-station secure-config` and `robot-station run` from the given folder on a
loopback port, attacks for a few seconds, stops the station and checks its summary.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

import zenoh

BIN = sys.argv[1] if len(sys.argv) > 1 else "target/release"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session(conf_file=None, connect=None):
    conf = zenoh.Config.from_file(conf_file) if conf_file else zenoh.Config()
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def main():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    d = tempfile.mkdtemp()
    subprocess.run(
        [f"{BIN}/robot-station", "secure-config", "--listen", ep, "--operator", "alice",
         "--operator", "mallory", "--monitor", "watcher", "--out", d],
        check=True, stdout=subprocess.DEVNULL)
    summary = os.path.join(d, "summary.json")
    robot = subprocess.Popen(
        [f"{BIN}/robot-station", "run", "--zenoh-config", f"{d}/robot.json5", "--json", summary],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.5)
    stranger = session(connect=ep)
    mallory = session(f"{d}/mallory.json5")
    watcher = session(f"{d}/watcher.json5")
    seen = []
    watcher.declare_subscriber("dexlink/*/state/**", lambda s: seen.append(str(s.key_expr)))
    time.sleep(1.0)
    n_own, n_other = 0, 0
    for k in range(2000):
        stranger.put("dexlink/hand-01/cmd/alice/fingertips", b"\xff" * 17)
        mallory.put("dexlink/hand-01/cmd/alice/fingertips", b"\xff" * 17)   # not hers
        mallory.put("dexlink/hand-01/cmd/*/fingertips", b"\xff" * 17)       # a wildcard
        mallory.put("dexlink/hand-01/cmd/mallory/fingertips", b"\xff" * 17)  # hers
        n_own += 1
        n_other += 3
        if k % 100 == 0:
            time.sleep(0.01)
    mallory.put("dexlink/hand-01/cmd/mallory/fingertips", b"\x00" * (1 << 20))
    replies = list(mallory.get("dexlink/hand-01/lease/alice", timeout=1.0))
    time.sleep(1.0)
    robot.send_signal(signal.SIGINT)
    robot.wait(timeout=30)
    s = json.load(open(summary))
    refused = s["refused"]
    print(f"sent: {n_own} under mallory's own key, {n_other} under keys not hers or with no "
          f"credentials, one 1 MiB payload; lease replies to mallory under alice's key: "
          f"{len(replies)}; status samples the watcher saw: {sum('status' in k for k in seen)}")
    print(f"station refused: {refused}")
    assert len(replies) == 0, replies
    assert refused["malformed"] <= n_own, "only mallory's own key reached the station"
    assert refused["malformed"] >= n_own * 0.9, refused
    assert s["frames_received"] == 0
    assert any("status" in k for k in seen), "the watcher reads the status"
    print("ok")


if __name__ == "__main__":
    main()
