#!/usr/bin/env bash
# Installs what is missing for floorlp: system libraries (apt, only when absent), a .venv with the
# package, and with "test" also the test extras and Debian's chromium. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
[ "${1:-}" = "test" ] && want_test=1

missing=()
have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
have_lib "libusb-1.0.so.0" || missing+=(libusb-1.0-0)
have_lib "libGL.so.1" || missing+=(libgl1)
have_lib "libgomp.so.1" || missing+=(libgomp1)
if [ "$want_test" = 1 ] && ! command -v chromium >/dev/null 2>&1; then
    missing+=(chromium)
fi
if [ "${#missing[@]}" -gt 0 ]; then
    echo "floorlp setup: installing system packages: ${missing[*]}" >&2
    SUDO=""
    [ "$(id -u)" = 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY="${PYTHON:-}"
if [ -z "$PY" ]; then
    if command -v python3.11 >/dev/null 2>&1; then PY=python3.11; else PY=python3; fi
fi
if [ ! -x .venv/bin/python ]; then
    echo "floorlp setup: creating .venv with $PY" >&2
    "$PY" -m venv .venv
fi

stamp=".venv/.floorlp-installed"
[ "$want_test" = 1 ] && stamp=".venv/.floorlp-installed-test"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "floorlp setup: installing the package into .venv" >&2
    target="."
    [ "$want_test" = 1 ] && target=".[test]"
    log=".venv/pip-install.log"
    if ! .venv/bin/python -m pip install -e "$target" >"$log" 2>&1; then
        tail -n 30 "$log" >&2
        echo "floorlp setup: pip install failed (full log: $log)" >&2
        exit 1
    fi
    touch "$stamp"
fi
