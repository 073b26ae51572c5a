"""Launch files are thin and valid (launch_ros is not installable here: syntax and names only)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, imported", [("sim.launch.py", "NODES"), ("hardware.launch.py", "HARDWARE_NODES")])
def test_launch_file_parses_and_starts_the_registry_nodes(name, imported):
    """The launch files take their node list from the one registry (pam_actuator_ros.nodes.registry)."""
    tree = ast.parse((ROOT / "launch" / name).read_text())
    funcs = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in funcs
    imports = [n for n in ast.walk(tree)
               if isinstance(n, ast.ImportFrom) and n.module == "pam_actuator_ros.nodes.registry"]
    assert imports and imported in {a.name for a in imports[0].names}
    assert any(isinstance(n, ast.comprehension) and getattr(n.iter, "id", "") == imported for n in ast.walk(tree))
    text = (ROOT / "launch" / name).read_text()
    assert ("sim.yaml" if name.startswith("sim") else "hardware.yaml") in text


@pytest.mark.core
def test_registry_lists_every_node_module_and_console_script():
    """Every registered node has its module with main() and its class; setup.py's console scripts
    are the registry's; the rig's nodes are all but the simulated plant."""
    import runpy

    from pam_actuator_ros.nodes import registry
    for name, path in registry.NODES.items():
        mod, cls = path.split(":")
        assert mod == f"pam_actuator_ros.nodes.{name}"
        assert (ROOT / "pam_actuator_ros" / "nodes" / f"{name}.py").exists()
        text = (ROOT / "pam_actuator_ros" / "nodes" / f"{name}.py").read_text()
        assert f"class {cls}(" in text and "def main(" in text
    assert registry.HARDWARE_NODES == tuple(n for n in registry.NODES if n != "simulated_plant")
    scripts = runpy.run_path(str(ROOT / "pam_actuator_ros" / "nodes" / "registry.py"))["console_scripts"]()
    assert {s.split(" = ")[0] for s in scripts} == set(registry.NODES) | {"composed_rig", "pam-actuator"}
