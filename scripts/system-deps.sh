#!/usr/bin/env bash
# System libraries the Python wheels need but do not ship.
# Open3D's wheel links against libusb-1.0 and fails to import without it.
# As root with apt-get, install what is missing; otherwise name it and stop.
set -euo pipefail

missing=()
# Captured first: `ldconfig -p | grep -q` fails under pipefail when grep stops reading early.
libraries=$(ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null || true)
grep 'libusb-1\.0\.so\.0' <<<"$libraries" >/dev/null || missing+=(libusb-1.0-0)

[ ${#missing[@]} -eq 0 ] && exit 0

if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing system packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -qq "${missing[@]}" >/dev/null 2>&1 ||
        { apt-get update -qq && apt-get install -y -qq "${missing[@]}" >/dev/null; }
else
    echo "error: missing system packages: ${missing[*]}" >&2
    echo "       install them (Debian/Ubuntu: sudo apt-get install ${missing[*]}) and run again" >&2
    exit 1
fi
