"""`pam-actuator bench control --json`: shape of the output, one scenario (numbers are printed
by the benchmark; the claims about them are tested in test_control_closed_loop.py)."""
import math

import pytest

from pam_actuator_ros.benchmarks.control import measure

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)


def test_bench_control_reports_every_scenario_and_tuning():
    out = measure(scenarios=("target",))
    assert set(out) == {f"target.{t}.{m}" for t in ("defaults", "sim_yaml")
                        for m in ("settle_s_median", "settle_s_worst", "hold_err_deg_worst", "sine_rms_deg_median")}
    assert all(v is None or (isinstance(v, float) and math.isfinite(v) and v >= 0) for v in out.values())
    assert out["target.sim_yaml.sine_rms_deg_median"] > 0
