#!/usr/bin/env bash
# `make demo`: plumb as a robot team uses it, on the embedded default (a synthetic construction
# hall): evaluate the site (bundles (a) keyframes only and (b) with renders, replays with SCR and
# HGVL, the report with its figures), check the deployable bundle, run the live service with the
# recorded camera and a pose consumer, and ask for one precision fix while the robot stands.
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
step() { printf '\n== %s [%s]\n' "$*" "$(date +%T)"; }
started=$(date +%s)

renders="${PLUMB_DEMO_RENDERS:-1}"   # novel views per keyframe of bundle (b); Ress et al.'s full setting is 25
hall="$out/hall"
# scene.toml records the generator's settings: a hall from another plumb version is made again.
if [ -f "$hall/scene.toml" ] && grep -q 'motion = "standing"' "$hall/scene.toml"; then
  step "synthetic construction hall already in $hall (deterministic; delete it to regenerate)"
else
  step "synthetic construction hall (preset ci, seed 1: 12 x 8 m, a mapping run and a 300-frame query run ending in a stop) -> $hall"
  "$build" synth --preset ci --seed 1 --out "$hall" --force
fi

report="$out/report"
step "evaluate the site: bundles (a) keyframes only and (b) + $renders renders per keyframe, replays, report -> $report"
"$build" eval --mapping "$hall/mapping" --query "$hall/query" --out "$report" --renders-per-keyframe "$renders" \
  --config configs/demo.toml --every "${PLUMB_DEMO_EVERY:-2}" --hgvl-every "${PLUMB_DEMO_HGVL_EVERY:-10}"
bundle="$report/bundles/b-renders.plumb"

step "plumb-build inspect $bundle (the bundle to deploy)"
"$build" inspect "$bundle"
step "plumb-run verify $bundle (deploy-time check on the robot)"
"$run" verify "$bundle"

# The live path, as on the robot: serve on the bundle, the query run as the camera service, a
# consumer scoring every published pose; the robot drives (frames 0-279), then stands (280-299)
# and asks for a precision fix over 3 frames with the default agreement bounds (1 deg, 3 cm).
frames=$(ls "$hall/query" | grep -c '\.color\.png$')
stop=$((frames - 20))
step "live service: serve + camera (the drive, frames 0-$((stop - 1)) at 10 fps) + listen"
prefix="plumb_demo_$$_"
"$run" serve --bundle "$bundle" --prefix "$prefix" 2> "$out/serve.log" &
serve_pid=$!
trap 'kill "$serve_pid" "${listen_pid:-}" "${camera_pid:-}" 2>/dev/null || true' EXIT
for _ in $(seq 1 150); do grep -q "ready:" "$out/serve.log" && break; sleep 0.2; done
grep "ready:" "$out/serve.log" || { cat "$out/serve.log"; exit 1; }
"$run" listen --prefix "$prefix" --quiet --warmup 5 --sequence "$hall/query" 2> "$out/live-summary.json" &
listen_pid=$!
sleep 0.5
"$run" camera --prefix "$prefix" --sequence "$hall/query" --rate 10 --limit "$stop"
# The HGVL worker is busy with escalations while SCR is lost (the hall, issue 15); the fix gets
# the frames it can take within its deadline (the client returns as soon as it is answered).
step "the robot stands (frames $stop-$((frames - 1)), 2 fps): request-fix --frames 3"
"$run" camera --prefix "$prefix" --sequence "$hall/query" --rate 2 --start "$stop" &
camera_pid=$!
sleep 0.3
fix_status=0
"$run" request-fix --prefix "$prefix" --frames 3 --deadline-ms 9000 > "$out/fix.txt" || fix_status=$?
cat "$out/fix.txt"
kill -TERM "$camera_pid" 2>/dev/null || true; wait "$camera_pid" || true
sleep 1
kill -TERM "$listen_pid"; wait "$listen_pid" || true
kill -TERM "$serve_pid"; wait "$serve_pid" || true
trap - EXIT
grep "stopped:" "$out/serve.log" || true

step "summary ($(($(date +%s) - started)) s)"
echo "report:        $report/report.md (open it; report.json has every figure, the configs, commit and machine)"
echo "figures:       $(cd "$report" && ls *.png | tr '\n' ' ')"
echo "bundles:       $report/bundles/a-keyframes.plumb, $bundle (deployed above)"
echo "replays:       $report/replays/ (per-frame reports and estimated trajectories)"
echo "live poses:    $out/live-summary.json (what the pose consumer saw)"
echo "precision fix: exit $fix_status (0 fix, 1 no fix): $(grep -E '^(fix|no fix|spread)' "$out/fix.txt" | tr -s ' ' | paste -sd ';' -)"
sed -n '/^| | 0.5/,/^$/p' "$report/report.md"
