"""Plant parameter file (config/plant.yaml): valves, pneumatics, mechanics, sensors, rate, seed.

Validated at load time; a bad file raises ParamError naming the key (``plant.valves.…``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import yaml

from ..params import ParamError


def _check_positive(obj, section, names, allow_zero=()):
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParamError(f"{section}.{f.name}", f"expected a finite number, got {v!r}")
        if f.name in allow_zero:
            if v < 0:
                raise ParamError(f"{section}.{f.name}", f"must be >= 0, got {v!r}")
        elif f.name in names and not v > 0:
            raise ParamError(f"{section}.{f.name}", f"must be > 0, got {v!r}")


@dataclass(frozen=True)
class ValveParams:
    """Four identical 2/2 valves: ISO 6358 sonic conductance C [m³/(s·Pa)], critical ratio b."""

    inlet_conductance_m3_s_pa: float = 0.4e-8
    outlet_conductance_m3_s_pa: float = 0.4e-8
    critical_pressure_ratio: float = 0.3
    switching_delay_s: float = 0.003

    def __post_init__(self):
        _check_positive(self, "plant.valves", ("inlet_conductance_m3_s_pa", "outlet_conductance_m3_s_pa"),
                        allow_zero=("switching_delay_s",))
        if not 0.0 <= self.critical_pressure_ratio < 1.0:
            raise ParamError("plant.valves.critical_pressure_ratio", "must be in [0, 1)")


@dataclass(frozen=True)
class PneumaticParams:
    """Supply, gas law and the muscle volume V(κ) (McKibben braid geometry, see core.py)."""

    supply_pressure_pa: float = 600e3  # gauge
    polytropic_index: float = 1.2
    supply_temperature_k: float = 293.15
    rest_volume_per_length_m2: float = 3.2e-4
    braid_angle_rest_deg: float = 30.0
    dead_volume_m3: float = 10e-6

    def __post_init__(self):
        _check_positive(self, "plant.pneumatics", ("polytropic_index", "supply_temperature_k",
                                                   "rest_volume_per_length_m2", "braid_angle_rest_deg"),
                        allow_zero=("supply_pressure_pa", "dead_volume_m3"))
        if not 1.0 <= self.polytropic_index <= 1.4:
            raise ParamError("plant.pneumatics.polytropic_index", "must be in [1, 1.4]")
        if not 5.0 <= self.braid_angle_rest_deg < 54.0:
            raise ParamError("plant.pneumatics.braid_angle_rest_deg", "must be in [5, 54) deg")


@dataclass(frozen=True)
class MechanicsParams:
    """Friction of shaft and belt (inertia, payload and gravity come from the rig file)."""

    viscous_friction_nms_rad: float = 0.1
    coulomb_friction_nm: float = 0.05
    stiction_velocity_rad_s: float = 1e-3

    def __post_init__(self):
        _check_positive(self, "plant.mechanics", ("stiction_velocity_rad_s",),
                        allow_zero=("viscous_friction_nms_rad", "coulomb_friction_nm"))


@dataclass(frozen=True)
class SensorParams:
    """Pressure transducers (noise, ADC) and the encoder."""

    pressure_noise_pa: float = 1000.0
    pressure_full_scale_pa: float = 1e6
    pressure_adc_counts: int = 32767
    encoder_counts_per_rev: int = 4096
    encoder_zero_offset_counts: int = 0

    def __post_init__(self):
        _check_positive(self, "plant.sensors", ("pressure_full_scale_pa", "pressure_adc_counts",
                                                "encoder_counts_per_rev"),
                        allow_zero=("pressure_noise_pa",))


@dataclass(frozen=True)
class PlantParams:
    physics_rate_hz: float = 2000.0
    pneumatic_substeps: int = 1
    seed: int = 0
    valves: ValveParams = field(default_factory=ValveParams)
    pneumatics: PneumaticParams = field(default_factory=PneumaticParams)
    mechanics: MechanicsParams = field(default_factory=MechanicsParams)
    sensors: SensorParams = field(default_factory=SensorParams)

    def __post_init__(self):
        r = self.physics_rate_hz
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or not 100.0 <= r <= 1e6:
            raise ParamError("plant.physics_rate_hz", f"must be in [100, 1e6] Hz, got {r!r}")
        if not isinstance(self.pneumatic_substeps, int) or not 1 <= self.pneumatic_substeps <= 100:
            raise ParamError("plant.pneumatic_substeps", "must be an integer in [1, 100]")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ParamError("plant.seed", "must be an integer")


_SECTIONS = {"valves": ValveParams, "pneumatics": PneumaticParams, "mechanics": MechanicsParams,
             "sensors": SensorParams}
_INTS = {"pressure_adc_counts", "encoder_counts_per_rev", "encoder_zero_offset_counts",
         "pneumatic_substeps", "seed"}


def _section(name: str, cls, raw) -> object:
    if raw is None:
        return cls()
    if not isinstance(raw, dict):
        raise ParamError(f"plant.{name}", "expected a mapping")
    known = {f.name for f in fields(cls)}
    out = {}
    for k, v in raw.items():
        if k not in known:
            raise ParamError(f"plant.{name}.{k}", "unknown key")
        if k in _INTS:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ParamError(f"plant.{name}.{k}", f"expected an integer, got {v!r}")
            out[k] = v
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParamError(f"plant.{name}.{k}", f"expected a number, got {v!r}")
            out[k] = float(v)
    return cls(**out)


def load_plant_params(path: str | Path) -> PlantParams:
    """Read the ``plant:`` mapping of a YAML file (missing keys take the defaults above)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ParamError("plant", f"cannot read {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ParamError("plant", f"{path} is not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("plant"), dict):
        raise ParamError("plant", f"{path} has no 'plant:' mapping")
    raw = dict(doc["plant"])
    kw = {}
    for name, cls in _SECTIONS.items():
        kw[name] = _section(name, cls, raw.pop(name, None))
    for k, v in raw.items():
        if k == "physics_rate_hz":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParamError("plant.physics_rate_hz", f"expected a number, got {v!r}")
            kw[k] = float(v)
        elif k in ("pneumatic_substeps", "seed"):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ParamError(f"plant.{k}", f"expected an integer, got {v!r}")
            kw[k] = v
        else:
            raise ParamError(f"plant.{k}", "unknown key")
    return PlantParams(**kw)
