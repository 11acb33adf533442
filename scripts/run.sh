#!/usr/bin/env bash
# The main job: set up what is missing, then open the viewer on the bundled default scene.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/floorlp view "$@"
