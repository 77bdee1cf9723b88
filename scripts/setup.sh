#!/usr/bin/env bash
# Set up what capfloor needs on a fresh Debian machine: system libraries for headless MuJoCo
# rendering (EGL, OSMesa fallback), ffmpeg-free video via PyAV, PostgreSQL for the distributed
# tests, and a virtual environment in .venv with the project installed editable.
#
#   scripts/setup.sh            # runtime: the project and its core dependencies
#   scripts/setup.sh test       # also the test tools and the extras the tests exercise (libero, postgres)
set -euo pipefail
cd "$(dirname "$0")/.."
mode=${1:-run}

apt_packages=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libosmesa6)
[ "$mode" = test ] && apt_packages+=(postgresql)

missing=()
for p in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing system packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "warning: missing system packages ${missing[*]} (install them with apt-get as root)" >&2
  fi
fi

python=${PYTHON:-python3.11}
command -v "$python" >/dev/null || python=python3
if [ ! -x .venv/bin/python ]; then
  echo "creating .venv with $python"
  "$python" -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi

extras=""
[ "$mode" = test ] && extras="[dev,libero]"
stamp=".venv/.capfloor-installed-${mode}"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "installing capfloor${extras} into .venv (first time: a few minutes, torch is large)"
  .venv/bin/pip install -q -e ".${extras}"
  touch "$stamp"
fi
# The lerobot policy plugin (lerobot-train --policy.type=minerva; capfloor export --format lerobot).
plugin=plugins/lerobot_policy_minerva
plugin_stamp=".venv/.capfloor-installed-plugin"
if [ ! -f "$plugin_stamp" ] || [ "$plugin/pyproject.toml" -nt "$plugin_stamp" ]; then
  .venv/bin/pip install -q --no-deps -e "$plugin"
  touch "$plugin_stamp"
fi
