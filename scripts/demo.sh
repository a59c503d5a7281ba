#!/usr/bin/env bash
# `make demo`: the main job on the embedded default: a synthetic hall, its map bundle, the
# deploy-time check, replays of the localisation run with SCR and HGVL, a precision fix.
set -euo pipefail
cd "$(dirname "$0")/.."
: "${PLUMB_CACHE:=$HOME/.cache/plumb}"
out="${PLUMB_DEMO_DIR:-$PLUMB_CACHE/demo}"
mkdir -p "$out"
# The Vulkan loader (lavapipe probe) complains on every start without a runtime dir.
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then export XDG_RUNTIME_DIR="$out/.xdg-runtime"; mkdir -p -m 700 "$XDG_RUNTIME_DIR"; fi

cargo build -q --release --locked -p plumb-offline-builder -p plumb-robot-runtime
bin="${CARGO_TARGET_DIR:-target}/release"
build="$bin/plumb-build"
run="$bin/plumb-run"
step() { printf '\n== %s\n' "$*"; }

renders="${PLUMB_DEMO_RENDERS:-1}"   # novel views per keyframe; Ress et al.'s full setting is 25

if [ -f "$out/hall/scene.toml" ]; then
  step "synthetic construction hall already in $out/hall (deterministic; delete it to regenerate)"
else
  step "synthetic construction hall (preset ci, seed 1) -> $out/hall"
  time "$build" synth --preset ci --seed 1 --out "$out/hall" --force
fi

step "build the map bundle from the mapping run ($renders renders per keyframe; PLUMB_DEMO_RENDERS changes it)"
time "$build" build --dataset "$out/hall/mapping" --renders-per-keyframe "$renders" --out "$out/hall.plumb" --report "$out/build-report.json"
bundle="$out/hall.plumb"

step "plumb-build inspect $bundle"
"$build" inspect "$bundle"
step "plumb-run verify $bundle (deploy-time check)"
"$run" verify "$bundle"

methods=(hgvl)
if "$build" inspect "$bundle" | grep -q scr_head; then
  methods=(scr hgvl)
fi
# HGVL is the precision fix (about a third of a second per frame here): every 5th frame.
for method in "${methods[@]}"; do
  every=1; [ "$method" = hgvl ] && every="${PLUMB_DEMO_HGVL_EVERY:-5}"
  step "replay the localisation run with $method (every $every. frame)"
  "$run" replay --bundle "$bundle" --sequence "$out/hall/query" --method "$method" --every "$every" \
    --report "$out/replay-$method.json" --poses-out "$out/poses-$method.txt"
done
# The query run keeps moving (~4 cm between frames), so the agreement bounds are widened
# here; a standing robot uses the defaults (1 deg, 3 cm).
step "precision fix: the first 3 query frames fused"
"$run" fix --bundle "$bundle" --sequence "$out/hall/query" --count 3 --max-trans-m 0.1 --max-rot-deg 3 || true

# The live path, as on the robot: serve on the bundle, the query run as the camera service,
# a consumer scoring every published pose, one precision fix requested while frames flow.
step "live service: serve + camera (query run at 10 fps) + listen, and one request-fix"
prefix="plumb_demo_$$_"
"$run" serve --bundle "$bundle" --prefix "$prefix" 2> "$out/serve.log" &
serve_pid=$!
trap 'kill "$serve_pid" 2>/dev/null || true' EXIT
for _ in $(seq 1 150); do grep -q "ready:" "$out/serve.log" && break; sleep 0.2; done
grep "ready:" "$out/serve.log" || { cat "$out/serve.log"; exit 1; }
"$run" listen --prefix "$prefix" --quiet --warmup 5 --sequence "$out/hall/query" 2> "$out/live-summary.json" &
listen_pid=$!
sleep 0.5
"$run" camera --prefix "$prefix" --sequence "$out/hall/query" --rate 10 &
camera_pid=$!
sleep 5
# Frames of a moving camera: the agreement bounds are widened as for `fix` above.
"$run" request-fix --prefix "$prefix" --frames 3 --deadline-ms 5000 --max-trans-m 0.1 --max-rot-deg 3 || true
wait "$camera_pid"
sleep 1.5
kill -TERM "$listen_pid"; wait "$listen_pid" || true
kill -TERM "$serve_pid"; wait "$serve_pid" || true
trap - EXIT
grep "stopped:" "$out/serve.log" || true
step "live poses as the consumer saw them ($out/live-summary.json)"
cat "$out/live-summary.json"
