#!/usr/bin/env bash
# README's main command: plant + controller as two processes, default 7-DOF scenario.
source "$(dirname "$0")/_venv.sh"
exec crane-run --scenario s1-nominal --mode nrt --out runs/latest "$@"
