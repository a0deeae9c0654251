#!/usr/bin/env bash
# System libraries the Python packages need: open3d loads libusb-1.0 at import.
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then exit 0; fi
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
  echo "installing libusb-1.0-0 (needed by open3d)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
else
  echo "open3d needs the system library libusb-1.0: install it first, e.g." >&2
  echo "  sudo apt-get update && sudo apt-get install libusb-1.0-0" >&2
  exit 1
fi
