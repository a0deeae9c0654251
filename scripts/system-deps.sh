#!/usr/bin/env bash
# System packages: libusb-1.0 (open3d loads it at import: required) and chromium (only the report's browser
# test, tests/test_report.py, which skips without it). As root with apt-get they are installed; otherwise
# this says what to install, and fails only for libusb.
set -euo pipefail
missing=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0' || missing+=(libusb-1.0-0)
command -v chromium >/dev/null || missing+=(chromium)
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
  echo "installing ${missing[*]} (libusb-1.0-0: needed by open3d; chromium: the report's browser test)"
  apt-get update -qq
  for package in "${missing[@]}"; do
    if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$package" >/dev/null; then
      [ "$package" = chromium ] || exit 1
      echo "warning: chromium could not be installed: tests/test_report.py's browser test will be skipped" >&2
    fi
  done
  exit 0
fi
status=0
for package in "${missing[@]}"; do
  if [ "$package" = chromium ]; then
    echo "warning: chromium is absent: tests/test_report.py's browser test will be skipped; install it with e.g." >&2
    echo "  sudo apt-get install chromium" >&2
  else
    echo "open3d needs the system library libusb-1.0: install it first, e.g." >&2
    echo "  sudo apt-get update && sudo apt-get install libusb-1.0-0" >&2
    status=1
  fi
done
exit $status
