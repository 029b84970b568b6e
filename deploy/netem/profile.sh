#!/usr/bin/env bash
# Apply one of dexlink's named link profiles to a real Linux interface with tc netem, the
# same figures the tests' user-space emulator uses (tests/src/lib.rs, `Profile::named`):
#
#   deploy/netem/profile.sh PROFILE IFACE [--dry-run]   # lan | wifi | cross-continent | lossy | flaky
#   deploy/netem/profile.sh clear IFACE
#
# One way: apply it on each side's interface for the path both ways. On a kernel with
# netem (this project's CI machine has none: --dry-run prints the commands instead).
# `flaky` adds partitions: 0.5-3 s of 100 % loss about every 6 s, until interrupted.
set -euo pipefail
profile=${1:?profile}
iface=${2:?interface}
dry=${3:-}
run() { if [[ $dry == --dry-run ]]; then echo "$*"; else "$@"; fi; }
netem() { run tc qdisc replace dev "$iface" root netem "$@"; }
case $profile in
  lan) netem delay 0.2ms 0.05ms ;;
  # heavy-tailed jitter: netem's pareto distribution about a 1 ms spread
  wifi) netem delay 3ms 1ms distribution pareto loss 1% ;;
  cross-continent) netem delay 80ms 10ms distribution normal loss 0.5% ;;
  lossy) netem delay 20ms 2ms loss 5% ;;
  flaky)
    netem delay 0.2ms 0.05ms
    if [[ $dry == --dry-run ]]; then
      echo "partitions: tc qdisc change dev $iface root netem delay 0.2ms 0.05ms loss 100% for 0.5-3 s about every 6 s"
      exit 0
    fi
    while true; do
      sleep "$(awk -v r="$RANDOM" 'BEGIN { printf "%.1f", 3 + 6 * r / 32767 }')"
      tc qdisc change dev "$iface" root netem delay 0.2ms 0.05ms loss 100%
      sleep "$(awk -v r="$RANDOM" 'BEGIN { printf "%.1f", 0.5 + 2.5 * r / 32767 }')"
      tc qdisc change dev "$iface" root netem delay 0.2ms 0.05ms
    done ;;
  clear) run tc qdisc del dev "$iface" root ;;
  *) echo "unknown profile $profile: lan, wifi, cross-continent, lossy, flaky, clear" >&2; exit 2 ;;
esac
