"""The pressure loop's flight recorder: the last seconds of what it read and what was written.

A check that closes valves (or warns) judges a second of samples; its message alone cannot say
whether the air really moved as it claims, or whether a sample that came late or a write that
acted late bent its window. So the valve driver keeps every pressure sample and every write of the
last ``seconds`` here and writes them to a CSV when a check fires, for the detection to be judged
afterwards from the samples that made it. Pure: times are arguments, pressures gauge Pa.
"""
from __future__ import annotations

import csv
import json
import math
import os
from collections import deque
from pathlib import Path

#: a ``sample`` row: when it arrived (t_s), when it was taken (taken_s), the gauge pressures, the
#: arm angle, the set-points in force and the loop's decision (bits; empty with NaN set-points: the
#: loop only watched); a ``write`` row: the valve bits written to the bus at t_s
COLUMNS = ("t_s", "kind", "taken_s", "p1_pa", "p2_pa", "phi_rad", "set_point_1_pa", "set_point_2_pa", "bits")


class FaultTrace:
    """The rows of the last ``seconds`` (0: nothing kept); of the files written, the newest
    ``max_files`` are kept (the oldest deleted, as a rotating log: a long run's latest faults are
    always traced, on a bounded disk)."""

    def __init__(self, seconds: float, max_files: int = 20):
        self.seconds, self.max_files = seconds, max_files
        self.rows: deque[tuple] = deque()
        self.files = 0
        self.written: deque[Path] = deque()

    def sample(self, t: float, taken: float, p1: float, p2: float, phi: float, set_points, decided: int | None):
        """A pressure sample and what the loop made of it: its ``set_points`` and ``decided`` bits
        (both None: the loop was not driving, only watching)."""
        if self.seconds <= 0.0:
            return
        sp1, sp2 = set_points if set_points is not None else (math.nan, math.nan)
        self.rows.append((t, "sample", taken, p1, p2, phi, sp1, sp2, "" if decided is None else int(decided)))
        while self.rows and self.rows[0][0] < t - self.seconds:
            self.rows.popleft()

    def write(self, t: float, bits: int):
        if self.seconds > 0.0:
            self.rows.append((t, "write", "", "", "", "", "", "", int(bits)))

    def take(self) -> list[tuple] | None:
        """A copy of the rows kept, for one file (call it under the lock the recording thread
        holds); None when nothing is kept."""
        if self.seconds <= 0.0:
            return None
        self.files += 1
        return list(self.rows)

    def keep(self, path: Path):
        """``path`` was written: the oldest files beyond ``max_files`` are deleted."""
        self.written.append(Path(path))
        while len(self.written) > self.max_files:
            self.written.popleft().unlink(missing_ok=True)


def write_csv(path: Path, rows, header: list[str]) -> Path:
    """Written under a temporary name and renamed: whoever watches the directory (a test, a log
    collector) sees a whole file or none (a reader once replayed 128 of 998 rows, mid-write)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(path.name + ".part")
    with part.open("w", newline="") as f:
        for line in header:
            f.write(f"# {line}\n")
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows(rows)
    os.replace(part, path)
    return path


def replay_header(muscle_file: str, rig_file: str, regulator: dict) -> list[str]:
    """The header lines a replay needs (loop_for): the actuator's files and the loop's parameters."""
    return ["actuator: " + json.dumps({"muscle_file": str(muscle_file), "rig_file": str(rig_file)}),
            "regulator: " + json.dumps(regulator)]


def read_header(path: str | Path) -> dict[str, str]:
    """The ``# key: value`` lines of a trace (``actuator`` and ``regulator`` are JSON), first key kept."""
    out = {}
    with Path(path).open() as f:
        for line in f:
            if not line.startswith("# "):
                break
            key, _, value = line[2:].rstrip("\n").partition(": ")
            out.setdefault(key, value)
    return out


def loop_for(header: dict[str, str], overrides: dict | None = None):
    """A fresh PressureLoop as the driver that wrote the trace had it (its actuator files and
    regulator parameters from the header), with ``overrides`` of those parameters."""
    from ..model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
    from ..params import validate
    from .params import REGULATOR_PARAMS
    from .pressure_loop import PressureLoop
    files = json.loads(header["actuator"])
    act = RotaryActuator(Muscle(load_muscle(files["muscle_file"])), load_rig(files["rig_file"]),
                         load_load(files["rig_file"]))
    return PressureLoop(act, validate(REGULATOR_PARAMS, {**json.loads(header["regulator"]), **(overrides or {})}))


def read_csv(path: str | Path) -> list[dict]:
    """The rows of a trace as dicts (numbers as floats, bits as int), for judging it afterwards."""
    out = []
    with Path(path).open() as f:
        for row in csv.DictReader(line for line in f if not line.startswith("#")):
            out.append({k: (v if k == "kind" else int(v) if k == "bits" and v else float(v) if v else None)
                        for k, v in row.items()})
    return out


def replay(rows, loop) -> list[tuple[float, str]]:
    """Feed a trace's rows to ``loop`` (a fresh PressureLoop with the driver's actuator and
    parameters) as the driver fed its own, through ``PressureLoop.update`` with the decisions as
    recorded (until a check trips, those are what the checks were given); returns the detections
    (t, message) of its checks: closed-valve drift and air balance, plausibility, reading steps.
    What a detection rests on can then be judged, and a change of the check tried on it."""
    from .valves import actions_of
    found = []
    for r in rows:
        t = r["t_s"]
        if r["kind"] == "write":
            loop.wrote(t, r["bits"])
            continue
        p1, p2, phi, taken = r["p1_pa"], r["p2_pa"], r["phi_rad"], r["taken_s"]
        (drifts, _, steps), standing = loop.fault_counts, loop.plausibility.faults
        if r["bits"] is None:
            loop.observe(t, p1, p2, phi, taken)  # the loop only watched
        else:
            set_points = (r["set_point_1_pa"], r["set_point_2_pa"])
            if all(math.isfinite(x) for x in set_points):
                loop.set_point(*set_points)
            else:
                loop.set_points = None  # none in force: all closed, nothing judged
            loop.update(t, p1, p2, phi, taken=taken, decided=actions_of(r["bits"]))
        if loop.drift.detections > drifts:
            found.append(loop.drift.last)
        found += [(t, m) for m in loop.plausibility.faults if m not in standing]
        if loop.reading.detections > steps:
            found.append(loop.reading.last)
    return found


def closed_stretches(rows, loop, muscle: int, since: float) -> list[tuple[float, float, int, float]]:
    """Muscle ``muscle``'s (0, 1) stretches from ``since`` with both its valves written closed, as
    (first sample's time, last's, samples, slope [Pa/s] with the arm's motion removed as the
    drift check removes it): where a "rises / falls with its valves closed" came from. The samples
    the check skips after a closing (``drift.settle``) are skipped here too."""
    from .drift import _Interval  # the check's own sums: the same slope as it takes
    mask = 0x3 if muscle == 0 else 0xC
    settle, model = loop.drift.drift.settle, loop.drift.drift.model
    out, cur, closed_at = [], None, None

    def close_stretch():
        nonlocal cur
        if cur is not None and cur.n >= 3:
            stt, stx, _ = cur.centred()
            out.append((cur.t0, cur.t_end, int(cur.n), stx / stt if stt > 0 else math.nan))
        cur = None

    for r in rows:
        if r["kind"] == "write":
            if r["bits"] & mask:
                closed_at = None
                close_stretch()
            elif closed_at is None:
                closed_at = r["t_s"]
            continue
        if closed_at is None or r["t_s"] < since or r["t_s"] - closed_at < settle:
            continue
        p, phi = r["p1_pa" if muscle == 0 else "p2_pa"], r["phi_rad"]
        if not (math.isfinite(p) and math.isfinite(phi)):
            continue
        v = model.volume(float(loop.act.contractions(phi)[muscle]))
        if cur is None:
            cur = _Interval(r["t_s"], v, p)
        cur.add(r["t_s"], model.carried(p, v, cur.v0))
    close_stretch()
    return out
