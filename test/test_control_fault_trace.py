"""The pressure loop's flight recorder (control/fault_trace.py): it keeps the last seconds, its
file reads back as written, and a replay of it through a fresh loop finds what the loop found
(a stuck-open inlet) and nothing in a fault-free hold; `pam-actuator fault-trace` shows it. Locked
arm, simulated time: deterministic."""
from __future__ import annotations

import math

import pytest

from pam_actuator_ros.cli.main import main
from pam_actuator_ros.control.closed_loop import default_actuator
from pam_actuator_ros.control.fault_trace import FaultTrace, read_csv, replay, replay_header, write_csv
from pam_actuator_ros.control.params import REGULATOR_PARAMS
from pam_actuator_ros.control.pressure_loop import PressureLoop
from pam_actuator_ros.control.valves import M1_IN
from pam_actuator_ros.params import validate
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant import Plant, PlantParams
from pam_actuator_ros.plant.core import PlantFaults

ACT = default_actuator()
ATM = ACT.rig.atmospheric_pressure_pa
RP = validate(REGULATOR_PARAMS, {})
DT = 0.002


@pytest.mark.core
def test_the_trace_keeps_the_last_seconds_and_the_newest_files(tmp_path):
    trace = FaultTrace(seconds=0.5, max_files=2)
    for i in range(500):
        trace.sample(i * DT, i * DT - 0.001, 1e5, 2e5, 0.1, (1e5, 2e5), 0)
        if i % 10 == 0:
            trace.write(i * DT, M1_IN)
    t_end = 499 * DT
    assert min(r[0] for r in trace.rows) >= t_end - 0.5 - DT  # nothing older than its seconds
    assert sum(r[1] == "sample" for r in trace.rows) == 251  # 0.5 s at 500 Hz, both ends
    for k in range(3):
        trace.keep(write_csv(tmp_path / f"trace_{k}.csv", trace.take(), []))
    assert sorted(f.name for f in tmp_path.iterdir()) == ["trace_1.csv", "trace_2.csv"]  # the oldest deleted
    off = FaultTrace(seconds=0.0)
    off.sample(0.0, 0.0, 1e5, 1e5, 0.0, None, None)
    off.write(0.0, 1)
    assert not off.rows and off.take() is None


@pytest.mark.core
def test_a_trace_file_reads_back_as_written(tmp_path):
    trace = FaultTrace(seconds=1.0)
    trace.sample(1.0, 0.998, 250e3, 260e3, -0.05, (255e3, 265e3), M1_IN)
    trace.write(1.0, M1_IN)
    trace.sample(1.002, 1.0, 251e3, 260e3, -0.05, None, None)  # only watched: no set-point, no decision
    path = write_csv(tmp_path / "t.csv", trace.take(), ["detected: something", "second line"])
    assert path.read_text().startswith("# detected: something\n# second line\nt_s,kind,")
    rows = read_csv(path)
    assert [r["kind"] for r in rows] == ["sample", "write", "sample"]
    assert rows[0]["taken_s"] == 0.998 and rows[0]["bits"] == M1_IN and rows[0]["set_point_2_pa"] == 265e3
    assert rows[1]["bits"] == M1_IN and rows[1]["p1_pa"] is None
    assert rows[2]["bits"] is None and math.isnan(rows[2]["set_point_1_pa"])


@pytest.mark.core
def test_a_trace_file_appears_whole_or_not_at_all(tmp_path):
    """A reader watching the directory (the graph fault test) once replayed a file mid-write."""
    target = tmp_path / "fault_trace_x.csv"
    seen_while_writing = []

    def rows():
        for i in range(3):
            seen_while_writing.append(target.exists())
            yield (float(i), "write", "", "", "", "", "", "", 1)

    write_csv(target, rows(), ["h"])
    assert seen_while_writing == [False, False, False] and len(read_csv(target)) == 3
    assert [f.name for f in tmp_path.iterdir()] == [target.name]  # no partial file left


def recorded_hold(faults, seed, seconds=3.0, at=1.0, swing=30e3, stall_every=0.1, gap=0.04, hold=0.012):
    """The loop regulating moving set-points (300 kPa ±``swing``, 0.7 Hz) on a plant whose arm
    cannot move, recorded as the valve driver records it: each sample with the loop's decision, each
    write. Every ``stall_every`` s the samples stall for ``gap`` and the driver's watchdog closes the
    valves ``hold`` into it (max_open_time): a write no sample decided, which the air balance must
    be told of (ignored, it reported stuck valves: test_control_drift). ``faults`` from ``at`` s; the
    trace is taken 10 ms after the first detection (the driver's next watchdog tick) or at the end.
    Returns (the loop's drift detections and reading steps, the trace's rows)."""
    plant = Plant(ACT, PlantParams(), seed=seed)
    plant.phi_limit = 0.0
    plant._k = plant._constants()
    plant.reset(0.0, 0.0, 300e3, 300e3)
    loop, trace = PressureLoop(ACT, RP), FaultTrace(seconds=2.0)
    found, written, stall_at = [], None, stall_every
    while plant.t < seconds:
        if faults and plant.t >= at and plant.faults == PlantFaults():
            plant.faults = PlantFaults(**faults)
        if plant.t >= stall_at:
            plant.advance(hold)
            plant.set_valves(0)
            loop.wrote(plant.t, 0)
            trace.write(plant.t, 0)
            written = 0
            plant.advance(gap - hold)
            stall_at += stall_every
        else:
            plant.advance(DT)
        t, m = plant.t, plant.measure()
        dp = swing * math.sin(2 * math.pi * 0.7 * t)
        loop.set_point(300e3 + dp, 300e3 - dp)
        (drifts, _, steps), sp = loop.fault_counts, loop.set_points
        bits = loop.update(t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle)
        trace.sample(t, t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle, sp, bits)
        if loop.drift.detections > drifts:
            found.append(loop.drift.last)
        if loop.reading.detections > steps:
            found.append(loop.reading.last)
        if found and t >= found[0][0] + 0.01:
            break
        if bits != written:  # the driver writes a change (and refreshes, left out here)
            trace.write(t, bits)
            written = bits
        plant.set_valves(bits)
    return found, trace.take()


@pytest.mark.core
@pytest.mark.parametrize("seed", range(4))
def test_a_replay_of_the_trace_finds_what_the_loop_found(tmp_path, seed):
    found, rows = recorded_hold({"valve_stuck_open": M1_IN}, seed)
    assert found, "the stuck-open inlet was not detected by the loop itself"
    path = write_csv(tmp_path / "stuck.csv", rows, [])
    again = replay(read_csv(path), PressureLoop(ACT, RP))
    assert again, "the replay found nothing"
    assert again[0][1] == found[0][1]  # the same message (the same rate: the window is inside the trace)
    assert abs(again[0][0] - found[0][0]) < 1e-9


@pytest.mark.core
@pytest.mark.parametrize("seed", range(3))
def test_a_replay_finds_a_reading_step_too(tmp_path, seed):
    """A transducer whose reading jumps by 100 kPa (a bias arriving) between two samples: the loop's
    reading-step check fires, and the replay, which runs the loop's own update on the recorded decisions, fires
    it again at the same sample."""
    found, rows = recorded_hold({"pressure_bias_1_pa": 100e3}, seed, at=1.05)  # not across a stall (not judged)
    assert found and "muscle 1" in found[0][1], f"the loop itself found {found}"
    again = replay(read_csv(write_csv(tmp_path / "bias.csv", rows, [])), PressureLoop(ACT, RP))
    assert again and again[0] == found[0]


@pytest.mark.core
@pytest.mark.parametrize("seed", range(4))
def test_a_replay_of_a_fault_free_hold_finds_nothing(tmp_path, seed):
    found, rows = recorded_hold({}, seed)
    assert not found
    assert replay(read_csv(write_csv(tmp_path / "free.csv", rows, [])), PressureLoop(ACT, RP)) == []


def trace_file(tmp_path, faults, seed=0):
    """A stuck-inlet (or fault-free) hold's trace with the header the driver writes."""
    _, rows = recorded_hold(faults, seed)
    files = config_file("muscle_mas20.yaml"), config_file("rig.yaml")
    header = ["a hold on the locked plant", *replay_header(*files, RP)]
    return write_csv(tmp_path / "fault_trace_test.csv", rows, header)


@pytest.mark.core
def test_the_fault_trace_command_replays_a_trace_and_shows_its_closed_stretches(tmp_path, capsys):
    path = trace_file(tmp_path, {"valve_stuck_open": M1_IN})
    assert main(["fault-trace", str(path), "--plot", str(tmp_path / "t.png")]) == 0
    out = capsys.readouterr().out
    assert "# a hold on the locked plant" in out and "regulator:" not in out  # the header, less the replay's lines
    assert "replayed: " in out and "muscle 1: gains" in out.split("replayed: ")[1].splitlines()[0]
    stretches = out.split("muscle 1: ")[-1].split("muscle 2:")[0]  # the stuck inlet rises in its closed stretches
    slopes = [float(line.split()[-2]) for line in stretches.splitlines()[1:] if line.strip()]
    assert slopes and max(slopes) > 50.0, stretches
    assert (tmp_path / "t.png").stat().st_size > 10_000
    # a check changed for the replay: with the balance and rate thresholds out of reach, nothing is found
    assert main(["fault-trace", str(path), "--set", "drift.leak_error=1e7", "--set", "drift.rise_error=1e7"]) == 0
    assert "replayed with drift.leak_error=1e7, drift.rise_error=1e7: no detection" in capsys.readouterr().out


@pytest.mark.core
def test_the_fault_trace_command_refuses_what_it_cannot_judge(tmp_path, capsys):
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    assert main(["fault-trace", str(other)]) == 2
    assert "not a valve driver's fault trace" in capsys.readouterr().err
    assert main(["fault-trace", str(tmp_path / "missing.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    path = trace_file(tmp_path, {})
    assert main(["fault-trace", str(path), "--set", "drift.setle=0.02"]) == 2
    assert "--set 'drift.setle=0.02'" in capsys.readouterr().err
    assert main(["fault-trace", str(path), "--set", "drift.settle=-1"]) == 2
    assert "drift.settle" in capsys.readouterr().err


@pytest.mark.core
@pytest.mark.parametrize("seed", range(3))
def test_a_replay_finds_a_plausibility_trip_too(tmp_path, seed):
    """A lost supply: the open inlet does not fill, which the plausibility check sees (0.3 s of it)
    about when the air balance does; the replay finds the trip as well as the balance's loss."""
    _, rows = recorded_hold({"supply_loss": True}, seed)
    again = replay(read_csv(write_csv(tmp_path / "supply.csv", rows, [])), PressureLoop(ACT, RP))
    assert any(m.startswith("pressure not following valves (") and "inlet open, pressure not rising" in m
               for _, m in again), again
