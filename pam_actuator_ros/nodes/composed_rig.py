"""The hardware-facing nodes and the simulated plant composed in one process (low-CPU configuration).

valve_driver, sensor_bridge and simulated_plant share one EventsExecutor and an in-process
python-can `virtual` bus (set `can.interface: virtual`; `bringup --composed` does), so no CAN
bridge process and no cross-process CAN hop sit in the loop. Node names, parameters and topics
are exactly those of the separate executables.
"""
from ._runtime import run


def _nodes():
    from .sensor_bridge import SensorBridge
    from .simulated_plant import SimulatedPlant
    from .valve_driver import ValveDriver
    # the plant first: its devices must be on the bus before the master looks for them
    plant = SimulatedPlant()
    return [ValveDriver(), SensorBridge(), plant]


def main(args=None):
    raise SystemExit(run(_nodes, args))


if __name__ == "__main__":
    main()
