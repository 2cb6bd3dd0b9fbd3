#!/usr/bin/env bash
# Set up everything mpeg4face needs on a Debian/Ubuntu machine; safe to run again.
#  - system packages, installed with apt-get when run as root (otherwise it says what is
#    missing): headless OpenGL (EGL + Mesa), a virtual display and input tool for the
#    window tests (Xvfb, xdotool), ffmpeg for video export, PortAudio for sound,
#    eSpeak NG for speaking text (say);
#  - a virtualenv in .venv with the package installed editable, with its test extras.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglx-mesa0 xvfb xauth xdotool ffmpeg libportaudio2 espeak-ng openssl)
PYTHON=${PYTHON:-python3}

apt_install() {
    if [ "$(id -u)" = 0 ]; then
        echo "setup: installing ${*}" >&2
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >/dev/null
    else
        echo "setup: missing system packages: ${*} (install them with: sudo apt-get install ${*})" >&2
    fi
}

if command -v dpkg-query >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    missing=()
    for p in "${APT_PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
    done
    [ ${#missing[@]} -eq 0 ] || apt_install "${missing[@]}"
fi

if ! command -v "$PYTHON" >/dev/null 2>&1; then
    apt_install python3 python3-venv
fi
if [ ! -x .venv/bin/python ]; then
    if ! "$PYTHON" -m venv .venv >/dev/null 2>&1; then
        rm -rf .venv
        apt_install python3-venv
        "$PYTHON" -m venv .venv
    fi
fi

stamp=.venv/.mpeg4face-installed
want=$(cat pyproject.toml | sha256sum | cut -c1-16)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] || ! .venv/bin/python -c "import mpeg4face" 2>/dev/null; then
    echo "setup: installing mpeg4face into .venv" >&2
    log=.venv/install.log
    if ! { .venv/bin/python -m pip install --upgrade pip && .venv/bin/python -m pip install -e '.[test,track]'; } >"$log" 2>&1; then
        cat "$log" >&2
        echo "setup: installing mpeg4face failed (log above, also in $log)" >&2
        exit 1
    fi
    echo "$want" > "$stamp"
fi
