#!/usr/bin/env bash
# README's test command: sets up .venv if needed, then runs the whole suite.
source "$(dirname "$0")/_venv.sh"
exec python -m pytest "$@"
