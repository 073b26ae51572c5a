"""Lint as a test, as ROS 2 packages run ament_flake8 and ament_pep257: ruff with pycodestyle (E, W),
pyflakes (F), import order (I) and the docstring layout rules the code follows (D2xx, D3xx, D419),
lines up to 120 characters. Zero findings."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.simtime  # no timing: beside the real-time tests

ROOT = Path(__file__).resolve().parents[1]
RULES = "E,W,F,I,D200,D201,D202,D204,D206,D207,D208,D210,D211,D300,D301,D419"


def test_ruff_finds_nothing():
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--line-length", "120",
                          "--select", RULES, "--output-format", "concise",
                          "pam_actuator_ros", "test", "launch", "setup.py"],
                         cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
