#!/usr/bin/env bash
# SCR on one bundle and query run, the ways the robot meets it (issue 15's table):
#   none       every frame on its own (first frame, after being lost)
#   track      --prior track: each frame gets the previous frame's own result
#   track+esc  the same, HGVL taking the frame after 10 lost ones (as `plumb-run serve`)
#   track+esc1 the same after 1 lost frame (configs/scr-guided.toml's `lost_frames_to_escalate`)
#   oracle     --prior gt-noise 5 cm / 2 deg: what a near-perfect prior would give (diagnosis only)
# Usage: tools/scr_tracking_eval.sh BUNDLE QUERY_DIR OUT_DIR [--config runtime.toml]
# Writes OUT_DIR/<mode>.json (plumb-run replay reports) and prints one line per mode:
# localised, escalated, recall at 0.5 deg/2 cm, 3 deg/10 cm, 5 deg/50 cm, 10 deg/1 m, wrong
# poses, latency p50 and p99.
set -euo pipefail
bundle=$1 query=$2 out=$3
shift 3
run=${PLUMB_RUN:-${CARGO_TARGET_DIR:-$HOME/.cache/plumb/target}/release/plumb-run}
mkdir -p "$out"
replay() { "$run" replay --bundle "$bundle" --sequence "$query" --method scr --quiet "$@"; }
replay --prior none --report "$out/none.json" "$@" > /dev/null
replay --prior track --report "$out/track.json" "$@" > /dev/null
replay --prior track --escalate-after 10 --report "$out/track+esc.json" "$@" > /dev/null
replay --prior track --escalate-after 1 --report "$out/track+esc1.json" "$@" > /dev/null
replay --prior gt-noise --prior-noise-m 0.05 --prior-noise-deg 2 --report "$out/oracle.json" "$@" > /dev/null
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
print(f"{'mode':10} {'localised':>9} {'escalated':>9} {'0.5/0.02':>8} {'3/0.1':>6} {'5/0.5':>6} {'10/1':>6} {'wrong':>5} {'p50 ms':>7} {'p99 ms':>7}")
for mode in ["none", "track", "track+esc", "track+esc1", "oracle"]:
    r = json.load(open(f"{out}/{mode}.json"))
    rc = r["recall"]
    lat = r["latency_ms"]
    print(f"{mode:10} {r['localized']:>9} {r.get('escalations', 0):>9} {rc['0.5deg_0.02m']:8.1f} {rc['3deg_0.1m']:6.1f} {rc['5deg_0.5m']:6.1f} {rc['10deg_1m']:6.1f} {r['wrong_poses']:>5} {lat['p50']:7.0f} {lat['p99']:7.0f}")
PY
