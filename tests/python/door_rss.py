"""The live view's cost to a peer that opens many sockets: the robot station's resident
memory before and after N WebSocket upgrades to its --foxglove port, held open, and how many
were answered "101 Switching Protocols". Usage: door_rss.py ROBOT_STATION_BINARY [N]."""
import os, socket, subprocess, sys, time

binary, n = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 300


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def rss_kb(pid):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


fox, zen = free_port(), free_port()
st = subprocess.Popen(
    [binary, "run", "--no-realtime", "--listen", f"tcp/127.0.0.1:{zen}",
     "--foxglove", f"127.0.0.1:{fox}", "--duration", "40"],
    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
try:
    deadline = time.time() + 20
    while time.time() < deadline:
        try:
            socket.create_connection(("127.0.0.1", fox), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.1)
    time.sleep(2)
    before = rss_kb(st.pid)
    upgrade = (b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
               b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
               b"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n")
    socks, switched = [], 0
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", fox), timeout=2)
        s.sendall(upgrade)
        socks.append(s)
    for s in socks:
        try:
            s.settimeout(2)
            if s.recv(64).startswith(b"HTTP/1.1 101"):
                switched += 1
        except OSError:
            pass
    time.sleep(5)  # the clients are subscribed to nothing and read nothing
    after = rss_kb(st.pid)
    print(f"sockets {n} switched {switched} rss_before_mb {before/1024:.1f} "
          f"rss_after_mb {after/1024:.1f} growth_mb {(after-before)/1024:.1f}")
finally:
    st.kill()
    st.wait()
