#!/usr/bin/env bash
# The main job: platoon-sim on its default scenario (Study A course),
# after setting up .venv if needed. Extra arguments go to platoon-sim.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/bootstrap.sh"
cd "$here"
export PATH="$here/.venv/bin:$PATH"
exec .venv/bin/platoon-sim "$@"
