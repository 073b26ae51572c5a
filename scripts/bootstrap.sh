#!/usr/bin/env bash
# Create .venv/ in the repository root and install the pinned requirements and this package.
# Sourced by scripts/demo and scripts/test; re-running is a no-op when nothing changed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"

if ! command -v "$PY" >/dev/null 2>&1 || ! "$PY" -c 'import venv, ensurepip' >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "[bootstrap] installing python3 and python3-venv with apt-get" >&2
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3 python3-venv python3-pip >/dev/null
    else
        echo "[bootstrap] need python3 (>= 3.11) with venv: sudo apt-get install python3 python3-venv" >&2
        exit 1
    fi
fi
"$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || {
    echo "[bootstrap] python >= 3.11 required (the ROS 2 Jazzy wheels are built for it)" >&2; exit 1; }

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"

# pip without the index-location warnings some machines' pip configuration prints (exit code kept)
pip_install() { "$VENV/bin/python" -m pip install -q --disable-pip-version-check "$@" 2> >(grep -v "^WARNING: Location" >&2); }

# Re-install only when the pins or the package metadata changed (the registry lists the console scripts).
STAMP="$VENV/.pam_bootstrap_stamp"
WANT="$(cat "$ROOT/requirements.txt" "$ROOT/setup.py" "$ROOT/setup.cfg" "$ROOT/package.xml" \
        "$ROOT/pam_actuator_ros/nodes/registry.py" | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
    echo "[bootstrap] installing pinned requirements into .venv (first run: one to four minutes)" >&2
    pip_install -r "$ROOT/requirements.txt"
    # --use-pep517: an editable wheel puts the console scripts into .venv/bin (a legacy
    # `setup.py develop` would follow setup.cfg's ROS script_dir and hide them in lib/)
    pip_install --no-deps --no-build-isolation --use-pep517 -e "$ROOT"
    # every executable the registry names (the nodes, the composed processes, the CLI)
    EXES="$("$VENV/bin/python" -c 'from pam_actuator_ros.nodes.registry import console_scripts
print(" ".join(s.split(" = ")[0] for s in console_scripts()))')"
    for exe in $EXES; do
        [ -x "$VENV/bin/$exe" ] || { echo "[bootstrap] $exe was not installed into .venv/bin" >&2; exit 1; }
    done
    echo "$WANT" > "$STAMP"
fi
# Bytecode for the editable package, as a wheel or colcon install has it (and a host with
# PYTHONDONTWRITEBYTECODE would otherwise never write): each node process compiled the package
# again at start. Only what changed is compiled.
"$VENV/bin/python" -m compileall -q "$ROOT/pam_actuator_ros" >/dev/null

# The ROS wheels do not set these; DDS must stay on this host (no LAN multicast).
export VIRTUAL_ENV="$VENV"
export PATH="$VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
