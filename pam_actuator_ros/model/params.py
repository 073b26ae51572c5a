"""Model parameter files: the muscle file (written by `pam-actuator calibrate`) and the rig file.

Both are validated at load time; a bad file raises ParamError naming the key.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import yaml

from ..params import ParamError

COEFF_NAMES = ("a1", "a2", "a3", "a4", "a5", "a6")


@dataclass(frozen=True)
class MuscleParams:
    """F(p, κ) = (a1·p + a2)·exp(a3·κ) + a4·κ·p + a5·p + a6 with p in kPa, κ in %, F in N."""

    a1: float
    a2: float
    a3: float
    a4: float
    a5: float
    a6: float
    max_force_n: float = 1500.0
    name: str = ""

    @property
    def coefficients(self) -> dict:
        return {k: getattr(self, k) for k in COEFF_NAMES}


@dataclass(frozen=True)
class RigParams:
    """Geometry and limits of the rotary actuator (see config/rig.yaml for provenance)."""

    rest_length_m: float = 0.30
    pulley_radius_m: float = 0.03
    setup_contraction: float = 0.125
    max_contraction: float = 0.25
    max_pressure_pa: float = 600e3
    atmospheric_pressure_pa: float = 101325.0
    max_angle_rad: float = 0.6109  # 35 deg

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParamError(f"rig.{f.name}", f"expected a finite number, got {v!r}")
        if self.rest_length_m <= 0 or self.pulley_radius_m <= 0:
            raise ParamError("rig.rest_length_m", "rest length and pulley radius must be > 0")
        if not 0 < self.max_contraction < 0.5:
            raise ParamError("rig.max_contraction", f"must be in (0, 0.5), got {self.max_contraction}")
        if not 0 <= self.setup_contraction <= self.max_contraction:
            raise ParamError("rig.setup_contraction", "must be within [0, max_contraction]")
        if self.max_pressure_pa <= 0:
            raise ParamError("rig.max_pressure_pa", "must be > 0")
        if not 0 < self.max_angle_rad <= self.stroke_angle_rad:
            raise ParamError("rig.max_angle_rad",
                             f"must be in (0, {self.stroke_angle_rad:.4f}] (the muscles' contraction range)")

    @property
    def stroke_angle_rad(self) -> float:
        """Largest |φ| that keeps both muscles within 0 … max_contraction."""
        margin = min(self.setup_contraction, self.max_contraction - self.setup_contraction)
        return margin * self.rest_length_m / self.pulley_radius_m


@dataclass(frozen=True)
class LoadParams:
    """Arm and payload: gravity torque −(m_p·L + m_a·L_a)·g·sin φ (the arm hangs down at φ = 0)."""

    arm_length_m: float = 0.25
    payload_kg: float = 0.2
    arm_mass_kg: float = 0.1
    arm_com_m: float = 0.125
    arm_inertia_kgm2: float = 0.003  # about the shaft, without payload
    gravity_m_s2: float = 9.81


def _read_yaml(path: str | Path, section: str) -> dict:
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ParamError(section, f"cannot read {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ParamError(section, f"{path} is not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get(section), dict):
        raise ParamError(section, f"{path} has no '{section}:' mapping")
    return doc[section]


def _numbers(section: str, raw: dict, cls) -> dict:
    known = {f.name: f for f in fields(cls)}
    out = {}
    for k, v in raw.items():
        if k not in known:
            raise ParamError(f"{section}.{k}", "unknown key")
        if known[k].type in ("str",):
            out[k] = str(v)
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParamError(f"{section}.{k}", f"expected a finite number, got {v!r}")
        out[k] = float(v)
    return out


def load_muscle(path: str | Path) -> MuscleParams:
    raw = _read_yaml(path, "muscle")
    coeffs = raw.get("coefficients")
    if not isinstance(coeffs, dict):
        raise ParamError("muscle.coefficients", f"{path} has no coefficients a1…a6")
    vals = {}
    for k in COEFF_NAMES:
        v = coeffs.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParamError(f"muscle.coefficients.{k}", f"expected a finite number, got {v!r}")
        vals[k] = float(v)
    units = raw.get("units", {"pressure": "kPa", "contraction": "percent", "force": "N"})
    if units != {"pressure": "kPa", "contraction": "percent", "force": "N"}:
        raise ParamError("muscle.units", f"only kPa/percent/N coefficients are supported, got {units!r}")
    fmax = raw.get("max_force_n", 1500.0)
    if isinstance(fmax, bool) or not isinstance(fmax, (int, float)) or not fmax > 0:
        raise ParamError("muscle.max_force_n", f"expected a number > 0, got {fmax!r}")
    return MuscleParams(**vals, max_force_n=float(fmax), name=str(raw.get("name", "")))


def load_rig(path: str | Path) -> RigParams:
    return RigParams(**_numbers("rig", _read_yaml(path, "rig"), RigParams))


def load_load(path: str | Path) -> LoadParams:
    return LoadParams(**_numbers("load", _read_yaml(path, "load"), LoadParams))
