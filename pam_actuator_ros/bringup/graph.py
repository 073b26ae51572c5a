"""The node graph as separate processes, plus the CAN bridge when the bus is python-can-remote."""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from ..nodes.registry import HARDWARE_NODES, NODES, SPARE_ENV, hosts  # noqa: F401  (HARDWARE_NODES: for cli.bringup)
from ..realtime import may_lower_nice_to, set_nice

#: a spare is started this long after the graph's start or after its predecessor took over, and
#: at most one per SPARE_EVERY_S: its imports take a core for 0.3-1 s, kept away from a node's own
#: start and from each other on 2 cores
SPARE_AFTER_S, SPARE_EVERY_S = 2.0, 1.0
#: a spare waits at this nice value (its autogroup too) where it can be given its node's back when
#: it takes over (realtime.may_lower_nice_to): its imports (0.45 s of CPU) then take only what the
#: graph leaves. At nice 0, the step made a second after a respawn met the goals in 2 of 5 trials
#: (controller) and the pressure commands, 250 Hz otherwise, had gaps of 100-586 ms while it started.
SPARE_NICE = 19

NODE_ORDER = tuple(NODES)  # start order: the plant (devices on the bus) first, the controller last

# stop order, in stages: the valve driver first (it writes "all closed" on SIGINT), with every
# composed process that hosts it; then the command sources together (nothing they do can open a
# valve once the driver is gone); the plant (the devices on the bus) last. A stage's processes stop
# in parallel.
STOP_STAGES = (hosts("valve_driver"),
               tuple(n for n in reversed(NODE_ORDER) if n not in ("valve_driver", "simulated_plant")),
               ("simulated_plant",))
STOP_ORDER = tuple(n for stage in STOP_STAGES for n in stage)


class GraphError(RuntimeError):
    pass


def interrupt(proc: subprocess.Popen, timeout: float = 8.0) -> int:
    """Stop a process as a user's Ctrl-C would (our nodes close the valves on SIGINT; a process
    that is not spinning ignores SIGTERM), then SIGTERM, SIGABRT, SIGKILL; returns the exit code."""
    return interrupt_all([proc], timeout)[0]


def interrupt_all(procs: list[subprocess.Popen], timeout: float = 8.0) -> list[int]:
    """``interrupt`` for several processes at once: SIGINT to all, then each one still running
    after ``timeout`` gets SIGTERM, then SIGABRT (a node's fault handler writes its threads'
    tracebacks to its log: where it hung; before it, ``native_stacks``), then SIGKILL. Returns the
    exit codes in order."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout
    for p in procs:
        wait = max(0.0, deadline - time.monotonic())
        for then, next_wait in ((signal.SIGTERM, 3.0), (signal.SIGABRT, 2.0), (signal.SIGKILL, None)):
            try:
                p.wait(timeout=wait)
                break
            except subprocess.TimeoutExpired:
                if then == signal.SIGABRT:
                    native_stacks(p.pid)
                p.send_signal(then)
                wait = next_wait
        else:
            p.wait()  # after SIGKILL
    return [p.returncode for p in procs]


def native_stacks(pid: int, timeout: float = 30.0, why: str = "which did not stop when signalled") -> None:
    """Every thread's native stack of a hung process (gdb, where installed), written to the
    process's own stderr (its log): the Python tracebacks show only the call that did not return
    (a node's exit hung in rclpy's ``destroy_node``, 2026-12-24), not which lock it waits for, nor
    which thread holds it."""
    gdb = shutil.which("gdb")
    if not gdb:
        return
    try:
        with open(f"/proc/{pid}/fd/2", "a") as err:
            err.write(f"\n--- native stacks of process {pid}, {why} (gdb) ---\n")
            err.flush()
            cmd = [gdb, "-p", str(pid), "-batch", "-nx", "-iex", "set auto-load off", "-ex", "thread apply all bt"]
            subprocess.run(cmd, stdout=err, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, timeout=timeout)
    except (OSError, subprocess.SubprocessError):
        pass  # a diagnosis only: the stop goes on


def child_setup(nice: int | None = None):
    """preexec_fn for a node process: SIGINT at its default, and nice value ``nice`` (None: this
    process's) for the node and its autogroup (realtime.set_nice: in a session of its own, the
    node's own value alone does nothing). A shell's background job runs with SIGINT ignored and
    its children inherit that; Python then installs no handler, so a SIGINT that came before the
    node's own handler (during its imports) was lost and the node ran on for good (fresh-clone run
    IB, 2026-12-22: three nodes still running an hour later)."""
    def setup():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if nice is not None:
            try:
                set_nice(nice)
            except OSError:
                pass  # raising a nice value is allowed; an odd /proc goes on without
    return setup


def _close(proc: subprocess.Popen, log, kill: bool = False):
    """Stop a spare (it leaves at SIGINT within 0.1 s; ``kill``: SIGKILL, for a hung one, which
    does not answer SIGINT and holds nothing) and close its pipe and log."""
    if kill:
        proc.kill()
        proc.wait(timeout=10)
    else:
        interrupt(proc)
    proc.stdin.close()
    if log:
        log.close()


def _bin(name: str) -> str:
    exe = Path(sys.executable).parent / name
    return str(exe) if exe.exists() else name


class ParamsFileError(ValueError):
    """The graph's params file is unusable (the CLI prints it as one line)."""


def check_sections(params_file: Path, nodes) -> None:
    """Before anything starts: a section whose name matches none of the graph's nodes
    (``/**/valve_drivr:``), or a key its node does not declare (``command_timout``; in ``/**``:
    no node of the package), would be ignored by rclpy without a word; refuse the file instead."""
    from ..nodes._runtime import did_you_mean, foreign_keys, parameter_names
    doc = yaml.safe_load(Path(params_file).read_text()) or {}
    for key in doc:
        name = str(key).rstrip("/").rsplit("/", 1)[-1]
        if name not in nodes and name != "**":
            raise ParamsFileError(f"params file {params_file}: section '{key}' matches no node "
                                  f"(nodes: {', '.join(nodes)})")
        known = parameter_names(None if name == "**" or name not in NODES else name)
        for k in foreign_keys((doc[key] or {}).get("ros__parameters") or {}, known):
            who = "no node of pam_actuator_ros has" if name == "**" or name not in NODES else f"{name} has no"
            raise ParamsFileError(f"params file {params_file}: section '{key}': {who} parameter '{k}'"
                                  + did_you_mean(k, sorted(known)))


def node_file_params(params_file: Path, node: str) -> dict:
    """The parameters ``params_file`` gives ``node``: its ``/**`` section, then each ``…/<node>``
    section (a later one wins)."""
    doc = yaml.safe_load(Path(params_file).read_text()) or {}
    out = {}
    for key in ["/**"] + [k for k in doc if str(k).rstrip("/").rsplit("/", 1)[-1] == node]:
        out.update((doc.get(key) or {}).get("ros__parameters") or {})
    return out


def read_bus_settings(params_file: Path) -> dict:
    """The `can.*` parameters of the params file's `/**` section."""
    doc = yaml.safe_load(Path(params_file).read_text()) or {}
    common = (doc.get("/**") or {}).get("ros__parameters") or {}
    return {k: v for k, v in common.items() if k.startswith("can.")}


class NodeGraph:
    """Spawn nodes with one params file; ``namespace`` per actuator; logs go to ``log_dir``.

    When the params file says ``can.interface: remote`` a python-can-remote server is started on
    127.0.0.1 and its URL is handed to every node through a generated overlay params file.
    """

    def __init__(self, params_file, *, namespace="/pam", nodes=NODE_ORDER, log_dir=None, env=None,
                 overlay: dict | None = None, bridge=True, node_args: dict | None = None,
                 overlays=(), lockstep: bool = False, clock: str = "/clock",
                 spares: bool = False):
        """``overlay``: parameters for every node; ``node_args``: {node name: {param: value}};
        ``overlays``: params files loaded after ``params_file`` (e.g. `identify --out`);
        ``lockstep``: the plant steps with the controllers on /clock, every node on use_sim_time;
        ``clock``: that clock's topic (each arm of several in lockstep has its own plant and time);
        ``spares``: keep for each node a process that has made its imports and joined the DDS domain
        and builds the node when told (nodes._runtime.SPARE_ENV): `start_node` hands over to it
        (bringup --respawn: back 0.6-0.9 s after a kill, its 0.5-s delay included, not 1.2-2.7 s)."""
        self.params_file = Path(params_file)
        self.overlays = [Path(f) for f in overlays]
        for f in [self.params_file, *self.overlays]:  # before anything starts
            if not f.is_file():
                raise ParamsFileError(f"params file not found: {f}")
            check_sections(f, NODE_ORDER)
        self.namespace = namespace
        self.nodes = tuple(nodes)
        self.log_dir = Path(log_dir) if log_dir else None
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
        self.env["PYTHONUNBUFFERED"] = "1"
        # a node that ignores SIGINT and SIGTERM at stop gets SIGABRT before SIGKILL (interrupt_all):
        # with the fault handler on, its log then shows where every thread was
        self.env.setdefault("PYTHONFAULTHANDLER", "1")
        self.overlay = dict(overlay or {})
        self.want_bridge = bridge
        self.node_args = {n: dict(v) for n, v in (node_args or {}).items()}
        if self.log_dir and set(hosts("valve_driver")) & set(self.nodes):
            # the pressure loop's fault traces beside the node logs (nodes/valve_driver.py)
            self.node_args.setdefault("valve_driver", {}).setdefault("fault_trace.dir", str(self.log_dir))
        self.lockstep = lockstep
        self.clock = clock
        if lockstep:
            self.overlay["use_sim_time"] = True
            self.node_args.setdefault("simulated_plant", {})["lockstep"] = True
        # spares wait at SPARE_NICE only where they can be given the nodes' priority (this
        # process's) back
        self._nice = os.getpriority(os.PRIO_PROCESS, 0)
        self._lowly_spares = spares and may_lower_nice_to(self._nice)
        self.procs: dict[str, subprocess.Popen] = {}
        self.bridge = None
        self.channel = None
        self._overlay_file = None
        self._logs = {}
        self._exited_at: dict[str, float] = {}  # node -> when respawn() saw it exited
        self.spares = spares
        self._spares: dict[str, tuple] = {}  # node -> (its spare's Popen, log file)
        self._spare_due: dict[str, float] = {}  # node -> when its next spare may start
        self._spare_started = -1e9  # when the last spare started

    # --- start ------------------------------------------------------------------------------
    def start(self):
        bus = read_bus_settings(self.params_file)
        if self.want_bridge and bus.get("can.interface") == "remote":
            from ..bus.bridge import start_bridge
            self.bridge, self.channel = start_bridge()
            self.overlay["can.channel"] = self.channel
        doc = self.overlay_doc()
        if doc:
            d = self.log_dir or Path(os.environ.get("TMPDIR", "/tmp"))
            d.mkdir(parents=True, exist_ok=True)
            self._overlay_file = d / f"overlay-{os.getpid()}-{id(self)}.yaml"
            self._overlay_file.write_text(yaml.safe_dump(doc))
        for n in self.nodes:
            self.start_node(n)
        return self

    def tend_spares(self, say=print):
        """With ``spares``: start a spare for a node that has none, once SPARE_AFTER_S have passed
        since the start or since the last one took over; one at a time. A spare that exits by
        itself is not replaced (said once): that node then respawns as a new process."""
        if not self.spares:
            return
        now = time.monotonic()
        for n, (proc, _) in list(self._spares.items()):
            if proc.poll() is not None:
                self._close_spare(n)
                self._spare_due[n] = math.inf
                say(f"[bringup] {self.namespace}: the spare of {n} exited with code {proc.returncode}; "
                    f"{n} respawns as a new process")
        if now < self._spare_started + SPARE_EVERY_S:
            return
        for n in self.nodes:
            if n not in self._spares and now >= self._spare_due.setdefault(n, now + SPARE_AFTER_S):
                self._spares[n] = self._spawn(n, spare=True)
                self._spare_started = now
                return

    def overlay_doc(self) -> dict:
        """The generated params file's content: ``overlay`` as ``/**``, each ``node_args`` entry as
        ``/**/<node>``. A node section matches the node by name in whatever process hosts it (e.g.
        simulated_plant inside composed_rig). The file is loaded after the user's: a later file
        wins, also over node-specific sections (a `-p node:name:=value` override does not, in this rcl)."""
        doc = {f"/**/{n}": {"ros__parameters": dict(v)} for n, v in self.node_args.items() if v}
        if self.overlay:
            doc["/**"] = {"ros__parameters": dict(self.overlay)}
        return doc

    def command(self, name: str) -> list[str]:
        cmd = [_bin(name), "--ros-args", "-r", f"__ns:={self.namespace}", "--params-file", str(self.params_file)]
        for f in self.overlays:
            cmd += ["--params-file", str(f)]
        if self._overlay_file:
            cmd += ["--params-file", str(self._overlay_file)]
        if self.clock != "/clock":  # every node of this arm: the plant's publisher and each time source
            cmd += ["-r", f"/clock:={self.clock}"]
        return cmd

    def start_node(self, name: str):
        """Start (or start again) one node with the graph's parameters; its log is appended to.
        A ready spare (``spares``) takes over if there is one."""
        old = self._logs.pop(name, None)
        if old:
            old.close()
        spare = self._spares.pop(name, None)
        if spare and spare[0].poll() is None:
            try:
                if self._lowly_spares:  # the node's own priority back before it starts
                    set_nice(self._nice, spare[0].pid)
                spare[0].stdin.write(b"go\n")
                spare[0].stdin.flush()
                self.procs[name], self._logs[name] = spare
                self._spare_due[name] = time.monotonic() + SPARE_AFTER_S
                return self.procs[name]
            except OSError:  # it died just now (or kept its low priority): a new process instead
                pass
        if spare:
            _close(*spare)
        self.procs[name], self._logs[name] = self._spawn(name)
        return self.procs[name]

    def _spawn(self, name: str, spare: bool = False) -> tuple:
        """A node's process (or its spare) and its log file (None without ``log_dir``)."""
        out = None
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            tag = self.namespace.strip("/").replace("/", "_")
            out = open(self.log_dir / f"{tag}_{name}.log", "a")
        nice = SPARE_NICE if spare and self._lowly_spares else None
        proc = subprocess.Popen(self.command(name), env={**self.env, SPARE_ENV: "1"} if spare else self.env,
                                stdout=out or subprocess.DEVNULL, stderr=subprocess.STDOUT,
                                stdin=subprocess.PIPE if spare else None, start_new_session=True,
                                preexec_fn=child_setup(nice))
        return proc, out

    def has_spare(self, name: str) -> bool:
        """Whether a spare of ``name`` is running, ready to take over (a respawn without one is a
        cold start: 1.2-2.7 s instead of 0.6-0.9 s)."""
        spare = self._spares.get(name)
        return spare is not None and spare[0].poll() is None

    def _close_spare(self, name: str):
        _close(*self._spares.pop(name))

    def spare_pids(self) -> dict[str, int]:
        """Node -> pid of its running spare."""
        return {n: p.pid for n, (p, _) in self._spares.items() if p.poll() is None}

    def replace_spare(self, name: str):
        """Kill the (hung) spare of ``name`` and start another SPARE_AFTER_S later."""
        _close(*self._spares.pop(name), kill=True)
        self._spare_due[name] = time.monotonic() + SPARE_AFTER_S

    def exited(self) -> dict[str, int]:
        """Nodes whose process has ended: name -> exit code."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def respawn(self, delay: float, say=print) -> list[str]:
        """launch_ros' respawn: start again, with its parameters, every node that exited at least
        ``delay`` s ago; each exit and start is said once. Returns the nodes started now."""
        self.tend_spares(say)
        now, started = time.monotonic(), []
        for name, code in self.exited().items():
            seen = self._exited_at.setdefault(name, now)
            if seen == now:
                say(f"[bringup] {self.namespace}: node {name} exited with code {code}; "
                    f"starting it again in {delay:g} s")
            if now - seen >= delay:
                self.start_node(name)
                del self._exited_at[name]
                started.append(name)
                say(f"[bringup] {self.namespace}: node {name} started again")
        return started

    def check_alive(self):
        """Raise GraphError naming the first node that exited, with its log's tail."""
        for n, p in self.procs.items():
            if p.poll() is not None:
                raise GraphError(f"node {n} exited with code {p.returncode}{self._tail(n)}")

    def _tail(self, name, lines=8) -> str:
        if not self.log_dir:
            return ""
        tag = self.namespace.strip("/").replace("/", "_")
        f = self.log_dir / f"{tag}_{name}.log"
        if not f.exists():
            return ""
        return "; log tail:\n" + "\n".join(f.read_text(errors="replace").splitlines()[-lines:])

    # --- stop -------------------------------------------------------------------------------
    def kill_node(self, name: str, sig=signal.SIGKILL):
        p = self.procs.get(name)
        if p and p.poll() is None:
            p.send_signal(sig)
            p.wait(timeout=10)

    def stop_node(self, name: str, timeout=8.0) -> int | None:
        return self._stop_nodes([name], timeout).get(name)

    def _stop_nodes(self, names, timeout=8.0) -> dict:
        names = [n for n in names if n in self.procs]
        codes = dict(zip(names, interrupt_all([self.procs[n] for n in names], timeout)))
        for n in names:
            f = self._logs.pop(n, None)
            if f:
                f.close()
        return codes

    def stop(self) -> dict:
        """Stop in the safe order (STOP_STAGES); returns each node's exit code."""
        for n in list(self._spares):  # they hold nothing: first
            self._close_spare(n)
        codes = {}
        for stage in STOP_STAGES + (tuple(n for n in self.procs if n not in STOP_ORDER),):
            codes.update(self._stop_nodes(stage))
        if self.bridge is not None:
            from ..bus.bridge import stop_bridge
            stop_bridge(self.bridge)
            self.bridge = None
        if self._overlay_file and self._overlay_file.exists():
            self._overlay_file.unlink()
        return codes

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
