#!/usr/bin/env bash
# The bad-input probe of the release binaries: each defect of the seams issue (D1-D17) tried the
# way a user would, with the expected behaviour checked. Prints one PASS/FAIL line per probe and
# exits 1 if any failed.
#
#   make demo                                   # builds the release binaries and $DEMO/hall.plumb
#   tools/bad_input_probe.sh [DEMO_DIR]         # default ${PLUMB_CACHE:-~/.cache/plumb}/demo
#
# Needs: DEMO_DIR/hall.plumb and DEMO_DIR/hall/{mapping,query} (what `make demo` writes).
set -uo pipefail
cd "$(dirname "$0")/.."
: "${PLUMB_CACHE:=$HOME/.cache/plumb}"
demo="${1:-$PLUMB_CACHE/demo}"
bin="${CARGO_TARGET_DIR:-$PLUMB_CACHE/target}/release"
build="$bin/plumb-build"
run="$bin/plumb-run"
bundle="$demo/hall.plumb"
query="$demo/hall/query"
for f in "$build" "$run" "$bundle" "$query"; do
  [ -e "$f" ] || { echo "bad_input_probe: $f missing (run make demo first)" >&2; exit 2; }
done
# Pillow for the frame edits (a venv of its own under the cache).
venv="$PLUMB_CACHE/tools-venv"
[ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import PIL" 2>/dev/null || { python3 -m venv "$venv" && "$venv/bin/pip" install -q pillow; } || exit 2
py="$venv/bin/python"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fails=0

# probe NAME EXPECTED_EXIT STDERR_PATTERN -- COMMAND...: one stderr line matching the pattern
# (for exit 2), the expected exit code, never a signal.
probe() {
  local name=$1 want=$2 pattern=$3
  shift 4
  local err="$work/stderr" code
  timeout 120 "$@" >"$work/stdout" 2>"$err"
  code=$?
  local lines
  lines=$(grep -c . "$err")
  if [ "$code" != "$want" ]; then
    echo "FAIL $name: exit $code, expected $want: $(head -c 300 "$err")"
    fails=$((fails + 1))
  elif [ "$want" = 2 ] && { [ "$lines" != 1 ] || ! grep -qE -- "$pattern" "$err"; }; then
    echo "FAIL $name: stderr should be one line matching /$pattern/: $(head -c 300 "$err")"
    fails=$((fails + 1))
  elif grep -q $'\e\[' "$err"; then
    echo "FAIL $name: terminal escape codes on stderr"
    fails=$((fails + 1))
  else
    echo "PASS $name (exit $code) $(head -c 160 "$err" | tr '\n' ' ')"
  fi
}

# A small query folder: the first frames of the hall's query run (symlinks), plus overrides.
small_query() {
  local d="$work/$1"
  mkdir -p "$d"
  for f in "$query"/frame-00000[0-4].* "$query"/*; do
    case "$(basename "$f")" in frame-00000[0-4].* | [!f]*) ln -sf "$f" "$d/" ;; esac
  done
  echo "$d"
}
cfg() { printf '%b' "$2" >"$work/$1.toml"; echo "$work/$1.toml"; }
# `timeout` runs programs, not shell functions: the replay command as an array.
replay=("$run" replay --quiet --bundle)

# D1: the map rewritten in place while a replay localises against it.
cp "$bundle" "$work/live.plumb"
"$build" example-bundle --out "$work/other.plumb" >/dev/null
q=$(small_query d1)
( sleep 2; for _ in $(seq 1 100); do cp "$work/other.plumb" "$work/live.plumb"; cp "$bundle" "$work/live.plumb"; done ) &
probe "D1 map rewritten in place during replay" 0 "" -- "${replay[@]}" "$work/live.plumb" --sequence "$q" --method hgvl
wait

# D2 / D12: config typos and out-of-range values refused at load, naming the key.
probe "D2 misspelt key" 2 "min_inlier" -- "$run" fix --bundle "$bundle" --sequence "$query" --config "$(cfg d2 '[hgvl.pnp]\nmin_inlier = 200\n')"
probe "D2 misspelt table" 2 "pnpp" -- "$run" fix --bundle "$bundle" --sequence "$query" --config "$(cfg d2t '[hgvl.pnpp]\nmin_inliers = 200\n')"
probe "D12 max_reproj_px = 0" 2 "max_reproj_px" -- "${replay[@]}" "$bundle" --sequence "$query" --config "$(cfg d12a '[hgvl.pnp]\nmax_reproj_px = 0\n')" --method hgvl
probe "D12 success_prob = 1" 2 "success_prob" -- "${replay[@]}" "$bundle" --sequence "$query" --config "$(cfg d12b '[hgvl.pnp.ransac]\nsuccess_prob = 1.0\n')" --method hgvl
probe "D12 min > max iterations" 2 "iterations" -- "${replay[@]}" "$bundle" --sequence "$query" --config "$(cfg d12c '[hgvl.pnp.ransac]\nmin_iterations = 500\nmax_iterations = 100\n')" --method hgvl
probe "D12 fix --max-rot-deg -1" 2 "max-rot-deg" -- "$run" fix --bundle "$bundle" --sequence "$query" --max-rot-deg -1
probe "D12 replay --prior-noise-m NaN" 2 "prior-noise-m" -- "${replay[@]}" "$bundle" --sequence "$query" --prior gt-noise --prior-noise-m NaN --method hgvl

# D3 / D11: camera descriptions that cannot be right.
q=$(small_query d3); rm -f "$q/dataset.toml"; printf '[camera]\ndistortion = [1e6, -1e6, 0, 0, 1e9]\n' >"$q/dataset.toml"
probe "D3 absurd distortion" 2 "dataset.toml.*distortion" -- "${replay[@]}" "$bundle" --sequence "$q" --method scr
q=$(small_query d3b); rm -f "$q/dataset.toml"; printf '[camera]\ndistortion = [100, 0, 0, 0, 0]\n' >"$q/dataset.toml"
probe "D3 k1 = 100" 2 "distortion" -- "${replay[@]}" "$bundle" --sequence "$q" --method hgvl
q=$(small_query d11); rm -f "$q/camera-intrinsics.txt"; printf '585 0 320\n0 585 240\n0 0 1\n' >"$q/camera-intrinsics.txt"
probe "D11 the kitchen's K on hall frames" 2 "camera-intrinsics.txt" -- "${replay[@]}" "$bundle" --sequence "$q" --method hgvl
q=$(small_query d11b); rm -f "$q/frame-000000.color.png"
"$py" -c "import sys; from PIL import Image; Image.new('RGB', (64, 48), (128, 128, 128)).save(sys.argv[1])" "$q/frame-000000.color.png"
probe "D11 odd first frame: replay goes on" 0 "" -- "${replay[@]}" "$bundle" --sequence "$q" --report "$work/d11b.json" --method hgvl
python3 -c "import json,sys;r=json.load(open(sys.argv[1]));f=r['frames'];assert not f[0]['localized'] and all(x['localized'] for x in f[1:]),[x['failure'] for x in f];print('PASS D11 only the odd frame is flagged')" "$work/d11b.json" || fails=$((fails + 1))

# D4: damaged payloads are refused at open.
python3 - "$bundle" "$work/d4.plumb" <<'PY'
import struct, sys
b = bytearray(open(sys.argv[1], 'rb').read())
count, table = struct.unpack_from('<I', b, 16)[0], struct.unpack_from('<Q', b, 24)[0]
for i in range(count):
    e = table + 64 * i
    off, length = struct.unpack_from('<QQ', b, e + 8)
    name = bytes(b[e + 40:e + 64]).rstrip(b'\0').decode()
    if name == 'lightglue/layer_0':
        b[off + 1024:off + 1024 + 65536] = bytes(min(65536, length - 1024))
open(sys.argv[2], 'wb').write(b)
PY
probe "D4 64 KiB zeroed in lightglue/layer_0" 2 "lightglue/layer_0.*checksum" -- "${replay[@]}" "$work/d4.plumb" --sequence "$query" --method hgvl
probe "D4 same for fix" 2 "checksum" -- "$run" fix --bundle "$work/d4.plumb" --sequence "$query"

# D5: fake fixes.
probe "D5 --frames a,a,a" 2 "frame-000000" -- "$run" fix --bundle "$bundle" --sequence "$query" --frames frame-000000,frame-000000,frame-000000
probe "D5 --count 1" 2 "count" -- "$run" fix --bundle "$bundle" --sequence "$query" --count 1

# D6 / D7: sizes and budgets bounded.
probe "D6 retrieval.k = 1e12" 2 "retrieval.k" -- "${replay[@]}" "$bundle" --sequence "$query" --config "$(cfg d6 '[hgvl.retrieval]\nk = 1000000000000\n')" --method hgvl
probe "D6 features --width 100000" 2 "width" -- "$build" features "$query/frame-000000.color.png" --width 100000
probe "D7 fixed_iterations = 1e11" 2 "fixed_iterations" -- "${replay[@]}" "$bundle" --sequence "$query" --config "$(cfg d7a '[hgvl.pnp.ransac]\nmode = "fixed"\nfixed_iterations = 100000000000\n')" --method hgvl
probe "D7 scr hypotheses = 1e11" 2 "hypotheses" -- "${replay[@]}" "$bundle" --sequence "$query" --method scr --config "$(cfg d7b '[scr.ransac]\nhypotheses = 100000000000\n')"
probe "D7 intra_threads = 512" 2 "intra_threads" -- "${replay[@]}" "$bundle" --sequence "$query" --method scr --config "$(cfg d7c '[scr.session]\nintra_threads = 512\n')"

# D8: a FIFO named like a frame.
q=$(small_query d8); mkfifo "$q/frame-000009.color.png"
probe "D8 FIFO in the sequence" 0 "" -- "${replay[@]}" "$bundle" --sequence "$q" --method hgvl

# D9: frames at 4x the map's resolution (1920x1080 with the camera scaled).
"$py" - "$query" "$work/d9" <<'PY' && probe "D9 1920x1080 query frames" 0 "" -- "${replay[@]}" "$bundle" --sequence "$work/d9" --report "$work/d9.json" --method hgvl
import os, sys
from PIL import Image
src, dst = sys.argv[1:]
os.makedirs(dst, exist_ok=True)
k = [float(x) for x in open(os.path.join(src, 'camera-intrinsics.txt')).read().split()]
s = 4.0
open(os.path.join(dst, 'camera-intrinsics.txt'), 'w').write(
    f"{k[0]*s} 0 {(k[2]+0.5)*s-0.5}\n0 {k[4]*s} {(k[5]+0.5)*s-0.5}\n0 0 1\n")
for i in range(3):
    n = f'frame-{i:06d}'
    img = Image.open(os.path.join(src, n + '.color.png'))
    img.resize((img.width * 4, img.height * 4), Image.BILINEAR).save(os.path.join(dst, n + '.color.png'))
    os.symlink(os.path.join(src, n + '.pose.txt'), os.path.join(dst, n + '.pose.txt'))
PY

# D10: outputs that are inputs.
sum_before=$(sha256sum "$bundle" | cut -d' ' -f1)
probe "D10 --poses-out = the bundle" 2 "hall.plumb" -- "${replay[@]}" "$bundle" --sequence "$query" --poses-out "$bundle" --method hgvl
probe "D10 --report = the bundle" 2 "hall.plumb" -- "${replay[@]}" "$bundle" --sequence "$query" --report "$bundle" --method hgvl
probe "D10 --poses-out inside the query folder" 2 "query" -- "${replay[@]}" "$bundle" --sequence "$query" --poses-out "$query/frame-000000.pose.txt" --method hgvl
probe "D10 build --out = an input image" 2 "input|dataset" -- "$build" build --dataset "$demo/hall/mapping" --out "$demo/hall/mapping/frame-000000.color.png"
[ "$(sha256sum "$bundle" | cut -d' ' -f1)" = "$sum_before" ] && echo "PASS D10 the bundle is unchanged" || { echo "FAIL D10 the bundle changed"; fails=$((fails + 1)); }

# D13: ground truth partly missing or malformed: scored where present, never the end.
q=$(small_query d13); rm "$q/frame-000001.pose.txt"; rm "$q/frame-000002.pose.txt"; echo "not a matrix" >"$q/frame-000002.pose.txt"
probe "D13 one pose.txt missing, one malformed" 0 "" -- "${replay[@]}" "$bundle" --sequence "$q" --report "$work/d13.json" --method hgvl

# D14 / D15: builder input and output checks before work.
probe "D14 pca dimension 100000" 2 "retrieval.pca.dimension" -- "$build" build --dataset "$demo/hall/mapping" --out "$work/x.plumb" --config "$(cfg d14 '[retrieval.pca]\ndimension = 100000\n')"
probe "D14 NaN option" 2 "min_alpha" -- "$build" build --dataset "$demo/hall/mapping" --out "$work/x.plumb" --config "$(cfg d14b '[lift]\nmin_alpha = nan\n')"
probe "D15 --out a folder path" 2 "new.plumb" -- "$build" build --dataset "$demo/hall/mapping" --out "$work/new.plumb/"
probe "D15 unwritable --report" 2 "report|nonexistent" -- "$build" build --dataset "$demo/hall/mapping" --out "$work/x.plumb" --report /nonexistent/dir/r.json
probe "D15 unwritable replay --report" 2 "nonexistent" -- "${replay[@]}" "$bundle" --sequence "$query" --report /nonexistent/dir/r.json --method hgvl

# D16: what verify accepts opens on the robot.
probe "D16 example bundle is not a map" 2 "feature settings" -- "$run" verify "$work/other.plumb"
# Newer minors, duplicate metadata and swapped sections need resealed checksums (xxh3): see
# shared/bundle/tests/damage.rs.

# D17: messages once, no doubled causes or paths.
probe "D17 a folder as bundle" 2 "is a directory" -- "${replay[@]}" "$work" --sequence "$query" --method hgvl
grep -qE "os error 21\).*os error 21" "$work/stderr" && { echo "FAIL D17 doubled cause"; fails=$((fails + 1)); }
probe "D17 missing bundle" 2 "none.plumb" -- "${replay[@]}" "$work/none.plumb" --sequence "$query" --method hgvl
grep -qE "none.plumb.*none.plumb" "$work/stderr" && { echo "FAIL D17 doubled path"; fails=$((fails + 1)); }

echo "bad_input_probe: $fails failed"
[ "$fails" = 0 ]
