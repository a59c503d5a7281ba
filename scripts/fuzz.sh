#!/usr/bin/env bash
# Runs the bundle-reader fuzz target for N seconds (default 60), seeded with the example
# bundle and each of its damaged variants. Installs cargo-fuzz on first use.
# cargo-fuzz needs nightly compiler flags; RUSTC_BOOTSTRAP lets the stable toolchain use them.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-60}"
: "${PLUMB_CACHE:=$HOME/.cache/plumb}"
export RUSTC_BOOTSTRAP=1
command -v cargo-fuzz >/dev/null || cargo install --locked cargo-fuzz
corpus=fuzz/corpus/bundle_reader
mkdir -p "$corpus"
if [ -z "$(ls -A "$corpus")" ]; then
  cargo run -q -p plumb-bundle --example write_fuzz_corpus -- "$corpus"
fi
cd fuzz
CARGO_TARGET_DIR="$PLUMB_CACHE/target-fuzz" cargo fuzz run bundle_reader "../$corpus" -- -max_total_time="$seconds"
