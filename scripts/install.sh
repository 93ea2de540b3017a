#!/usr/bin/env bash
# Installs everything densepack needs into .venv (created if missing), from a fresh machine.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
# pybullet ships wheels for CPython 3.11 (and older): where python3 is newer, python3.11 if there
newer_than_311() { ! "$1" -c 'import sys; sys.exit(sys.version_info[:2] > (3, 11))'; }
if [ -z "${PYTHON:-}" ]; then
    PYTHON=python3
    if newer_than_311 python3 && command -v python3.11 >/dev/null; then PYTHON=python3.11; fi
fi
"$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] < (3, 11))' || {
    echo "densepack needs Python 3.11 or newer; $("$PYTHON" -V 2>&1) found (set PYTHON=/path/to/python3.11)" >&2
    exit 1
}

# Debian packages, through apt-get when run as root or with sudo
apt_install() {
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
    elif command -v sudo >/dev/null && command -v apt-get >/dev/null; then
        sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
    else
        echo "densepack needs the Debian package(s) $* (apt-get install $*)" >&2
        exit 1
    fi
}

# the shared libraries open3d links against at import time (readelf -d on libOpen3D), by package.
# ldconfig lives in /sbin, off a Debian user's PATH; the cache is read once (grep -q on a pipe
# ends it early, and under pipefail a cache longer than the pipe's buffer then read as missing)
libs=$(PATH="$PATH:/sbin:/usr/sbin" ldconfig -p 2>/dev/null || true)
missing=()
for pair in libusb-1.0.so.0:libusb-1.0-0 libGL.so.1:libgl1 libEGL.so.1:libegl1 libX11.so.6:libx11-6 \
    libudev.so.1:libudev1 libgomp.so.1:libgomp1; do
    grep -qF "${pair%%:*}" <<<"$libs" || missing+=("${pair#*:}")
done
# on a Python newer than 3.11 pip builds pybullet from its source: a C++ compiler and the headers
if newer_than_311 "$PYTHON"; then
    echo "note: $("$PYTHON" -V 2>&1) has no pybullet wheel: pip builds it from source (several minutes)" >&2
    command -v g++ >/dev/null || missing+=("build-essential")
    "$PYTHON" -c 'import os, sys, sysconfig; sys.exit(not os.path.exists(sysconfig.get_paths()["include"] + "/Python.h"))' \
        || missing+=("python3-dev")
fi
# Debian's own python3 leaves venv's ensurepip to a package of its own, one per version
# (python3-venv is the default python3's: on Ubuntu 24.04 that is 3.12's, not python3.11's)
venv_package=python3-venv
case "${PYTHON##*/}" in python3.[0-9]*) venv_package="${PYTHON##*/}-venv" ;; esac
"$PYTHON" -c "import ensurepip" 2>/dev/null || missing+=("$venv_package")
[ ${#missing[@]} -eq 0 ] || apt_install "${missing[@]}"
# the console's browser test drives Debian's headless Chromium (make test sets WITH_BROWSER=1):
# the headless shell, not the full browser, whose own UI renderer spins a core with no display.
# Ubuntu has Chromium as a snap only: there Playwright's own build of the shell (downloaded)
if [ "${WITH_BROWSER:-0}" = "1" ] && [ ! -x /usr/lib/chromium/chromium-headless-shell ]; then
    if apt-cache show chromium-headless-shell >/dev/null 2>&1; then
        apt_install chromium-headless-shell
    elif [ -x "$VENV/bin/python" ]; then
        "$VENV/bin/python" -m playwright install --with-deps --only-shell chromium
    else
        echo "no chromium-headless-shell package here: run make install first, then make browser" >&2
        exit 1
    fi
fi
[ "${SYSTEM_ONLY:-0}" = "1" ] && exit 0

# a venv left half-made (an interrupted run, ensurepip missing then) is made again
"$VENV/bin/python" -m pip --version >/dev/null 2>&1 || "$PYTHON" -m venv --clear "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
# torch first and pinned, so no dependency can pull a newer (CUDA) build
"$VENV/bin/python" -m pip install -q "torch==2.13.0"
# EXTRAS: the optional dependency groups (dev: tests and drivers' test doubles; the Docker image
# sets it empty for the bare demo; the Makefile's stamp names them)
EXTRAS=${EXTRAS-dev}
"$VENV/bin/python" -m pip install -q -e ".${EXTRAS:+[$EXTRAS]}"
