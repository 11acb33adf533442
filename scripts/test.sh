#!/usr/bin/env bash
# The whole test suite: set up what is missing (test extras, Debian's chromium), lint, type-check, test.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test
.venv/bin/ruff check app solvers tests assets
.venv/bin/mypy
set +e
.venv/bin/python -m pytest "$@"
rc=$?
set -e
# pytest exits 5 when it collected no test: that is a broken suite here, not a pass.
if [ "$rc" = 5 ]; then
    echo "floorlp test: pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
