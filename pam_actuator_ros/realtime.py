"""Real-time options for the hardware-facing loop, named and behaving as ros2_control's
controller_manager (Jazzy): ``thread_priority`` (SCHED_FIFO for the thread that runs the loop),
``lock_memory`` (mlockall), ``cpu_affinity`` (a list of CPUs).

Each call returns a short report and never raises: a process without the right (EPERM: no
``rtprio``/``memlock`` limit, not root) goes on at normal priority, and the caller logs one
warning. Pure Python (os, ctypes): no ROS here.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
from pathlib import Path

MCL_CURRENT, MCL_FUTURE = 1, 2
HOWTO = ("grant it with limits.conf 'rtprio 99' and 'memlock unlimited' for the user's group, "
         "docker --cap-add=sys_nice --ulimit rtprio=99 --ulimit memlock=-1, or run as root")


def realtime_kernel() -> bool:
    """True on a PREEMPT_RT kernel (/sys/kernel/realtime = 1), where lock_memory defaults to on."""
    try:
        return Path("/sys/kernel/realtime").read_text().strip() == "1"
    except OSError:
        return False


def set_thread_priority(priority: int) -> tuple[bool, str]:
    """SCHED_FIFO at ``priority`` (1–99) for the calling thread; 0 leaves it at normal priority."""
    if priority <= 0:
        return False, "off"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0 = the calling thread
        return True, f"SCHED_FIFO {priority}"
    except (PermissionError, OSError) as e:
        return False, f"SCHED_FIFO {priority} refused ({e.strerror or e}); {HOWTO}"


def lock_memory() -> tuple[bool, str]:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page faults or swapping in the loop."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            return False, f"mlockall refused ({os.strerror(err)}); {HOWTO}"
        return True, "memory locked"
    except (OSError, AttributeError) as e:
        return False, f"mlockall unavailable ({e})"


def set_cpu_affinity(cpus) -> tuple[bool, str]:
    """Bind every thread of the process to ``cpus`` (empty: leave as is)."""
    cpus = sorted({int(c) for c in cpus})
    if not cpus:
        return False, "off"
    try:
        for tid in (int(t) for t in os.listdir("/proc/self/task")):
            os.sched_setaffinity(tid, cpus)  # per thread on Linux: the ones running already too
        return True, f"CPUs {cpus}"
    except (OSError, ValueError) as e:
        return False, f"CPU affinity {cpus} refused ({e})"


#: the simulated plant's device_thread_priority in the composed process (bringup --composed, demo):
#: below the valve driver's loop (50), above the CAN bridge (40); the GIL bounds it there
COMPOSED_DEVICE_PRIORITY = 45


CAP_SYS_NICE = 23


def set_nice(nice: int, pid: int = 0) -> None:
    """Nice value ``nice`` for process ``pid`` (0: this one) and for its autogroup. With autogroups
    on (sched(7); most desktop kernels, and this host), a process in a session of its own, as
    bringup starts each node, competes as a group of its own, in which its own nice value weighs
    nothing: three busy loops on 2 CPUs got 0.71, 0.56 and 0.72 of a CPU with the third at nice 19,
    and 0.98, 0.98 and 0.03 with its autogroup at 19 too. Raises OSError where it is refused."""
    os.setpriority(os.PRIO_PROCESS, pid, nice)
    group = Path(f"/proc/{pid or 'self'}/autogroup")
    if group.exists():  # no file: a kernel without autogroups, where the process's own value is all
        group.write_text(str(nice))


def may_lower_nice_to(nice: int) -> bool:
    """Whether this process (and what it starts) may set a nice value back down to ``nice``:
    CAP_SYS_NICE, or an RLIMIT_NICE of at least 20 − nice (limits.conf's ``nice`` item), as
    setpriority(2) and an autogroup's nice both require. Raising it is always allowed."""
    import resource
    try:
        caps = next(line for line in Path("/proc/self/status").read_text().splitlines() if line.startswith("CapEff:"))
        if int(caps.split()[1], 16) >> CAP_SYS_NICE & 1:
            return True
    except (OSError, StopIteration, ValueError):
        pass
    soft = resource.getrlimit(resource.RLIMIT_NICE)[0]
    return soft == resource.RLIM_INFINITY or soft >= 20 - nice
