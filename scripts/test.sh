#!/usr/bin/env bash
# Set up, then run the test suite (extra arguments go to pytest).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# the Khronos glTF validator (npm) that the glTF tests run: Node.js from Debian, the
# validator into .node/ (not committed); Debian's Chromium for the browser viewer's tests
GLTF_VALIDATOR=gltf-validator@2.0.0-dev.3.10
need=()
{ command -v node >/dev/null 2>&1 && command -v npm >/dev/null 2>&1; } || need+=(nodejs npm)
{ command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; } || need+=(chromium)
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "test: installing ${need[*]}" >&2
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
    else
        echo "test: the glTF and browser tests need: ${need[*]} (sudo apt-get install ${need[*]})" >&2
    fi
fi
if [ ! -f .node/node_modules/gltf-validator/package.json ] && command -v npm >/dev/null 2>&1; then
    echo "test: installing $GLTF_VALIDATOR into .node/" >&2
    npm install --silent --no-audit --no-fund --prefix .node "$GLTF_VALIDATOR" >/dev/null
fi
exec .venv/bin/python -m pytest -q "$@"
