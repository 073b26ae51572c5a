"""max_open_time: a stalled command stream cannot keep a valve open (it only holds pressure)."""
import time

from test_bus_emulated import wait_for
from test_valve_driver import RosProbe, start_node, stop_node


def test_open_valves_close_when_commands_pause_but_the_driver_keeps_running(rig, bin_dir, bridge, tmp_path):
    # command_timeout is long (5 s): only max_open_time can close the valve within the wait below
    proc = start_node(bin_dir, "valve_driver", bridge, tmp_path / "vd.log",
                      "command_timeout:=5.0", "max_open_time:=0.03", "watchdog_period:=0.005")
    probe = RosProbe()
    try:
        assert wait_for(lambda: rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"}, 15)
        probe.command = 0x05
        assert wait_for(lambda: rig.outputs == 0x05, 10)
        probe.command = None  # the stream stalls
        t0 = time.monotonic()
        assert wait_for(lambda: rig.outputs == 0, 2.0), "valves stayed open during a command stall"
        print(f"held closed {1000 * (time.monotonic() - t0):.0f} ms after the last command")
        assert proc.poll() is None
        diag = probe.diag.get("/pam/valve_driver", (0, "", {}))[2]
        assert wait_for(lambda: int(probe.diag.get("/pam/valve_driver", (0, "", {}))[2]
                                    .get("held_for_late_commands", 0)) >= 1, 3), diag
        probe.command = 0x05  # the stream resumes: the valves follow again at once
        assert wait_for(lambda: rig.outputs == 0x05, 3)
    finally:
        probe.close()
        stop_node(proc)
