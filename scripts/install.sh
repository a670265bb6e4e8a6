#!/usr/bin/env bash
# Installs everything geocond needs on a fresh Debian/Ubuntu machine into ./.venv.
# Idempotent: a second run only checks. Run from anywhere; needs root (or sudo) for apt.
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless MuJoCo rendering through Mesa's EGL (llvmpipe on CPU machines); Graphviz's dot draws
# `snakemake --dag`.
APT_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libglib2.0-0 graphviz)
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "[install] apt-get install ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
PIP=".venv/bin/python -m pip"
stamp=.venv/.geocond-install-stamp
want=$(cat requirements.txt requirements-nodeps.txt pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  echo "[install] .venv is up to date"
  exit 0
fi
$PIP install -q --upgrade pip
# The CPU build of torch first, pinned: an open range would pull a multi-GB CUDA build.
$PIP install -q torch==2.13.0
$PIP install -q -r requirements.txt
# hf-libero pins a heavy CUDA stack of its own; its real needs are in requirements.txt.
$PIP install -q --no-deps -r requirements-nodeps.txt
$PIP install -q --no-deps -e .
echo "$want" > "$stamp"
echo "[install] done: $(.venv/bin/python -c 'import torch, transformers, snakemake; print("torch", torch.__version__, "transformers", transformers.__version__, "snakemake", snakemake.__version__)')"
