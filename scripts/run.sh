#!/usr/bin/env bash
# README's main command: plant + controller as two processes, default 7-DOF scenario.
source "$(dirname "$0")/_venv.sh"
if ! python -c 'import plant_server.__main__, rt_controller.run' 2>/dev/null; then
  cat >&2 <<'MSG'
crane-run is not built yet: the plant server (issue 4) and the real-time controller
(issue 5) do not exist in this checkout. What exists today:
  python -m protocol.conformance --help          # protocol v1 conformance kit
  python -m rt_controller.model --help           # crane model inspection (if built)
No run was started.
MSG
  exit 3
fi
exec crane-run --scenario s1-nominal --out runs/latest "$@"
