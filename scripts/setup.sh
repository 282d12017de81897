#!/usr/bin/env bash
# make setup: create .venv, install the pinned requirements, fix the ROS wheels' CMake paths,
# build the colcon workspace. Idempotent; a second run with nothing changed only re-checks.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

python="${PYTHON:-python3}"
if ! "$python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
  echo "setup: Python 3.11 or newer is needed ($python is $("$python" --version 2>&1))" >&2
  exit 1
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$python" -m venv .venv
fi

# Reinstall only when the pinned requirements change: the stamp holds their hash.
stamp=.venv/.bpp-requirements.sha256
want="$(sha256sum requirements.txt | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
  echo "setup: installing requirements.txt into .venv"
  .venv/bin/python -m pip install --disable-pip-version-check -q --upgrade 'pip>=24'
  .venv/bin/python -m pip install --disable-pip-version-check -q -r requirements.txt
  echo "$want" > "$stamp"
fi

# The ROS wheels' CMake files name their build machine's paths (see the script).
.venv/bin/python scripts/fix_cmake_paths.py --prefix "$root/.venv"

set +u
# shellcheck disable=SC1091
. "$root/env.sh"
set -u
cd ros2_ws
# Symlink install: edits to Python sources take effect without a rebuild.
# The venv has no local_setup file; colcon's warning about it is expected and filtered.
set +o pipefail
colcon build --symlink-install --event-handlers console_cohesion- summary+ \
  --cmake-args -DBUILD_TESTING=OFF -Wno-dev 2>&1 | grep -v "doesn't contain any 'local_setup"
status=${PIPESTATUS[0]}
set -o pipefail
if [ "$status" -ne 0 ]; then
  echo "setup: colcon build failed (exit $status); see ros2_ws/log/latest_build" >&2
  exit "$status"
fi
