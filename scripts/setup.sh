#!/usr/bin/env bash
# Create or refresh .venv from PyPI alone. Idempotent: when requirements.txt and the package
# manifests have not changed since the last run it returns in well under a second.
#
# The packages come from PyPI through uv (itself from PyPI, pinned below): the same versions
# pip resolves, downloaded in parallel and kept in uv's cache (~/.cache/uv), so a second clone
# installs in seconds. Where uv cannot be installed, pip does the same job, serially.
# No numba kernel is compiled here: they compile at their first use and stay in the user's
# kernel cache (pmsm_common.jit), shared by every clone, venv and install tree. Python's
# bytecode is: uv does not write it by default, and with PYTHONDONTWRITEBYTECODE set (as in
# this machine's environment) no process writes it either, so without it every process of the
# graph compiled numpy, scipy and rclpy from source at each start.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv
UV_VERSION=0.13.8
PKGS=(pmsm_common pmsm_identification pmsm_controller pmsm_daq_bridge pmsm_acs_tuner pmsm_bags
      pmsm_bringup)
stamp_src=$(cat scripts/setup.sh requirements.txt src/*/setup.py src/*/setup.cfg src/*/package.xml | sha256sum | cut -c1-16)
stamp="$VENV/.pmsm-setup-$stamp_src"
if [ -f "$stamp" ] && [ -x "$VENV/bin/python" ]; then
  exit 0
fi
echo "setup: creating $VENV (PyPI only, pinned versions)" >&2
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
run() {  # run quietly; on failure show what it said
  if ! "$@" >"$log" 2>&1; then cat "$log" >&2; return 1; fi
}
editable=()
for p in "${PKGS[@]}"; do editable+=(-e "src/$p"); done
if run "$VENV/bin/python" -m pip install -q --disable-pip-version-check "uv==$UV_VERSION"; then
  install=("$VENV/bin/uv" pip install -q --compile-bytecode --python "$VENV/bin/python")
else
  echo "setup: uv not available, installing with pip" >&2
  install=("$VENV/bin/python" -m pip install -q --disable-pip-version-check)
fi
run "${install[@]}" -r requirements.txt
run "${install[@]}" --no-deps --no-build-isolation "${editable[@]}"
# the workspace's own sources (editable: not in site-packages); a later edit makes a stale file
# that Python notices (its source's mtime) and compiles in memory
run "$VENV/bin/python" -m compileall -q -j 0 src
rm -f "$VENV"/.pmsm-setup-* "$VENV"/.pmsm-kernels-*
touch "$stamp"
echo "setup: done" >&2
