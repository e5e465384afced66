#!/usr/bin/env bash
# Set up this checkout: system libraries, .venv, and tso-app installed editable with its tests.
# Idempotent: installs only what is missing, and skips pip when nothing changed since last time.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
VENV=.venv

# --- system libraries (Debian 12) ---------------------------------------------------------
# libusb: pyrealsense2. EGL/GLES + Mesa: MuJoCo's headless rendering (egl, with llvmpipe when
# there is no GPU); OSMesa: the pure-software fallback (MUJOCO_GL=osmesa).
APT_PACKAGES=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1 libgles2 libgl1-mesa-dri libosmesa6)
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
    status=$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)
    [[ "$status" == "install ok installed" ]] || missing+=("$pkg")
done
if ((${#missing[@]})); then
    if ! command -v apt-get >/dev/null; then
        echo "setup: not Debian/Ubuntu; install these yourself: ${missing[*]}" >&2
    else
        sudo=()
        if [[ $(id -u) != 0 ]]; then sudo=(sudo); fi
        echo "setup: installing ${missing[*]}"
        "${sudo[@]}" apt-get update -qq
        DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
    fi
fi

# --- virtual environment -------------------------------------------------------------------
if [[ ! -x $VENV/bin/python ]]; then
    echo "setup: creating $VENV with $($PYTHON --version)"
    "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check)

# Re-run pip only when pyproject.toml changed or the install is broken.
stamp=$VENV/.tso-app-setup
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [[ -f $stamp && $(cat "$stamp") == "$want" && -x $VENV/bin/tso-app ]] && "$VENV/bin/python" -I -c "import tso_app, torch" 2>/dev/null; then
    exit 0
fi

# torch first, pinned: the CPU wheel this machine has on disk. A plain "torch" (or letting the
# project's dependencies pull it) would fetch a multi-GB CUDA build.
if ! "$VENV/bin/python" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '2.13.0')" 2>/dev/null; then
    echo "setup: installing torch==2.13.0"
    "${PIP[@]}" install -q torch==2.13.0
fi
echo "setup: installing tso-app (editable) with test extras"
"${PIP[@]}" install -q -e ".[test]"
echo "$want" >"$stamp"
