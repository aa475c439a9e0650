"""Real-time settings for the control thread, applied when permitted and reported when not.

On a PREEMPT_RT robot computer the daemon runs with SCHED_FIFO, pinned to an isolated core,
with its memory locked so that no page fault lands inside a control cycle. On a development
machine most of these are refused (no CAP_SYS_NICE, no memlock limit); the daemon still runs
and says which settings did not take, so a latency figure is never read without its context.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import dataclasses
import gc
import os

_MCL_CURRENT = 1
_MCL_FUTURE = 2


@dataclasses.dataclass(frozen=True)
class RealtimeRequest:
    """What to ask for; 0 / empty / False means leave the default alone."""

    priority: int = 0  # SCHED_FIFO priority 1..99
    cpus: tuple[int, ...] = ()
    lock_memory: bool = False
    freeze_gc: bool = True


@dataclasses.dataclass
class RealtimeReport:
    """Outcome per setting: (name, applied, detail)."""

    items: list[tuple[str, bool, str]] = dataclasses.field(default_factory=list)
    #: the calling thread's (policy, priority, CPUs) before the request, for :func:`release`
    before: tuple[int, int, frozenset[int]] | None = None

    def add(self, name: str, ok: bool, detail: str) -> None:
        self.items.append((name, ok, detail))

    @property
    def all_applied(self) -> bool:
        return all(ok for _, ok, _ in self.items)

    def lines(self) -> list[str]:
        return [
            f"{name}: {'applied' if ok else 'NOT applied'} ({detail})"
            for name, ok, detail in self.items
        ]


def apply(request: RealtimeRequest) -> RealtimeReport:
    """Apply ``request`` to the calling thread/process; never raises for a refusal."""
    report = apply_thread(request)
    if request.lock_memory:
        ok, detail = _mlockall()
        report.add("mlockall", ok, detail)
    if request.freeze_gc:
        # Objects alive now move to the permanent generation; with the collector disabled
        # no collection pause can land inside a cycle. The loop allocates little, so memory
        # growth over a run stays bounded (checked by bench/loop.py).
        gc.collect()
        gc.freeze()
        gc.disable()
        report.add("gc", True, "frozen and disabled for the loop")
    return report


def apply_thread(request: RealtimeRequest) -> RealtimeReport:
    """The per-thread part of ``request`` (Linux: scheduling policy and affinity belong to
    the calling thread), e.g. for the bus reader thread the feedback-synced cycles run in."""
    report = RealtimeReport(before=_thread_state() if request.priority or request.cpus else None)
    if request.priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(request.priority))
            report.add("SCHED_FIFO", True, f"priority {request.priority}")
        except (PermissionError, OSError, AttributeError) as exc:
            report.add("SCHED_FIFO", False, f"priority {request.priority}: {exc}")
    if request.cpus:
        try:
            os.sched_setaffinity(0, set(request.cpus))
            report.add("CPU affinity", True, f"cpus {sorted(request.cpus)}")
        except (OSError, ValueError, AttributeError) as exc:
            report.add("CPU affinity", False, f"cpus {sorted(request.cpus)}: {exc}")
    return report


def release(request: RealtimeRequest, report: RealtimeReport | None = None) -> None:
    """Undo what :func:`apply` did: the garbage collector and, given ``apply``'s report and
    called from the thread it was applied to, that thread's scheduling and CPU affinity.
    A process that runs one daemon after another (a bench, an experiment) would otherwise
    keep SCHED_FIFO and the pinning, and hand both to every process it starts later."""
    if request.freeze_gc:
        gc.enable()
        gc.unfreeze()
    if report is not None and report.before is not None:
        policy, priority, cpus = report.before
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, policy, os.sched_param(priority))
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setaffinity(0, cpus)


def _thread_state() -> tuple[int, int, frozenset[int]] | None:
    try:
        return (
            os.sched_getscheduler(0),
            os.sched_getparam(0).sched_priority,
            frozenset(os.sched_getaffinity(0)),
        )
    except (OSError, AttributeError):  # not Linux
        return None


def _mlockall() -> tuple[bool, str]:
    name = ctypes.util.find_library("c")
    if name is None:
        return False, "libc not found"
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return False, f"MCL_CURRENT|MCL_FUTURE: {os.strerror(err)}"
    return True, "MCL_CURRENT|MCL_FUTURE"
