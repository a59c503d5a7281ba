#!/usr/bin/env bash
# The evaluations the READMEs quote, reproducible: `scripts/eval.sh kitchen50|hall [OUT]`
# (`make eval-kitchen50`, `make eval-hall`). Each prepares its data, runs `plumb-build eval`
# with the settings below and leaves the report folder in OUT (default $PLUMB_CACHE/eval/<name>).
#
#   kitchen50  real RGB-D (7-Scenes RedKitchen, ../shared/data/kitchen50), the gap split: map
#              frames 150-164 and 185-199, queries 165-184 (20 frames up to 0.3 m off the mapped
#              path; the even/odd split would put every query 1-2 cm from a keyframe)
#   hall       the synthetic hall of `make demo` (preset ci, seed 1): 204 keyframes, 300 queries
#   hall-preset  the 50 x 50 m hall (preset hall, seed 1): 2052 keyframes, bundle (b) at 25 renders
#              per keyframe (about 29k reference views, the paper's count), every 10th of 3000
#              queries. Hours on 2 cores; every stage resumes from the build cache when killed
set -euo pipefail
cd "$(dirname "$0")/.."
: "${PLUMB_CACHE:=$HOME/.cache/plumb}"
name="${1:-}"
out="${2:-$PLUMB_CACHE/eval/$name}"
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then export XDG_RUNTIME_DIR="$PLUMB_CACHE/.xdg-runtime"; mkdir -p -m 700 "$XDG_RUNTIME_DIR"; fi
cargo build -q --release --locked -p plumb-offline-builder -p plumb-robot-runtime
build="${CARGO_TARGET_DIR:-target}/release/plumb-build"
data="$out/data"
case "$name" in
  kitchen50)
    src="$(cd .. && pwd)/shared/data/kitchen50"
    [ -d "$src" ] || { echo "scripts/eval.sh: $src missing (the team kit's kitchen50)" >&2; exit 2; }
    "$build" import --from 7scenes "$src" --frames 150-164,185-199 --out "$data/mapping" --force --quiet
    "$build" import --from 7scenes "$src" --frames 165-184 --out "$data/query" --force --quiet
    # The Kinect's depth camera is not registered to colour and its poses are the depth
    # camera's: estimate the extrinsic on the map frames, and give the queries the same one so
    # their ground truth is the colour camera's too.
    "$build" register-depth --dataset "$data/mapping" --poses-of depth --write --quiet
    cp "$data/mapping/dataset.toml" "$data/query/dataset.toml"
    "$build" eval --mapping "$data/mapping" --query "$data/query" --out "$out" --renders-per-keyframe 5
    ;;
  hall)
    "$build" synth --preset ci --seed 1 --out "$data" --force
    "$build" eval --mapping "$data/mapping" --query "$data/query" --out "$out" --renders-per-keyframe 1 --hgvl-every 5
    ;;
  hall-preset)
    # synth is deterministic: a finished hall of this preset and seed is kept.
    grep -qs 'preset = "hall"' "$data/scene.toml" && [ -f "$data/query/frame-002999.pose.txt" ] ||
      "$build" synth --preset hall --seed 1 --out "$data" --force
    "$build" eval --mapping "$data/mapping" --query "$data/query" --out "$out" --renders-per-keyframe 25 --every 10
    ;;
  *)
    echo "usage: scripts/eval.sh kitchen50|hall|hall-preset [OUT]" >&2
    exit 2
    ;;
esac
