"""`pam-actuator fault-trace FILE`: judge a fault trace the valve driver wrote when one of its
checks fired (fault_trace_<node>_<time>_<n>.csv, in the ROS log directory or beside bringup's and
the demo's logs). It replays the file through a fresh pressure loop, as the driver had it, and says
what the checks find there, the samples' delays and gaps, and per muscle the stretches with its
valves closed in the window before the detection with the pressure's slope in each: a stuck inlet
rises in all of them, a write that acted late bends the first samples of one. ``--set`` replays
with a check changed (drift.settle=0.02); ``--plot`` draws the trace."""
from __future__ import annotations

from pathlib import Path

from .main import UsageError


def add_arguments(p):
    p.add_argument("trace", help="a fault_trace_*.csv file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a pressure-loop parameter for the replay, e.g. drift.settle=0.02 (repeatable)")
    p.add_argument("--plot", metavar="PNG", help="draw the pressures, set-points, valves and sample delays")


def _overrides(pairs) -> dict:
    """KEY=VALUE pairs as typed values of the pressure loop's parameters (validated by loop_for)."""
    from ..control.params import REGULATOR_PARAMS
    types = {q.name: q.type for q in REGULATOR_PARAMS}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in types:
            raise UsageError(f"--set {pair!r}: expected KEY=VALUE with KEY one of the pressure loop's parameters "
                             f"({', '.join(sorted(n for n in types if n.startswith('drift.')))}, …)")
        kind = types[key]
        try:
            out[key] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
        except ValueError:
            raise UsageError(f"--set {pair!r}: {value!r} is not a {kind.__name__}") from None
    return out


def run(args) -> int:
    import numpy as np

    from ..control.fault_trace import closed_stretches, loop_for, read_csv, read_header, replay
    from ..params import ParamError
    path = Path(args.trace)
    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    header = read_header(path)
    if "regulator" not in header or "actuator" not in header:
        raise UsageError(f"{path}: not a valve driver's fault trace (no 'regulator' and 'actuator' lines)")
    try:
        loop = loop_for(header, _overrides(args.set))
    except ParamError as e:
        raise UsageError(str(e)) from None
    rows = read_csv(path)
    samples = [r for r in rows if r["kind"] == "sample"]
    if len(samples) < 2:
        raise UsageError(f"{path}: fewer than two samples")
    with path.open() as f:
        for line in f:
            if not line.startswith("#"):
                break
            if not line.startswith(("# actuator:", "# regulator:")):
                print(line.rstrip())
    found = replay(rows, loop)
    t_end = samples[-1]["t_s"]
    print(f"\n{len(samples)} samples over {t_end - samples[0]['t_s']:.3f} s; times below are seconds before the "
          f"last sample")
    print("replayed" + (f" with {', '.join(args.set)}" if args.set else "") + ": "
          + ("; ".join(f"{t - t_end:+.3f} s {m}" for t, m in found) if found else "no detection"))
    t = np.array([r["t_s"] for r in samples])
    wire = 1e3 * (t - np.array([r["taken_s"] for r in samples]))
    gaps = 1e3 * np.diff(t)
    print(f"sample delay on the wire [ms]: p50 {np.median(wire):.2f}, p99 {np.percentile(wire, 99):.2f}, "
          f"max {wire.max():.2f}; arrival gaps: p50 {np.median(gaps):.2f}, max {gaps.max():.1f} ms, "
          f"{int((gaps > 10).sum())} over 10 ms")
    t_det = found[0][0] if found else t_end
    window = loop.drift.drift.window
    for m in (0, 1):
        st = [s for s in closed_stretches(rows, loop, m, t_det - window) if s[0] <= t_det]
        print(f"muscle {m + 1}: {len(st)} closed stretches in the {window:g} s before "
              f"{'the detection' if found else 'the end'}" + (":" if st else ""))
        for t0, t1, n, slope in st:
            print(f"  {t0 - t_end:+.3f} … {t1 - t_end:+.3f} s  {n:4d} samples  {slope / 1e3:+8.1f} kPa/s")
    if args.plot:
        _plot(rows, samples, found, t_end, Path(args.plot))
        print(f"plot: {args.plot}")
    return 0


def _plot(rows, samples, found, t_end, out: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    t = np.array([r["t_s"] for r in samples]) - t_end
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True, height_ratios=(3, 3, 1.5))
    writes = [(r["t_s"] - t_end, r["bits"]) for r in rows if r["kind"] == "write"]
    for m, ax in enumerate(axes[:2]):
        key = "p1_pa" if m == 0 else "p2_pa"
        ax.plot(t, [r[key] / 1e3 for r in samples], lw=0.8, label="pressure (gauge)")
        ax.plot(t, [r[f"set_point_{m + 1}_pa"] / 1e3 for r in samples], "k--", lw=0.8, label="set-point")
        inlet, outlet = (0x1, 0x2) if m == 0 else (0x4, 0x8)
        for (w0, bits), (w1, _) in zip(writes, writes[1:] + [(0.0, 0)]):
            if bits & inlet:
                ax.axvspan(w0, w1, color="tab:green", alpha=0.25, lw=0)
            elif bits & outlet:
                ax.axvspan(w0, w1, color="tab:red", alpha=0.25, lw=0)
        for td, _ in found:
            ax.axvline(td - t_end, color="k", lw=1)
        ax.set_ylabel(f"muscle {m + 1} [kPa]")
        ax.legend(loc="upper left", fontsize=8, title="green: inlet written open, red: outlet", title_fontsize=8)
    axes[2].plot(t, 1e3 * (np.array([r["t_s"] for r in samples]) - np.array([r["taken_s"] for r in samples])),
                 ".", ms=2, label="on the wire")
    axes[2].plot(t[1:], 1e3 * np.diff(t), ".", ms=2, label="since the last sample")
    axes[2].set_ylabel("sample [ms]")
    axes[2].legend(loc="upper left", fontsize=8)
    axes[2].set_xlabel("time before the last sample [s]" + ("; black line: a detection of the replay" if found else ""))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
