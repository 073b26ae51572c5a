"""Launch files are thin and valid (launch_ros is not installable here: syntax and names only)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SETUP_NODES = {"valve_driver", "sensor_bridge", "feedforward", "position_controller", "stiffness_manager",
               "simulated_plant"}


@pytest.mark.parametrize("name, expected", [
    ("sim.launch.py", SETUP_NODES),
    ("hardware.launch.py", SETUP_NODES - {"simulated_plant"}),
])
def test_launch_file_parses_and_starts_the_right_executables(name, expected):
    tree = ast.parse((ROOT / "launch" / name).read_text())
    funcs = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in funcs
    nodes = next(n for n in ast.walk(tree) if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "NODES")
    assert set(ast.literal_eval(nodes.value)) == expected
    text = (ROOT / "launch" / name).read_text()
    assert ("sim.yaml" if name.startswith("sim") else "hardware.yaml") in text
