#!/usr/bin/env bash
# Set up rmpdata on a fresh machine: a virtual environment in .venv with the package and its extras.
#   bash scripts/setup.sh          runtime + plotting + torch (CPU build pinned in constraints.txt)
#   bash scripts/setup.sh --test   also the test tools, the av2 reference package and headless Chromium
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
PIP=(.venv/bin/python -m pip install --quiet --disable-pip-version-check -c constraints.txt)
"${PIP[@]}" -e ".[dev]"
if [ "${1:-}" = "--test" ]; then
    # The Argoverse reference implementation, test-only: --no-deps so it can never pull a second torch;
    # its small pure-Python imports are listed in requirements-test.txt.
    "${PIP[@]}" -r requirements-test.txt
    "${PIP[@]}" --no-deps av2==0.3.6
    if ! command -v chromium >/dev/null 2>&1; then
        if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
            (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
                || echo "setup: could not install chromium; the report-rendering test will skip" >&2
        else
            echo "setup: chromium not found and not root; the report-rendering test will skip" >&2
        fi
    fi
fi
