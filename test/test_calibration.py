"""Calibration: recovery of known coefficients, quality on the shipped data (in-sample and held-out), CLI."""
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from pam_actuator_ros.cli.main import main
from pam_actuator_ros.model import Muscle, load_muscle
from pam_actuator_ros.model.calibration import (
    COEFF_NAMES,
    DataError,
    ForceMap,
    evaluate,
    fit,
    holdout,
    model_force,
    read_force_map,
)
from pam_actuator_ros.paths import data_file

pytestmark = pytest.mark.simtime  # fits on data, no timing: beside the real-time tests
DATA = data_file("dmsp20_300_force_map.csv")
TRUE = {"a1": 0.13, "a2": 400.0, "a3": -0.5, "a4": -0.09, "a5": 2.7, "a6": -300.0}


def synthetic(noise=0.0, seed=0):
    p, k = np.meshgrid(np.arange(50.0, 701.0, 50.0), np.arange(0.5, 28.0, 1.5))
    p, k = p.ravel(), k.ravel()
    f = model_force([TRUE[c] for c in COEFF_NAMES], p, k)
    f = f + np.random.default_rng(seed).normal(0, noise, f.size)
    return ForceMap(p, k, np.where(f > 0, f, 0.0))


def test_recovers_known_coefficients_with_slack_rows():
    fm = synthetic()
    assert (~fm.taut).sum() > 50  # a good share of the rows is slack
    r = fit(fm)
    for c in COEFF_NAMES:
        assert r.coefficients[c] == pytest.approx(TRUE[c], rel=1e-6), c
    assert r.r2 > 1 - 1e-12 and r.n == fm.taut.sum() and r.n_slack == (~fm.taut).sum()


def test_recovers_coefficients_from_noisy_data():
    r = fit(synthetic(noise=3.0, seed=1))
    for c in COEFF_NAMES:
        assert r.coefficients[c] == pytest.approx(TRUE[c], rel=0.05), c
    assert r.rmse_n == pytest.approx(3.0, rel=0.2)


@pytest.mark.core
def test_fit_statistics_follow_their_definitions():
    """SSE, R², adjusted R² and RMSE recomputed by hand from the returned coefficients: the RMSE
    divides by n − 6 (Matlab cftool), which at n = 39 is 9 % above the plain RMSE over n."""
    fm = read_force_map(DATA)
    r = fit(fm)
    t = fm.taut
    f = fm.force_n[t]
    res = f - model_force([r.coefficients[c] for c in COEFF_NAMES], fm.pressure_kpa[t], fm.contraction_pct[t])
    sse = float(res @ res)
    sst = float(((f - f.mean()) ** 2).sum())
    n = int(t.sum())
    assert r.sse == pytest.approx(sse, rel=1e-12)
    assert r.r2 == pytest.approx(1 - sse / sst, rel=1e-12)
    assert r.adj_r2 == pytest.approx(1 - (sse / sst) * (n - 1) / (n - 6), rel=1e-12)
    assert r.rmse_n == pytest.approx((sse / (n - 6)) ** 0.5, rel=1e-12)
    assert r.rmse_n != pytest.approx((sse / n) ** 0.5, rel=0.01)


@pytest.mark.core
def test_held_out_scores_by_hand():
    """evaluate(): RMSE over n (no degrees of freedom) and R² on rows a fit never saw, hand-computed:
    forces 100, 200, 300, 400 N against a model off by +5, −5, +5, −5 N -> RMSE 5 N, R² = 1 − 100/50000."""
    c = dict(a1=0.0, a2=0.0, a3=0.0, a4=0.0, a5=1.0, a6=0.0)  # F = p (kPa -> N), whatever the contraction
    fm = ForceMap(np.array([105.0, 195.0, 305.0, 395.0]), np.array([1.0, 2.0, 3.0, 4.0]),
                  np.array([100.0, 200.0, 300.0, 400.0]))
    h = evaluate(c, fm)
    assert h["n"] == 4
    assert h["rmse_n"] == pytest.approx(5.0, rel=1e-12)
    assert h["r2"] == pytest.approx(1 - 100.0 / 50000.0, rel=1e-12)


def test_slack_rows_are_not_measured_zeros():
    """Treating slack rows as F = 0 measurements would bias the fit; the hinge keeps it exact."""
    fm = synthetic()
    c = [fit(fm).coefficients[q] for q in COEFF_NAMES]
    slack = ~fm.taut
    assert np.all(model_force(c, fm.pressure_kpa[slack], fm.contraction_pct[slack]) <= 1e-6)


def test_shipped_data_meets_table2_quality():
    r = fit(read_force_map(DATA))
    assert r.r2 >= 0.9995 and r.adj_r2 >= 0.9995 and r.rmse_n <= 8.0
    assert r.n == 39 and r.n_slack == 45
    assert r.sse == pytest.approx(np.sum(r.residuals ** 2))


@pytest.mark.parametrize("scheme", ["isobar", "kfold"])
def test_shipped_data_meets_quality_bar_on_held_out_rows(scheme):
    fm = read_force_map(DATA)
    h = holdout(fm, scheme, k=5, seed=0)
    assert h["n"] == fm.taut.sum()  # every tension row scored exactly once, by a fit that never saw it
    assert h["rmse_n"] <= 8.0 and h["r2"] >= 0.9995
    # honest: held out is worse than in-sample (same normalisation, RMSE over n)
    assert h["rmse_n"] > evaluate(fit(fm).coefficients, fm)["rmse_n"]


def test_holdout_on_exact_synthetic_data_is_exact():
    h = holdout(synthetic(), "isobar")
    assert h["rmse_n"] < 1e-6


def _write(tmp_path, text, name="d.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text,needle", [
    ("", "empty"),
    ("pressure_kpa,contraction_pct\n100,5\n", "missing column"),
    ("pressure_kpa,contraction_pct,force_n\n", "no data rows"),
    ("pressure_kpa,contraction_pct,force_n\n100,5,abc\n", "not a number"),
    ("pressure_kpa,contraction_pct,force_n\n100,5,nan\n", "not finite"),
    ("pressure_kpa,contraction_pct,force_n\n100,5,-3\n", "negative"),
    ("pressure_kpa,contraction_pct,force_n\n" + "".join(f"{p},{k},{100 + p - k}\n" for p in (100, 200) for k in (1, 5,
                                                                                                                 9)),
     "need more than"),
    ("pressure_kpa,contraction_pct,force_n\n" + "".join(f"300,{k},{500 - k}\n" for k in range(12)),
     "distinct pressures"),
])
def test_bad_input_one_line_exit_2(tmp_path, capsys, text, needle):
    rc = main(["calibrate", str(_write(tmp_path, text)), "--out", str(tmp_path / "o.yaml")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not (tmp_path / "o.yaml").exists()


def test_unreadable_inputs(tmp_path, capsys):
    bad = tmp_path / "bin.csv"
    bad.write_bytes(b"\xff\xfe\x00\x81\x00" * 20)
    for path in (tmp_path / "nope.csv", tmp_path, bad):
        rc = main(["calibrate", str(path), "--out", str(tmp_path / "o.yaml")])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("pam-actuator calibrate: error:"), err


def test_read_tolerates_spaces_and_optional_length(tmp_path):
    text = " pressure_kpa , length_m, contraction_pct ,force_n\n" + "".join(
        f"{p}, 0.3, {k}, {max(0.0, 3 * p - 40 * k)}\n" for p in (100, 200, 300) for k in (1, 5, 9, 13))
    fm = read_force_map(_write(tmp_path, text))
    assert fm.force_n.size == 12 and fm.taut.sum() == 10


def test_cli_writes_loadable_yaml_and_json(tmp_path):
    out, png = tmp_path / "m.yaml", tmp_path / "fit.png"
    proc = subprocess.run([sys.executable, "-m", "pam_actuator_ros.cli.main", "calibrate", str(DATA),
                           "--out", str(out), "--plot", str(png), "--json"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(obj) == {"coefficients", "units", "sse", "r2", "adj_r2", "rmse_n", "n"}
    assert set(obj["coefficients"]) == set(COEFF_NAMES)
    assert obj["units"] == {"pressure": "kPa", "contraction": "percent", "force": "N"}
    assert obj["r2"] >= 0.9995 and obj["rmse_n"] <= 8.0 and obj["n"] == 39
    for word in ("SSE", "R²", "adj. R²", "RMSE", "residuals per isobar", "675.00"):
        assert word in proc.stdout
    params = load_muscle(out)
    assert params.coefficients == obj["coefficients"]  # full precision round trip
    doc = yaml.safe_load(out.read_text())
    assert doc["fit"]["source"] == str(DATA) and doc["fit"]["n"] == 39
    assert doc["fit"]["r2"] == obj["r2"] and doc["muscle"]["max_force_n"] == 1500.0
    assert out.read_text().startswith(f"# Generated by: pam-actuator calibrate {DATA} --out {out}")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    Muscle(params).force(600e3, 0.1)


def test_cli_holdout_output(tmp_path, capsys):
    assert main(["calibrate", str(DATA), "--out", str(tmp_path / "m.yaml"), "--holdout", "--json"]) == 0
    out = capsys.readouterr().out
    obj = json.loads(out.strip().splitlines()[-1])
    assert "leave-one-isobar-out" in out and "5-fold" in out
    for h in obj["holdout"].values():
        assert h["rmse_n"] <= 8.0 and h["r2"] >= 0.9995


def test_shipped_config_was_produced_from_shipped_data():
    """config/muscle_mas20.yaml is the output of the command in its header on the shipped CSV."""
    from pam_actuator_ros.paths import config_file
    path = config_file("muscle_mas20.yaml")
    text = path.read_text()
    assert text.startswith("# Generated by: pam-actuator calibrate pam_actuator_ros/data/dmsp20_300_force_map.csv")
    c = fit(read_force_map(DATA)).coefficients
    got = load_muscle(path).coefficients
    # least_squares stops at its default xtol/ftol of 1e-8 (relative): below that the refit depends
    # on the CPU's floating-point path (an AMD host gave 2e-9…5e-8 against the file); 1e-6 still
    # tells these data from any other
    for k in COEFF_NAMES:
        assert got[k] == pytest.approx(c[k], rel=1e-6)


def test_read_force_map_rejects_directly():
    with pytest.raises(DataError):
        read_force_map("/nonexistent/x.csv")
