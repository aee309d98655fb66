#!/usr/bin/env bash
# Create .venv and install broccoli-jax with its dev tools, plus the one system
# library a dependency needs: Open3D's Python module links libusb-1.0 and fails to
# import without it on a bare Debian machine.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "bootstrap: installing libusb-1.0-0 (needed by open3d)"
    apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 \
      || { apt-get update -qq >/dev/null && apt-get install -y -qq libusb-1.0-0 >/dev/null; }
  else
    echo "bootstrap: open3d needs the system library libusb-1.0 and it is missing." >&2
    echo "           Install it (Debian/Ubuntu: sudo apt-get install libusb-1.0-0) and rerun." >&2
    exit 1
  fi
fi

if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "bootstrap: broccoli-jax needs Python >= 3.11; $PYTHON is $("$PYTHON" --version 2>&1)" >&2
  exit 1
fi

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[dev]'
.venv/bin/python -c 'import open3d, jax, flax' \
  || { echo "bootstrap: the install finished but open3d/jax/flax do not import" >&2; exit 1; }
touch .venv/.installed
