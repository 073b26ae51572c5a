"""`pam-actuator bench model --json`: shape of the output (numbers are printed, not asserted)."""
import json
import math

import pytest

from pam_actuator_ros.cli.main import main

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)


def test_bench_model_json(capsys):
    assert main(["bench", "model", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(obj) == {"force_evals_per_s", "inverse_solves_per_s"}
    assert all(isinstance(v, float) and math.isfinite(v) and v > 0 for v in obj.values())


def test_soak_judges_the_steps_of_a_cycle():
    """The soak's step figures on a hand-made trace: cycle 1's steps (40 s, 42.5 s, 45 s, 47.5 s:
    −15°, 0°, 15°, 5°), each reached 0.2 s after it was commanded, the 15° step with 1° beyond."""
    from pam_actuator_ros.benchmarks.soak import STEPS, cycle_steps
    t0 = 100.0  # the scenario's start on the trace's clock
    rows, previous = [], 0.0
    for j, target in enumerate(STEPS):
        start = 40.0 + 2.5 * j
        for k in range(250):  # 10 ms samples
            t = start + k * 0.01
            if t < start + 0.2 - 1e-9:
                deg = previous
            elif j == 2 and t < start + 0.3 - 1e-9:
                deg = target + 1.0  # an overshoot of 1° for 0.1 s
            else:
                deg = target
            rows.append((t0 + t, math.radians(deg)))
        previous = target
    steps = cycle_steps(rows, t0, cycle=1)
    assert [s["step_deg"] for s in steps] == [-15.0, 15.0, 15.0, -10.0]
    assert [s["settling_s"] for s in steps] == [0.2, 0.2, 0.3, 0.2]
    assert steps[2]["overshoot_pct"] == pytest.approx(100.0 / 15.0, abs=1e-3)
    assert all(s["ss_error_max_deg"] == 0.0 for s in steps)
    assert cycle_steps(rows, t0, cycle=2) == [dict(s, settling_s=None, overshoot_pct=None, ss_error_deg=None,
                                                   ss_error_max_deg=None, limit_cycle_pp_deg=None)
                                              for s in steps]  # no data for cycle 2
