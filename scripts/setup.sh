#!/usr/bin/env bash
# One-shot set-up for a fresh machine: apt packages for CPU rendering (Mesa >= 24.3
# from bookworm-backports, lavapipe Vulkan), a virtual environment at .venv, the CPU
# torch wheel first, then the project with its test extras. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
if [ "$(id -u)" != "0" ] && command -v sudo >/dev/null; then SUDO="sudo"; fi

need_mesa() {
  # lavapipe from Mesa >= 24.3 is what SAPIEN needs on a CPU-only machine.
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || echo 0)
  dpkg --compare-versions "$v" ge 24.3 && return 1 || return 0
}

APT_LOG="${TMPDIR:-/tmp}/vla_grounder_apt.log"
if command -v apt-get >/dev/null && need_mesa; then
  echo "installing Mesa lavapipe (CPU Vulkan) from apt; log: $APT_LOG"
  exec 3>&1 1>>"$APT_LOG" 2>&1
  if [ -f /etc/debian_version ] && grep -q '^12' /etc/debian_version; then
    if [ ! -f /etc/apt/sources.list.d/backports.sources ]; then
      $SUDO tee /etc/apt/sources.list.d/backports.sources >/dev/null <<'SRC'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
    fi
    $SUDO apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      -t bookworm-backports mesa-vulkan-drivers
  else
    $SUDO apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers
  fi
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    libvulkan1 libegl1 libgl1 ffmpeg
  exec 1>&3 2>&1 3>&-
fi

if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
PY=.venv/bin/python
echo "installing Python packages into .venv (first run: a few minutes)"
$PY -m pip install -q --disable-pip-version-check --upgrade pip
# The CPU wheel must come first: anything that pulls torch otherwise takes a CUDA build.
$PY -c "import torch" 2>/dev/null || $PY -m pip install -q torch==2.13.0
$PY -m pip install -q -e ".[dev,baselines]"
echo "setup done: $($PY -c 'import torch, transformers, mani_skill; print("torch", torch.__version__, "transformers", transformers.__version__, "mani_skill", mani_skill.__version__)')"
