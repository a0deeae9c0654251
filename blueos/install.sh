#!/bin/sh
# The install steps of the BlueOS extension image (blueos/Dockerfile runs this; tests/test_vehicle_install.py
# runs it too, in a throw-away environment): the project with its `vehicle` extra into $PYTHON's environment,
# then a check that the live navigation starts and imports no heavy library.
#   blueos/install.sh [SOURCE_DIR]     (default: the checkout this script is in)
# $PYTHON (default python3) is the interpreter to install for; $VISNAV_PIP_ARGS adds pip options.
set -eu
SRC=$(cd "${1:-$(dirname "$0")/..}" && pwd)
PYTHON=${PYTHON:-python3}
# shellcheck disable=SC2086  # VISNAV_PIP_ARGS is a list of options
"$PYTHON" -m pip install --no-cache-dir ${VISNAV_PIP_ARGS:-} "$SRC[vehicle]"
cd /     # away from the checkout: the installed package is what is checked
"$PYTHON" "$SRC/blueos/check_install.py"
