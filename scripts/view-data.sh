#!/usr/bin/env bash
# Bytes per reference view against HGVL recall for each view-data encoding (issue 18):
#   scripts/view-data.sh BUNDLE QUERY_DIR OUT [EVERY] [ENCODINGS...]
# Each encoding is KEYPOINTS:DESCRIPTORS (keypoints f32|compact, descriptors f32|f16|i8|pq<m>);
# "input" replays BUNDLE as it is. `plumb-build recode` writes OUT/<enc>.plumb (every other
# section copied unchanged), `plumb-run replay --method hgvl --every EVERY` scores it; OUT gets
# the recode and replay JSON per encoding and summary.json / summary.md (one row each).
# SCR reads no keypoints or descriptors, so its recall does not depend on these encodings.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { echo "usage: scripts/view-data.sh BUNDLE QUERY_DIR OUT [EVERY] [ENCODINGS...]" >&2; exit 2; }
bundle="$1"; query="$2"; out="$3"; every="${4:-1}"; shift $(( $# >= 4 ? 4 : 3 ))
encodings=("$@")
[ ${#encodings[@]} -gt 0 ] || encodings=(input compact:f16 compact:i8 compact:pq64 compact:pq32 compact:pq16)
: "${PLUMB_CACHE:=$HOME/.cache/plumb}"
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then export XDG_RUNTIME_DIR="$PLUMB_CACHE/.xdg-runtime"; mkdir -p -m 700 "$XDG_RUNTIME_DIR"; fi
# PLUMB_NO_BUILD=1 uses the release binaries as they are (cargo waits while another build holds its locks).
[ -n "${PLUMB_NO_BUILD:-}" ] || cargo build -q --release --locked -p plumb-offline-builder -p plumb-robot-runtime
bin="${CARGO_TARGET_DIR:-target}/release"
mkdir -p "$out"
rows=()
for e in "${encodings[@]}"; do
  tag="${e//:/-}"
  if [ -n "${SUMMARY_ONLY:-}" ]; then :
  elif [ "$e" = input ]; then
    b="$bundle"
    bpv=$("$bin/plumb-build" inspect "$b" --json | jq '[.sections[] | select(.kind != "neural_model" and .kind != "scr_head" and .kind != "retrieval_model" and .kind != "gaussians") | .bytes] | add')
    views=$("$bin/plumb-build" inspect "$b" --json | jq '[.sections[] | select(.kind == "reference_views") | .count] | add')
    echo "{\"view_data_bytes_per_view_after\": $(jq -n "$bpv / $views"), \"keypoint_max_point_error_m\": 0, \"local\": {\"mean_cosine\": 1}}" > "$out/recode-$tag.json"
  else
    b="$out/$tag.plumb"
    "$bin/plumb-build" recode "$bundle" --out "$b" --keypoints "${e%%:*}" --local-descriptors "${e#*:}" --report "$out/recode-$tag.json"
  fi
  [ -n "${SUMMARY_ONLY:-}" ] || "$bin/plumb-run" replay --bundle "$b" --sequence "$query" --method hgvl --every "$every" --report "$out/replay-$tag.json" --quiet > /dev/null
  rows+=("$(jq -n --arg enc "$e" --slurpfile r "$out/recode-$tag.json" --slurpfile p "$out/replay-$tag.json" \
    '{encoding: $enc, kib_per_view: ($r[0].view_data_bytes_per_view_after / 1024), descriptor_cosine: $r[0].local.mean_cosine,
      max_point_error_mm: ($r[0].keypoint_max_point_error_m * 1000), queries: $p[0].queries, recall: $p[0].recall,
      wrong_poses: $p[0].wrong_poses, median_deg: $p[0].median_rot_deg, median_cm: ($p[0].median_trans_m * 100), p50_ms: $p[0].latency_ms.p50, p95_ms: $p[0].latency_ms.p95}')")
  echo "$e: $(echo "${rows[-1]}" | jq -c '{kib_per_view, recall, wrong_poses}')"
done
printf '%s\n' "${rows[@]}" | jq -s . > "$out/summary.json"
jq -r '"| encoding | KiB per view | desc. cosine | max point err mm | 0.5°/2cm | 1.5°/5cm | 3°/10cm | 5°/50cm | 10°/1m | 5°/5cm | wrong | median ° | median cm | p50 ms |",
  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
  (.[] | "| \(.encoding) | \(.kib_per_view*10|round/10) | \(.descriptor_cosine*1000|round/1000) | \(.max_point_error_mm*100|round/100) | \(.recall["0.5deg_0.02m"]) | \(.recall["1.5deg_0.05m"]) | \(.recall["3deg_0.1m"]) | \(.recall["5deg_0.5m"]) | \(.recall["10deg_1m"]) | \(.recall["5deg_0.05m"]) | \(.wrong_poses) | \(.median_deg*100|round/100) | \(.median_cm*100|round/100) | \(.p50_ms*10|round/10) |")' \
  "$out/summary.json" | tee "$out/summary.md"
