#!/usr/bin/env bash
# One-command, idempotent set-up: a Python 3.11 virtual environment with the pinned packages
# of requirements.txt (ROS 2 Jazzy wheels included) and a colcon build of ros_ws.
# Each stage is skipped when its inputs have not changed, so a second run takes seconds.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="$root/.venv"
python_bin="${PYTHON:-python3.11}"

if [ ! -x "$venv/bin/python" ]; then
  echo "[setup] creating the virtual environment in .venv ($python_bin)" >&2
  "$python_bin" -m venv "$venv"
fi

req_stamp="$venv/.requirements.sha256"
req_hash="$(sha256sum requirements.txt | cut -d' ' -f1)"
if [ "$(cat "$req_stamp" 2>/dev/null)" != "$req_hash" ]; then
  echo "[setup] installing the pinned packages of requirements.txt" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r requirements.txt
  echo "$req_hash" > "$req_stamp"
fi

# Rebuild ros_ws when a package's manifest, setup files or data files change; Python sources
# are symlinked (--symlink-install), so editing them needs no rebuild.
build_hash="$(find ros_ws/src -type f \( -name package.xml -o -name setup.py -o -name setup.cfg \
  -o -path '*/resource/*' -o -path '*/launch/*' -o -path '*/config/*' -o -path '*/urdf/*' \) \
  -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)"
build_stamp="$root/ros_ws/install/.build.sha256"
if [ "$(cat "$build_stamp" 2>/dev/null)" != "$build_hash" ]; then
  echo "[setup] building ros_ws with colcon" >&2
  (
    cd ros_ws
    export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
    PATH="$venv/bin:$PATH" "$venv/bin/colcon" --log-base log build --symlink-install \
      --event-handlers console_direct- > "$root/.venv/colcon_build.txt" 2>&1 \
      || { cat "$root/.venv/colcon_build.txt" >&2; echo "[setup] colcon build failed" >&2; exit 1; }
  )
  echo "$build_hash" > "$build_stamp"
fi
