"""Launch files are thin and valid (launch_ros is not installable here: run against stand-ins)."""
from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


class _Action:
    """Stands in for a launch / launch_ros class: records how it was built."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _fake_launch(monkeypatch):
    """launch, launch_ros and ament_index_python as recording stand-ins (not installable here)."""
    import sys
    import types
    names = {"launch": ["LaunchDescription"], "launch.actions": ["DeclareLaunchArgument", "EmitEvent",
                                                                  "OpaqueFunction", "RegisterEventHandler"],
             "launch.substitutions": ["LaunchConfiguration", "PythonExpression"],
             "launch.event_handlers": ["OnProcessStart"], "launch.events": ["matches_action"],
             "launch_ros": [], "launch_ros.actions": ["LifecycleNode", "Node"],
             "launch_ros.event_handlers": ["OnStateTransition"], "launch_ros.events": [],
             "launch_ros.events.lifecycle": ["ChangeState"], "ament_index_python": [],
             "ament_index_python.packages": []}
    for mod, classes in names.items():
        m = types.ModuleType(mod)
        for c in classes:
            setattr(m, c, type(c, (_Action,), {}))
        monkeypatch.setitem(sys.modules, mod, m)
    sys.modules["ament_index_python.packages"].get_package_share_directory = lambda pkg: f"/opt/share/{pkg}"


def _entities(name, **arguments):
    """The launch file's actions as launched with ``arguments`` (an OpaqueFunction's returned ones)."""
    import runpy
    import types
    desc = runpy.run_path(str(ROOT / "launch" / name))["generate_launch_description"]()
    context = types.SimpleNamespace(launch_configurations=arguments)
    out = []
    for e in desc.args[0]:
        out += e.kwargs["function"](context) if type(e).__name__ == "OpaqueFunction" else [e]
    return out


@pytest.mark.parametrize("name, nodes", [("sim.launch.py", "NODES"), ("hardware.launch.py", "HARDWARE_NODES")])
def test_launch_file_starts_the_registry_nodes_and_drives_the_managed_ones(monkeypatch, name, nodes):
    """Run with stand-ins for launch/launch_ros: every node of the registry's list is started with
    the config's params file and the respawn options; the managed ones as LifecycleNodes with
    autostart off, configured on each process start and activated on reaching 'inactive'."""
    from lifecycle_msgs.msg import Transition

    from pam_actuator_ros.nodes import registry
    _fake_launch(monkeypatch)
    entities = _entities(name)
    started = [e for e in entities if type(e).__name__ in ("Node", "LifecycleNode")]
    assert [e.kwargs["executable"] for e in started] == list(getattr(registry, nodes))
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert declared["params_file"].endswith(("sim.yaml" if name.startswith("sim") else "hardware.yaml"))
    assert declared["respawn"] == "false" and float(declared["respawn_delay"]) > 0
    for e in started:
        managed = e.kwargs["executable"] in registry.MANAGED_NODES
        assert (type(e).__name__ == "LifecycleNode") == managed
        assert ({"autostart": False} in e.kwargs["parameters"]) == managed
        assert "respawn" in e.kwargs and "respawn_delay" in e.kwargs
    handlers = [e.args[0] for e in entities if type(e).__name__ == "RegisterEventHandler"]
    for e in (e for e in started if type(e).__name__ == "LifecycleNode"):
        on_start = [h for h in handlers if type(h).__name__ == "OnProcessStart" and h.kwargs["target_action"] is e]
        on_inactive = [h for h in handlers if type(h).__name__ == "OnStateTransition"
                       and h.kwargs["target_lifecycle_node"] is e and h.kwargs["goal_state"] == "inactive"]
        assert len(on_start) == 1 and len(on_inactive) == 1, e.kwargs["executable"]
        (configure,), (activate,) = on_start[0].kwargs["on_start"], on_inactive[0].kwargs["entities"]
        assert configure.kwargs["event"].kwargs["transition_id"] == Transition.TRANSITION_CONFIGURE
        assert activate.kwargs["event"].kwargs["transition_id"] == Transition.TRANSITION_ACTIVATE


@pytest.mark.parametrize("composed, process", [("rig", "composed_rig"), ("arm", "composed_arm")])
def test_sim_launch_file_composed_starts_the_composed_process_and_the_rest(monkeypatch, composed, process):
    """composed:=rig|arm starts that process (unnamed: its nodes keep their names) on its in-process
    virtual bus, plus every node it does not host; each node of the simulated graph runs exactly once."""
    from pam_actuator_ros.nodes import registry
    _fake_launch(monkeypatch)
    entities = _entities("sim.launch.py", composed=composed)
    started = [e.kwargs["executable"] for e in entities if type(e).__name__ in ("Node", "LifecycleNode")]
    assert started[0] == process
    hosted = [n for p in started for n in registry.COMPOSED.get(p, (p,))]
    assert sorted(hosted) == sorted(registry.NODES)
    host = next(e for e in entities if type(e).__name__ == "Node")
    assert "name" not in host.kwargs and "respawn" in host.kwargs
    assert {"can.interface": "virtual"}.items() <= host.kwargs["parameters"][-1].items()
    declared = {e.args[0]: e.kwargs for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert declared["composed"]["default_value"] == "none"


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
    assert {s.split(" = ")[0] for s in scripts} == set(registry.NODES) | set(registry.COMPOSED) | {"pam-actuator"}
