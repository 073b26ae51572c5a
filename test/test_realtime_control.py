"""The real-time graph as users run it (`demo`, no lockstep): its control stays within the degraded
goals, on a scenario it was not tuned on. The quiet-host goals are asserted in lockstep
(test_lockstep.py), where the host's load cannot move them; in real time the process scheduling
does, so this test holds the graph to degraded goals (those the headless loop meets with its
`loaded` delay profile, docs/performance.md): every step into ±0.5° within 0.8 s with at most
10 % overshoot, the sine within 1° RMS, never an inlet and an outlet open together.

Those goals assume the graph has the cores: beside two CPU hogs on 2 cores the processes graph
was measured at 106 % overshoot and 14.9° sine RMS (the controllers starve and close the valves on
stale data, the safe reaction). So the test first measures what else runs on the host and skips,
saying so, when other processes use more than a quarter of a core; lockstep is the check for a
loaded host."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from _infra import GraphNotReady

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
DEGRADED = {"settling_s": 0.8, "overshoot_pct": 10.0, "sine_rms_deg": 1.0}
BUSY_PCT = 25.0  # CPU used by other processes before the run [% of one core] above which the host is not free


def others_cpu_pct(seconds: float = 1.0) -> float:
    """CPU used on the host over ``seconds`` [% of one core], while this test waits."""
    import psutil
    return psutil.cpu_percent(interval=seconds) * psutil.cpu_count()


@pytest.mark.parametrize("config", ["composed", "processes"])
def test_realtime_graph_stays_within_the_degraded_goals(tmp_path, config):
    busy = others_cpu_pct()
    if busy > BUSY_PCT:
        pytest.skip(f"the host is busy ({busy:.0f} % of a core used by other processes): the real-time goals "
                    f"assume free cores (test_lockstep.py covers a loaded host)")
    (tmp_path / "rt.yaml").write_text(SCENARIO)
    out = tmp_path / "demo"
    res = subprocess.run([str(Path(sys.executable).parent / "pam-actuator"), "demo", "--config", config,
                          "--scenario", str(tmp_path / "rt.yaml"), "--out", str(out), "--no-bag", "--quiet",
                          "--json"], capture_output=True, text=True, timeout=600)
    if res.returncode != 0 and "graph not ready" in res.stderr:
        raise GraphNotReady(res.stderr[-1500:])
    assert res.returncode == 0, res.stderr[-3000:]
    m = json.loads(res.stdout.strip().splitlines()[-1])
    steps = [s for s in m["segments"] if s["kind"] == "step"][1:]  # [0] is the initial hold
    (sine,) = [s for s in m["segments"] if s["kind"] == "sine"]
    print(f"\n[{config}] others' CPU before {busy:.0f} %, host steal {m['loop']['host_cpu_steal_pct']:.1f} %:",
          [(s["settling_s"], round(s["overshoot_pct"], 1)) for s in steps], "sine RMS", sine["rms_error_deg"])
    assert len(steps) == 3
    for s in steps:
        assert s["settling_s"] is not None and s["settling_s"] <= DEGRADED["settling_s"], s
        assert s["overshoot_pct"] <= DEGRADED["overshoot_pct"], s
    assert sine["rms_error_deg"] <= DEGRADED["sine_rms_deg"], sine
    assert m["safety"]["inlet_outlet_overlaps"] == 0
    assert m["parameters_refused"] == []
