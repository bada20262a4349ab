"""Entering the real-time loop: the collector's pauses out of the way, SCHED_FIFO on the loop thread only.

Two things measured on these machines made a fixed-step Python loop miss its deadlines:

* the cyclic garbage collector: a full collection walks every tracked object (a few hundred
  thousand once numpy, pymavlink and zenoh are imported), tens of milliseconds at a time, at
  moments set by allocation counts. :func:`enter_realtime` collects once and then freezes every
  object alive at that point (:func:`gc.freeze`), so that later collections only walk what the
  loop itself allocates;
* the virtual CPU going idle between steps: an idle virtual CPU halts, and waking it (for the
  plant's timer, or for the controller's socket) goes through the hypervisor; measured here, the
  controller's step also ran at half speed after such a halt (88 us against 40 us median).
  :func:`keep_cpu_awake` runs a busy loop at SCHED_IDLE on the loop CPU, which takes nothing from
  any other task (it runs only when the CPU would otherwise idle) and keeps the CPU from halting,
  as ``idle=poll`` does for a whole machine;
* SCHED_FIFO asked for before the middleware started its threads: the threads inherit the
  policy and compete with the loop at the same priority. :func:`enter_realtime` is called after
  start-up, and ``sched_setscheduler(0, ...)`` (like ``sched_setaffinity(0, ...)``) changes the
  calling thread only.
"""

from __future__ import annotations

import gc
import os
import socket
import subprocess
import sys
import time


def enter_realtime(priority: int, cpu: int | None = None) -> list[str]:
    """Freeze the start-up heap; pin the calling thread to ``cpu`` and run it under SCHED_FIFO ``priority``.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority (1-99); 0 keeps the normal scheduler.
    cpu : int or None
        CPU the loop thread runs on (None: wherever the scheduler puts it). On a virtual machine a
        message to a process whose virtual CPU sleeps waits for the hypervisor to wake that CPU
        (measured here: the plant-controller round trip took 0.3-0.7 ms across two CPUs); plant and
        controller pinned to the same CPU hand the step to each other without that wake-up.

    Returns
    -------
    list of str
        What was refused (the loop then runs without it); empty when everything was applied.
    """
    gc.collect()
    gc.freeze()
    refused = []
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, ValueError, AttributeError) as exc:
            refused.append(f"CPU {cpu} refused ({exc}); running on any CPU")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, OSError, AttributeError) as exc:
            refused.append(f"real-time priority {priority} refused ({exc}); running at normal priority")
    return refused


_SPIN_CODE = """
import ctypes, os, signal, sys
ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: die with the process that started us
if os.getppid() != int(sys.argv[2]):
    sys.exit(0)
os.sched_setaffinity(0, {int(sys.argv[1])})
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
while True:
    pass
"""


def keep_cpu_awake(cpu: int) -> subprocess.Popen[bytes]:
    """Start a SCHED_IDLE busy loop on ``cpu`` (a separate process: a thread would hold the GIL).

    It dies with the calling process (``PR_SET_PDEATHSIG``), also when that one is killed; stop it
    earlier with ``terminate()``. It shows as 100 % of one CPU in ``top`` and costs the other tasks
    nothing: a SCHED_IDLE task runs only when nothing else wants the CPU.

    Parameters
    ----------
    cpu : int
        The CPU the real-time loops are pinned to.
    """
    return subprocess.Popen([sys.executable, "-c", _SPIN_CODE, str(cpu), str(os.getpid())],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def poll_recv(sock: socket.socket, spin_s: float) -> bytes | None:
    """Poll ``sock`` without blocking for up to ``spin_s``: the bytes that came (b"" at EOF or on a
    reset), or None when none came (the caller then blocks).

    A process blocked in ``select`` is woken by the kernel when the bytes arrive, and on a virtual
    machine whose CPU halted meanwhile that wake-up goes through the hypervisor (tens of
    microseconds per lockstep step here); a bounded spin keeps the CPU running for the answer that
    is about to come. Each empty poll yields the CPU (the answering process may share it).
    """
    perf = time.perf_counter
    end = perf() + spin_s
    while True:
        try:
            return sock.recv(65536, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            if perf() >= end:
                return None
            os.sched_yield()
        except OSError:
            return b""
