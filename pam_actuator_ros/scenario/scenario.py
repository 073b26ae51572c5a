"""Scenario file: a duration and a list of timed events (see config/scenarios/default.yaml).

Event keys: ``t`` [s] (required), ``angle_deg``, ``stiffness`` [N·m/rad], ``method``,
``payload_kg``, ``sine: {amplitude_deg, frequency_hz, offset_deg, duration}``. Every event starts
a segment whose ``kind`` is ``sine`` (sine event), ``step`` (angle target changed),
``stiffness`` (only stiffness or method changed) or ``payload`` (only the payload changed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

METHODS = ("antagonistic", "passive_spring", "stiff", "stiffness")
EVENT_KEYS = {"t", "angle_deg", "stiffness", "method", "payload_kg", "sine"}
SINE_KEYS = {"amplitude_deg", "frequency_hz", "offset_deg", "duration"}


class ScenarioError(ValueError):
    """A malformed scenario; the message names the bad field."""


@dataclass(frozen=True)
class Sine:
    amplitude_deg: float
    frequency_hz: float
    offset_deg: float
    duration: float

    def angle_deg(self, tau: float) -> float:
        """Angle at time ``tau`` after the sine started; holds the end value afterwards."""
        tau = min(max(tau, 0.0), self.duration)
        return self.offset_deg + self.amplitude_deg * math.sin(2 * math.pi * self.frequency_hz * tau)


@dataclass(frozen=True)
class Segment:
    kind: str
    t_start: float
    t_end: float
    angle_deg: float | None  # angle target in force (None for sine segments)
    previous_angle_deg: float | None  # target before this segment (step size reference)
    stiffness: float | None
    method: str | None
    payload_kg: float | None
    sine: Sine | None = None


@dataclass(frozen=True)
class Scenario:
    duration: float
    segments: tuple

    def segment_at(self, t: float) -> Segment:
        for s in reversed(self.segments):
            if t >= s.t_start:
                return s
        return self.segments[0]

    def angle_deg(self, t: float) -> float | None:
        s = self.segment_at(t)
        return s.sine.angle_deg(t - s.t_start) if s.sine else s.angle_deg

    def set_points(self, t: float) -> dict:
        s = self.segment_at(t)
        return {"angle_deg": self.angle_deg(t), "stiffness": s.stiffness, "method": s.method,
                "payload_kg": s.payload_kg}


def _number(where: str, value, *, lo=None, hi=None, positive=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    value = float(value)
    if positive and value <= 0:
        raise ScenarioError(f"{where}: must be > 0, got {value}")
    if lo is not None and value < lo:
        raise ScenarioError(f"{where}: must be >= {lo}, got {value}")
    if hi is not None and value > hi:
        raise ScenarioError(f"{where}: must be <= {hi}, got {value}")
    return value


def parse_scenario(doc) -> Scenario:
    if not isinstance(doc, dict):
        raise ScenarioError("scenario: expected a mapping with 'duration' and 'events'")
    unknown = set(doc) - {"duration", "events", "description"}
    if unknown:
        raise ScenarioError(f"{sorted(unknown)[0]}: unknown top-level field")
    if "duration" not in doc:
        raise ScenarioError("duration: missing")
    duration = _number("duration", doc["duration"], positive=True)
    events = doc.get("events")
    if not isinstance(events, list) or not events:
        raise ScenarioError("events: expected a non-empty list")
    state = {"angle_deg": None, "stiffness": None, "method": None, "payload_kg": None}
    segments = []
    last_t = -math.inf
    for i, ev in enumerate(events):
        where = f"events[{i}]"
        if not isinstance(ev, dict):
            raise ScenarioError(f"{where}: expected a mapping, got {ev!r}")
        bad = set(ev) - EVENT_KEYS
        if bad:
            raise ScenarioError(f"{where}.{sorted(bad)[0]}: unknown field (known: {', '.join(sorted(EVENT_KEYS))})")
        if "t" not in ev:
            raise ScenarioError(f"{where}.t: missing")
        t = _number(f"{where}.t", ev["t"], lo=0.0)
        if t < last_t:
            raise ScenarioError(f"{where}.t: events must be in time order ({t} < {last_t})")
        if t >= duration:
            raise ScenarioError(f"{where}.t: {t} is not before the scenario's duration {duration}")
        last_t = t
        if len(ev) == 1:
            raise ScenarioError(f"{where}: an event needs at least one of angle_deg, stiffness, method, payload_kg, "
                                "sine")
        if "sine" in ev and "angle_deg" in ev:
            raise ScenarioError(f"{where}: give either angle_deg or sine, not both")
        previous = state["angle_deg"]
        angle_changed = False
        sine = None
        if "angle_deg" in ev:
            a = _number(f"{where}.angle_deg", ev["angle_deg"], lo=-90.0, hi=90.0)
            angle_changed = a != state["angle_deg"]
            state["angle_deg"] = a
        if "sine" in ev:
            s = ev["sine"]
            if not isinstance(s, dict):
                raise ScenarioError(f"{where}.sine: expected a mapping with {', '.join(sorted(SINE_KEYS))}")
            bad = set(s) - SINE_KEYS
            if bad:
                raise ScenarioError(f"{where}.sine.{sorted(bad)[0]}: unknown field")
            for k in ("amplitude_deg", "frequency_hz"):
                if k not in s:
                    raise ScenarioError(f"{where}.sine.{k}: missing")
            sine = Sine(amplitude_deg=_number(f"{where}.sine.amplitude_deg", s["amplitude_deg"], lo=0.0, hi=90.0),
                        frequency_hz=_number(f"{where}.sine.frequency_hz", s["frequency_hz"], positive=True, hi=20.0),
                        offset_deg=_number(f"{where}.sine.offset_deg", s.get("offset_deg", 0.0), lo=-90.0, hi=90.0),
                        duration=_number(f"{where}.sine.duration", s.get("duration", duration - t), positive=True))
            state["angle_deg"] = sine.angle_deg(sine.duration)  # held after the sine ends
        other_changed = False
        if "stiffness" in ev:
            state["stiffness"] = _number(f"{where}.stiffness", ev["stiffness"], positive=True, hi=1000.0)
            other_changed = True
        if "method" in ev:
            if ev["method"] not in METHODS:
                raise ScenarioError(f"{where}.method: {ev['method']!r} is not one of {', '.join(METHODS)}")
            state["method"] = ev["method"]
            other_changed = True
        payload_changed = False
        if "payload_kg" in ev:
            state["payload_kg"] = _number(f"{where}.payload_kg", ev["payload_kg"], lo=0.0, hi=20.0)
            payload_changed = True
        if sine is not None:
            kind = "sine"
        elif angle_changed:
            kind = "step"
        elif other_changed:
            kind = "stiffness"
        elif payload_changed:
            kind = "payload"
        else:
            kind = "step"  # the same angle commanded again: a (zero) step
        segments.append(dict(kind=kind, t_start=t, angle_deg=None if sine else state["angle_deg"],
                             previous_angle_deg=previous, stiffness=state["stiffness"], method=state["method"],
                             payload_kg=state["payload_kg"], sine=sine))
    if segments[0]["angle_deg"] is None and segments[0]["sine"] is None:
        raise ScenarioError("events[0]: the first event must set angle_deg (or a sine)")
    if segments[0]["stiffness"] is None:
        raise ScenarioError("events[0].stiffness: the first event must set the stiffness")
    out = []
    for i, s in enumerate(segments):
        t_end = segments[i + 1]["t_start"] if i + 1 < len(segments) else duration
        out.append(Segment(t_end=t_end, **s))
    return Scenario(duration=duration, segments=tuple(out))


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML: {e}") from None
    return parse_scenario(doc)
