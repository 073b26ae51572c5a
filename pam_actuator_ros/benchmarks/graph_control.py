"""`bench graph_control [--config composed|processes] [--trials N]`: the real-time graph as users
run it (`demo`, no lockstep) on a scenario the controller was not tuned on, N runs, each against
the degraded goals: every step into ±0.5° within 1 s with at most 20 % overshoot, the sine within
1.5° RMS, no fault report, never an inlet and an outlet open together.

Why a benchmark and not a test: in real time the host's scheduling moves these figures. On a
quiet 2-core host (steal 0-1.1 %) 4 of 11 runs missed the earlier goals (10 %, 0.8 s, 1°): the
graph's own processes share two cores, and a process of the loop not scheduled for 30-40 ms
leaves the pressures frozen while the arm moves (docs/performance.md). A later run quiet by host
steal (0.7 %) and the other processes' CPU (0 %) overshot 26 %; a run of this benchmark soon after
(steal 2.8 %) had a loop period p99 error of 16 ms, against 3.5-6.5 ms in quiet runs. The
deterministic control claims are asserted in lockstep (test_lockstep.py);
this prints each run with its host steal, the CPU other processes used, and the loop's period p99
error, so a miss can be told from a busy host. Prints, asserts nothing."""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

SCENARIO = textwrap.dedent("""\
    description: real-time check, two steps and a sine the controller was not tuned on
    duration: 10.0
    events:
      - {t: 0.0, angle_deg: 0.0, stiffness: 22.0, method: stiffness}
      - {t: 1.0, angle_deg: 12.0}
      - {t: 3.0, angle_deg: -8.0}
      - {t: 5.0, angle_deg: 0.0}
      - {t: 6.0, sine: {amplitude_deg: 15.0, frequency_hz: 0.7, offset_deg: 0.0, duration: 4.0}}
    """)
DEGRADED = {"settling_s": 1.0, "overshoot_pct": 20.0, "sine_rms_deg": 1.5}


def _cpu():
    """(host busy CPU s, this process's and its waited-for children's CPU s, wall); the host steal
    comes with each demo's own metrics."""
    import psutil
    t = psutil.cpu_times()
    own = sum(resource.getrusage(w).ru_utime + resource.getrusage(w).ru_stime
              for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    busy = t.user + t.nice + t.system + getattr(t, "irq", 0.0) + getattr(t, "softirq", 0.0)
    return busy, own, time.monotonic()


def others_pct(before, after) -> float:
    """CPU used by processes outside this one's tree between two _cpu() readings [% of a core]."""
    wall = max(after[2] - before[2], 1e-6)
    return 100.0 * max((after[0] - before[0]) - (after[1] - before[1]), 0.0) / wall


def verdict(m: dict) -> tuple[bool, dict]:
    """(meets the degraded goals, the figures) of one demo's metrics."""
    steps = [s for s in m["segments"] if s["kind"] == "step"][1:]  # [0] is the initial hold
    (sine,) = [s for s in m["segments"] if s["kind"] == "sine"]
    reports = m["safety"]["fault_reports"]
    fig = {"settling_s": [s["settling_s"] for s in steps],
           "overshoot_pct": [round(s["overshoot_pct"], 1) for s in steps],
           "sine_rms_deg": round(sine["rms_error_deg"], 2), "fault_reports": reports,
           "overlaps": m["safety"]["inlet_outlet_overlaps"]}
    ok = (all(s is not None and s <= DEGRADED["settling_s"] for s in fig["settling_s"])
          and all(o <= DEGRADED["overshoot_pct"] for o in fig["overshoot_pct"])
          and sine["rms_error_deg"] <= DEGRADED["sine_rms_deg"] and fig["overlaps"] == 0
          and not (reports["drift_detections"] or reports["plausibility_trips"] or reports["reading_steps"]
                   or reports.get("torque_check_trips")))
    return ok, fig


def run(args) -> dict:
    config = args.config
    trials = max(1, int(getattr(args, "trials", 3)))
    exe = str(Path(sys.executable).parent / "pam-actuator")
    met, worst_over, worst_sine, steals = 0, [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        scenario = Path(tmp) / "graph_control.yaml"
        scenario.write_text(SCENARIO)
        for i in range(trials):
            before = _cpu()
            res = subprocess.run([exe, "demo", "--config", config, "--scenario", str(scenario), "--out",
                                  str(Path(tmp) / f"run{i}"), "--no-bag", "--quiet", "--json"],
                                 capture_output=True, text=True, timeout=600)
            others = others_pct(before, _cpu())
            if res.returncode != 0:
                print(f"[graph_control] run {i + 1}: demo exited {res.returncode}: {res.stderr[-300:]}", flush=True)
                continue
            m = json.loads(res.stdout.strip().splitlines()[-1])
            ok, fig = verdict(m)
            met += ok
            steal = m["loop"]["host_cpu_steal_pct"]
            steals.append(steal)
            worst_over.append(max(fig["overshoot_pct"]))
            worst_sine.append(fig["sine_rms_deg"])
            print(f"[graph_control] {config} run {i + 1}: {'meets' if ok else 'MISSES'} the degraded goals; "
                  f"host steal {steal:.1f} %, others' CPU {others:.0f} % of a core, loop period p99 error "
                  f"{m['loop'].get('period_p99_error_ms') or float('nan'):.1f} ms; {fig}", flush=True)
    out = {"config": config, "runs": trials, "met": met}
    if worst_over:
        out.update(worst_overshoot_pct_median=float(np.median(worst_over)), worst_overshoot_pct_max=max(worst_over),
                   sine_rms_deg_median=float(np.median(worst_sine)), sine_rms_deg_max=max(worst_sine),
                   host_steal_pct_max=max(steals))
    return out
