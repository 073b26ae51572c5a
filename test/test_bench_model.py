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
