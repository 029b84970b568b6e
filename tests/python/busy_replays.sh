#!/usr/bin/env bash
# Honest replays of the bundled recording on a busy machine (issue 31's acceptance): per run,
# two CPU hogs (`yes`), `robot-station run --no-realtime` and `operator-station replay` beside
# them; prints the station's motion breaches (each a HOLD), the HOLDs for a late hand state
# (the simulator's thread behind), peak command acceleration and loop period error per run. Usage: tests/python/busy_replays.sh [RUNS] [ROBOT_STATION_BINARY]
# (release binaries built first: cargo build --release --bins).
set -euo pipefail
cd "$(dirname "$0")/../.."
runs="${1:-20}"
rs="${2:-target/release/robot-station}"
out="$(mktemp -d)"
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$out"' EXIT
for i in $(seq 1 "$runs"); do
    port=$((18100 + i))
    yes >/dev/null & h1=$!
    yes >/dev/null & h2=$!
    "$rs" run --no-realtime --listen "tcp/127.0.0.1:$port" --duration 19 --json "$out/run$i.json" \
        >/dev/null 2>"$out/robot$i.err" &
    r=$!
    sleep 0.8
    target/release/operator-station replay --operator alice --connect "tcp/127.0.0.1:$port" \
        >/dev/null 2>&1 || true
    wait "$r" || true
    kill "$h1" "$h2"
    python3 - "$out/run$i.json" "$i" "$out/robot$i.err" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
late = open(sys.argv[3]).read().count("the hand's state is late")
print(f"run {sys.argv[2]} motion_breaches {s['motion_breaches']} hand_late_holds {late} "
      f"stale_reads {s['driver']['stale_reads']} "
      f"peak_accel_mm_s2 {s['peak_command_accel_mm_s2']:.0f} "
      f"loop_period_error_p99_us {s['loop_period_error_p99_us']:.0f} "
      f"missed {s['missed_deadlines']} received {s['frames_received']}")
PY
done
