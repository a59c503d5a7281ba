#!/usr/bin/env bash
# What HGVL's refinement at the estimate ([hgvl.refine]) buys, on synthetic halls and kitchen50's
# gap split: bundles (a) keyframes only and (b) + 1 render per keyframe (5 on the kitchen), HGVL
# replays with the refinement off and on (every 3rd hall query, all 20 kitchen queries), one
# table row per replay (tools/hgvl_refine_compare.py).
#
#   tools/hgvl_refine_eval.sh OUT [SEED ...]        # default seeds: 2 4 5 8 9 10
#   ABLATE=1 tools/hgvl_refine_eval.sh OUT 8 9       # also guided matching only / weighting only
#   KITCHEN=0 ...                                    # halls only
#   BUILD_TOML=F ...                                 # F's builder settings added to every build
#   CONFIGS="on" BUNDLES="a" ...                     # only these replays (off on guided-only weighted-only) / bundles
#
# Uses the release binaries (cargo build --release); everything goes under OUT and is reused
# when present (delete a file to redo it). Seed 2 is where the defaults were chosen.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:?usage: tools/hgvl_refine_eval.sh OUT [SEED ...]}"
shift
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(2 4 5 8 9 10)
bin="${CARGO_TARGET_DIR:-$HOME/.cache/plumb/target}/release"
mkdir -p "$out"
printf '[scr]\nenabled = false\n' > "$out/noscr.toml"
[ -z "${BUILD_TOML:-}" ] || cat "$BUILD_TOML" >> "$out/noscr.toml"
printf '[hgvl.refine]\nenabled = false\n' > "$out/refine-off.toml"
printf '[hgvl.refine]\nviews = 0\n' > "$out/weighted-only.toml"
printf '[hgvl.refine]\ndepth_sigma_at_1m = 0.0\n' > "$out/guided-only.toml"

read -r -a configs <<< "${CONFIGS:-off on}"
[ "${ABLATE:-0}" = 1 ] && configs+=(guided-only weighted-only)
replay() { # bundle sequence report config [every]
  [ -f "$3" ] && return
  local c=()
  case "$4" in on) ;; off) c=(--config "$out/refine-off.toml") ;; *) c=(--config "$out/$4.toml") ;; esac
  "$bin/plumb-run" replay --bundle "$1" --sequence "$2" --method hgvl --every "${5:-1}" "${c[@]}" --report "$3" --quiet
}
rows=()
for s in "${seeds[@]}"; do
  hall="$out/h$s"
  [ -d "$hall/query" ] || "$bin/plumb-build" synth --preset ci --seed "$s" --out "$hall" --force
  for x in ${BUNDLES:-a b}; do
    bundle="$out/h$s-$x.plumb"
    [ -f "$bundle" ] || "$bin/plumb-build" build --dataset "$hall/mapping" --renders-per-keyframe "$([ $x = a ] && echo 0 || echo 1)" \
      --out "$bundle" --config "$out/noscr.toml" --quiet
    for c in "${configs[@]}"; do
      replay "$bundle" "$hall/query" "$out/r$s$x-$c.json" "$c" 3
      rows+=("seed$s-$x-$c=$out/r$s$x-$c.json")
    done
  done
done
if [ "${KITCHEN:-1}" = 1 ]; then
  k="$out/kitchen"
  data=../shared/data/kitchen50
  if [ ! -f "$k/query/dataset.toml" ]; then
    "$bin/plumb-build" import --from 7scenes "$data" --frames 150-164,185-199 --out "$k/mapping"
    "$bin/plumb-build" import --from 7scenes "$data" --frames 165-184 --out "$k/query"
    "$bin/plumb-build" register-depth --dataset "$k/mapping" --poses-of depth --write --quiet
    cp "$k/mapping/dataset.toml" "$k/query/dataset.toml"
  fi
  for x in ${BUNDLES:-a b}; do
    bundle="$out/k-$x.plumb"
    [ -f "$bundle" ] || "$bin/plumb-build" build --dataset "$k/mapping" --renders-per-keyframe "$([ $x = a ] && echo 0 || echo 5)" \
      --out "$bundle" --config "$out/noscr.toml" --quiet
    for c in "${configs[@]}"; do
      replay "$bundle" "$k/query" "$out/rk$x-$c.json" "$c"
      rows+=("kitchen-$x-$c=$out/rk$x-$c.json")
    done
  done
fi
tools/hgvl_refine_compare.py table "${rows[@]}" | tee "$out/table.md"
