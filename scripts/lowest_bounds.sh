#!/usr/bin/env bash
# Run a representative subset of the suite against the LOWEST version of each
# dependency that pyproject.toml allows (constraints-lowest.txt), in a fresh venv.
# Not part of CI (a second venv of OpenCV, Rerun, numpy and matplotlib does not fit
# the 12-minute budget); run by hand when a bound changes, and record the result in
# docs/deploy.md. CI checks only that the file and pyproject's bounds agree
# (tests/system/test_first_hour_bounds.py).
#   scripts/lowest_bounds.sh [VENV_DIR]   (default: a temporary folder, removed after)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
PY="${PYTHON:-python3}"
venv="${1:-}"
if [ -z "$venv" ]; then
  venv="$(mktemp -d)/lowest"
  trap 'rm -rf "$(dirname "$venv")"' EXIT
fi
if [ ! -x "$venv/bin/python" ]; then
  "$PY" -m venv "$venv"
fi
deps=$(grep -v '^#' constraints-lowest.txt | sed -n 's/==.*//p')
# the test tools themselves at their current releases: only the runtime bounds are under test
# shellcheck disable=SC2086
"$venv/bin/python" -m pip install -q -c constraints-lowest.txt $deps \
  pytest pytest-timeout pytest-xdist hypothesis jsonschema cantools odrive-can
"$venv/bin/python" -m pip freeze | grep -iE "^($(echo $deps | tr ' ' '|'))==" | sort
# platoon itself runs from this source tree (pytest's pythonpath = .), so the
# command-line tests that need the installed version string are left out
PYTHONPATH="$here" "$venv/bin/python" -m pytest -p no:cacheprovider -n 0 \
  tests/unit/test_apc.py tests/unit/test_config.py tests/unit/test_telemetry.py \
  tests/unit/test_plots.py tests/unit/test_wire.py tests/unit/test_tick.py \
  tests/unit/test_perception.py tests/unit/test_first_hour.py \
  tests/drivers/test_ball_detector.py tests/drivers/test_calibrate.py \
  tests/drivers/test_odrive.py tests/drivers/test_arcos_packets.py \
  tests/drivers/test_rendered_camera.py tests/system/test_link.py \
  tests/system/test_first_hour_telemetry.py tests/system/test_first_hour_cli.py \
  -k "not every_command_has_version" "${@:2}"
