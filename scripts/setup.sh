#!/usr/bin/env bash
# Installs everything plumb's tests and demo need, idempotently. Run by `make test` and
# `make demo`; safe to run again (each step checks before it works).
set -euo pipefail
cd "$(dirname "$0")/.."
: "${PLUMB_CACHE:=$HOME/.cache/plumb}"
mkdir -p "$PLUMB_CACHE"

log() { printf 'setup: %s\n' "$*" >&2; }

# apt packages: `apt-get update` once, only when something is missing.
APT_PACKAGES=()
# gaussians: Mesa lavapipe (software Vulkan) so the wgpu rasteriser tests run without a GPU.
APT_PACKAGES+=(mesa-vulkan-drivers)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  log "installing apt packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

log "ready (cache: $PLUMB_CACHE)"
