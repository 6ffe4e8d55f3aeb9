#!/usr/bin/env bash
# README's main command: plant + controller as two processes, default 7-DOF scenario.
source "$(dirname "$0")/_venv.sh"
if ! command -v crane-run >/dev/null; then
  cat >&2 <<'MSG'
crane-run is not built yet: the real-time controller (issue 5) does not exist in this
checkout. What exists today:
  crane-plant                                    # the pybullet twin, waiting for a controller
  python -m protocol.conformance plant HOST:PORT # protocol v1 conformance kit
  python -m rt_controller.model --json           # crane model inspection
No run was started.
MSG
  exit 3
fi
exec crane-run --scenario s1-nominal --mode nrt --out runs/latest "$@"
