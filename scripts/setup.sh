#!/usr/bin/env bash
# Idempotent setup for spot-maniskill on Debian 12 (bookworm), Python 3.11, as root.
# Installs the system pieces SAPIEN needs to render on the CPU (lavapipe from bookworm-backports),
# creates .venv in the repository root and installs the pinned Python stack plus this project.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PY=${PYTHON:-python3}

die() { echo "setup: ERROR: $*" >&2; exit 1; }
log() { echo "setup: $*"; }

mesa_ok() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null) || return 1
  dpkg --compare-versions "$v" ge 24.3
}

# --- system packages -------------------------------------------------------------------------
if ! dpkg -s libvulkan1 >/dev/null 2>&1 || ! dpkg -s libusb-1.0-0 >/dev/null 2>&1 || ! mesa_ok; then
  [[ $(id -u) -eq 0 ]] || die "system packages missing and not root: install libvulkan1 libusb-1.0-0 and mesa-vulkan-drivers>=24.3 (bookworm-backports)"
  export DEBIAN_FRONTEND=noninteractive
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    log "adding bookworm-backports"
    if [[ -f /etc/apt/sources.list.d/debian.sources ]]; then
      sed 's/^Suites:.*/Suites: bookworm-backports/' /etc/apt/sources.list.d/debian.sources | awk '/^$/{exit}1' \
        > /etc/apt/sources.list.d/backports.sources
    else
      echo "deb http://deb.debian.org/debian bookworm-backports main" > /etc/apt/sources.list.d/backports.list
    fi
  fi
  log "apt-get update"
  apt-get update -qq || die "apt-get update failed"
  log "installing libvulkan1 libusb-1.0-0 and mesa-vulkan-drivers from bookworm-backports"
  apt-get install -y -qq libvulkan1 libusb-1.0-0 >/dev/null || die "apt-get install libvulkan1 libusb-1.0-0 failed"
  apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers >/dev/null \
    || die "could not install mesa-vulkan-drivers from bookworm-backports (SAPIEN needs Mesa >= 24.3 lavapipe)"
  mesa_ok || die "mesa-vulkan-drivers is $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers) but SAPIEN needs >= 24.3"
fi

# --- python environment ----------------------------------------------------------------------
if [[ ! -x .venv/bin/python ]]; then
  log "creating .venv"
  "$PY" -m venv .venv || die "python3 -m venv failed (is python3-venv installed?)"
fi
VPY="$ROOT/.venv/bin/python"
stamp=.venv/.spot-setup-stamp
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [[ ! -f $stamp || $(cat "$stamp") != "$want" ]]; then
  log "installing torch==2.13.0 (CPU) first"
  "$VPY" -m pip install -q --upgrade pip >/dev/null || true
  "$VPY" -m pip install -q torch==2.13.0 || die "pip install torch==2.13.0 failed"
  log "installing spot-maniskill, its pinned dependencies and the test and cluster extras"
  "$VPY" -m pip install -q -e ".[dev,cluster]" || die "pip install -e .[dev,cluster] failed"
  echo "$want" > "$stamp"
fi

# --- checks ----------------------------------------------------------------------------------
"$VPY" - <<'PY' || die "no Vulkan rendering device usable by SAPIEN (need Mesa lavapipe >= 24.3: mesa-vulkan-drivers from bookworm-backports)"
import sapien
sapien.render.RenderSystem()  # raises if no Vulkan device is found
PY
log "ok ($("$VPY" -c 'import torch, numpy, sapien, mani_skill; print(f"torch {torch.__version__}, numpy {numpy.__version__}, sapien {sapien.__version__}, mani_skill {mani_skill.__version__}")'))"
