#!/usr/bin/env bash
# Tracking between fixes (plumb-track, `[track]`) on one bundle and query run, both recovery
# modes, the frames handed over at a camera's pace (`--pace-fps`, default 10):
#   inline  configs/scr-tracked.toml,        --escalate-after 1
#   worker  configs/scr-tracked-worker.toml, --escalate-after 2
# Usage: tools/track_eval.sh BUNDLE QUERY_DIR OUT_DIR [--pace-fps F] [more replay args]
# Writes OUT_DIR/<mode>.json (plumb-run replay reports) and prints one line per mode: frames
# with a pose, tracked frames, escalations, recall at 0.5 deg/2 cm, 1.5 deg/5 cm, 3 deg/10 cm,
# 5 deg/5 cm, 10 deg/1 m, wrong poses, and the frame loop's time p50/p95/p99 (every frame but
# the escalated ones: the live service runs HGVL beside the loop, a replay on the frame).
set -euo pipefail
bundle=$1 query=$2 out=$3
shift 3
here=$(cd "$(dirname "$0")/.." && pwd)
run=${PLUMB_RUN:-${CARGO_TARGET_DIR:-$HOME/.cache/plumb/target}/release/plumb-run}
pace=(--pace-fps 10)
for a in "$@"; do [[ $a == --pace-fps ]] && pace=(); done
mkdir -p "$out"
replay() { "$run" replay --bundle "$bundle" --sequence "$query" --method scr --prior track --quiet "${pace[@]}" "$@"; }
replay --config "$here/configs/scr-tracked.toml" --escalate-after 1 --report "$out/inline.json" "$@" > /dev/null
replay --config "$here/configs/scr-tracked-worker.toml" --escalate-after 2 --report "$out/worker.json" "$@" > /dev/null
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
def q(v, p):
    return v[min(len(v) - 1, int(len(v) * p))] if v else float("nan")
print(f"{'mode':7} {'posed':>5} {'tracked':>7} {'escal':>5} {'0.5/.02':>7} {'1.5/.05':>7} {'3/0.1':>6} {'5/.05':>6} {'10/1':>6} {'wrong':>5} {'loop p50':>8} {'p95':>5} {'p99':>5}")
for mode in ["inline", "worker"]:
    r = json.load(open(f"{out}/{mode}.json"))
    rc = r["recall"]
    frames = r["frames"]
    stages = lambda f: [s[0] for s in f["stages_ms"]]
    tracked = sum(1 for f in frames if f["localized"] and "follow" in stages(f))
    loop = sorted(f["latency_ms"] for f in frames if not f.get("escalated") and f["latency_ms"] > 0)
    print(f"{mode:7} {r['localized']:>5} {tracked:>7} {r.get('escalations', 0):>5} {rc['0.5deg_0.02m']:7.1f} {rc['1.5deg_0.05m']:7.1f} {rc['3deg_0.1m']:6.1f} {rc['5deg_0.05m']:6.1f} {rc['10deg_1m']:6.1f} {r['wrong_poses']:>5} {q(loop, .5):8.1f} {q(loop, .95):5.1f} {q(loop, .99):5.1f}")
PY
