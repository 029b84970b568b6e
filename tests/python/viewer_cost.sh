#!/usr/bin/env bash
# The live view's cost to the loop, and the recording's size: `robot-station run` twice for
# SECONDS under a continuous scripted operator (the Fig. 5 sequence, restarted as it ends),
# recording, once without a viewer and once with tests/python/live_view.py subscribed to
# every channel for the whole run. Prints each run's loop timing (period error p99,
# missed deadlines, tick work p99), the viewer's rates, and the file's size per hour.
#
#   tests/python/viewer_cost.sh target/release 120
set -euo pipefail
bin="${1:-target/release}"
secs="${2:-120}"
root="$(cd "$(dirname "$0")/../.." && pwd)"
"$root/tests/python/venv"
py="$root/target/pyenv/bin/python"
out="$(mktemp -d)"
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$out"' EXIT
free_port() { "$py" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
for mode in without with; do
    port=$(free_port); ws=$(free_port)
    "$bin/robot-station" run --listen "tcp/127.0.0.1:$port" --duration "$secs" \
        --record "$out/$mode.mcap" --foxglove "127.0.0.1:$ws" --json "$out/$mode.json" \
        >/dev/null 2>"$out/$mode.err" &
    robot=$!
    sleep 1
    ( end=$((SECONDS + secs)); seed=1
      while (( SECONDS < end )); do
          "$bin/operator-station" scripted --seed $seed --operator alice \
              --connect "tcp/127.0.0.1:$port" >/dev/null 2>&1 || true
          seed=$((seed + 1))
      done ) &
    if [[ $mode == with ]]; then
        "$py" "$root/tests/python/live_view.py" "127.0.0.1:$ws" $((secs - 4)) > "$out/view.json"
    fi
    wait $robot
    "$py" - "$mode" "$out/$mode.json" "$out/$mode.mcap" "$secs" <<'PY'
import json, os, sys
mode, summary, mcap, secs = sys.argv[1], json.load(open(sys.argv[2])), sys.argv[3], float(sys.argv[4])
size = os.path.getsize(mcap)
print(f"{mode:>7} viewer: loop period error p99 {summary['loop_period_error_p99_us']:.0f} us, "
      f"missed deadlines {summary['missed_deadlines']}, tick work p99 {summary.get('tick_work_p99_us', float('nan')):.0f} us; "
      f"recording {size / 1e6:.1f} MB in {secs:.0f} s = {size / secs * 3600 / 1e9:.2f} GB per hour")
PY
    kill %2 2>/dev/null || true
    wait 2>/dev/null || true
done
echo "viewer: $(cat "$out/view.json")"
