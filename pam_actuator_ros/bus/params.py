"""Parameter rows of the bus side, shared by every node on the CAN bus (one definition, so a
`/**` section means the same to each): the bus itself and the sensors' raw scaling."""
from __future__ import annotations

from pathlib import Path

from ..params import Param


def can_interfaces() -> tuple:
    """python-can's interface names, its plugins' included (python-can-remote's `remote`). Asked
    only when a value is checked: importing python-can takes 0.1 s, and a node off the bus reads
    these rows too, to know a `/**` section's keys."""
    import can
    return tuple(sorted(can.interfaces.VALID_INTERFACES))

CAN_PARAMS = (
    Param("can.interface", str, "socketcan", "", None,
          "python-can interface: socketcan on the rig, remote (python-can-remote bridge) or virtual in simulation",
          choices=can_interfaces),
    Param("can.channel", str, "can0", "", None, "channel: can0 / vcan0, or ws://127.0.0.1:PORT/ for remote"),
    Param("can.bitrate", int, 500000, "bit/s", (10000, 1000000), "bus bit rate (ignored by virtual/remote)"),
    Param("can.io_node_id", int, 0x10, "", (1, 127), "CANopen node-ID of the CiA 401 I/O module"),
    Param("can.encoder_node_id", int, 0x20, "", (1, 127), "CANopen node-ID of the CiA 406 encoder"),
    Param("can.io_eds", str, "io_module.eds", "", None, "EDS of the I/O module; name in config/ or a path"),
    Param("can.encoder_eds", str, "encoder.eds", "", None, "EDS of the encoder; name in config/ or a path"),
    Param("can.retry_initial", float, 0.5, "s", (0.01, 60.0), "first retry delay when the bus cannot be opened"),
    Param("can.retry_max", float, 10.0, "s", (0.1, 600.0), "longest retry delay (exponential back-off)"),
)


def eds(p: dict, key: str) -> str:
    """An EDS file named by parameter ``key`` (a name in config/ or a path)."""
    from ..paths import config_file
    return str(config_file(p[key]))


def eds_files(p: dict) -> tuple[str, str]:
    """The (I/O module, encoder) EDS files of the parameters; FileNotFoundError naming a missing one."""
    files = (eds(p, "can.io_eds"), eds(p, "can.encoder_eds"))
    for f in files:
        if not Path(f).is_file():
            raise FileNotFoundError(f"EDS file not found: {f}")
    return files


#: raw → SI scaling of the transducers and the encoder (sensor_bridge, and valve_driver's pressure loop)
SENSOR_SCALE_PARAMS = (
    Param("pressure.full_scale", float, 1.0e6, "Pa", (1.0e3, 1.0e8), "transducer full scale (gauge) at raw_full_scale"),
    Param("pressure.raw_full_scale", int, 32767, "", (1, 32767), "raw INT16 value at full scale"),
    Param("pressure.raw_min_valid", int, -328, "", (-32768, 0), "raw values below this are out of range (dropped)"),
    Param("encoder.counts_per_rev", int, 4096, "counts", (2, 1 << 30), "encoder resolution (0x6001)"),
    Param("encoder.zero_offset", int, 0, "counts", (0, 1 << 30), "counts at joint angle 0 (set-up position)"),
    Param("encoder.direction", int, 1, "", (-1, 1), "+1 if counts increase with positive joint angle, -1 otherwise"),
)


def sensor_scales(p: dict, atmospheric_pa: float):
    """(PressureScale, EncoderScale) from SENSOR_SCALE_PARAMS values; encoder.direction must be ±1."""
    from ..params import ParamError
    from .codec import EncoderScale, PressureScale
    if p["encoder.direction"] == 0:
        raise ParamError("encoder.direction", "must be +1 or -1")
    return (PressureScale(p["pressure.full_scale"], p["pressure.raw_full_scale"], p["pressure.raw_min_valid"],
                          atmospheric_pa),
            EncoderScale(p["encoder.counts_per_rev"], p["encoder.zero_offset"], p["encoder.direction"]))
