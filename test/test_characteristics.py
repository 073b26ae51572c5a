"""`pam-actuator characteristics`: every figure as PNG + CSV, and the shapes the paper describes."""
import csv

import numpy as np
import pytest

from pam_actuator_ros.cli.main import main

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

FILES = ["fig3_isobaric_force", "fig5_antagonistic_force", "fig6_torque_su600", "fig7_torque_su200",
         "stiffness_vs_angle"]


@pytest.fixture(scope="module")
def outdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ch")
    assert main(["characteristics", "--out", str(d)]) == 0
    return d


def _table(path):
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def test_all_files_written(outdir):
    for name in FILES:
        assert (outdir / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        header, data = _table(outdir / f"{name}.csv")
        assert data.shape[0] > 100 and data.shape[1] == len(header)
    assert (outdir / "stable_points.csv").is_file()


def test_fig3_isobars(outdir):
    header, data = _table(outdir / "fig3_isobaric_force.csv")
    assert header[1:] == [f"force_n_{p}kpa" for p in range(0, 601, 100)]
    f = data[:, 1:]
    assert np.all(np.diff(f, axis=1) >= 0) and np.all(np.diff(f, axis=0) <= 1e-9)
    assert f.max() <= 1500.0


def test_stable_points_balance(outdir):
    with (outdir / "stable_points.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    figs = {r["figure"] for r in rows}
    assert figs == {"fig5", "fig6", "fig7"}
    fig6 = [r for r in rows if r["figure"] == "fig6"]
    assert len(fig6) == 13  # 600/600 plus six lowered pressures on each side
    # the angle grows with the pressure difference (position ∝ pressure difference)
    diff = np.array([float(r["p1_kpa"]) - float(r["p2_kpa"]) for r in fig6])
    ang = np.array([float(r["angle_deg"]) for r in fig6])
    assert np.all(np.diff(ang[np.argsort(diff)]) > 0)


def test_stiffness_methods_as_in_paper(outdir):
    header, data = _table(outdir / "stiffness_vs_angle.csv")
    col = {h: data[:, i] for i, h in enumerate(header)}
    a = col["angle_deg"]
    centre = np.argmin(np.abs(a))
    at30 = np.argmin(np.abs(a - 30))
    classic, stiff, passive = (col[f"{m}_stiffness_nm_per_rad"] for m in ("classic", "stiff", "passive"))
    assert classic[at30] < classic[centre]  # classic: stiffness drops away from the centre
    assert stiff[at30] > stiff[centre]  # stiff set-up: stiffness grows with the angle
    assert stiff[centre] < classic[centre]  # … from a lower level (low set-up pressure)
    assert passive[at30] < classic[at30]  # the closed passive muscle loses pressure as it contracts
    for m in ("classic", "stiff", "passive"):
        p = np.concatenate([col[f"{m}_p1_kpa"], col[f"{m}_p2_kpa"]])
        assert np.nanmax(p) <= 600 + 1e-9 and np.nanmin(p) >= 0


def test_bad_config_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "m.yaml"
    bad.write_text("muscle: {coefficients: {a1: x}}\n")
    assert main(["characteristics", "--out", str(tmp_path), "--muscle", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "a1" in err
