"""The Foxglove log in a process of its own: the control process keeps only the appends.

:class:`diffbot_hw.mcap_log.FoxgloveLog` builds every message (the record's JSON, the
transforms, the frames' JSON: 60-110 us of Python per 10 ms cycle) in a writer thread of
the control process, under its interpreter lock: in lockstep, where no cycle waits for
wall time, that is ~10 % more wall time per cycle, and in real time a batch that is
still running when the next frames arrive delays the cycle. :class:`FoxgloveProcessLog`
has the same producer side (:class:`diffbot_hw.mcap_log._Source`: one append per item,
any thread) and the same sinks, but its writer thread only completes the records (the
``transform``, the time), turns frames into plain tuples and ships each drain's items as
one pickled batch down a pipe; a child process (``python -m diffbot_hw.mcap_process``)
owns the MCAP file and the live server and logs them there. The parent's share is a few
microseconds per item, and the pipe's write does not hold the lock.

Protocol on the child's stdin / stdout (pickle): the parent sends the options, the child
answers ``{"port": ...}`` once its sinks are open (or ``{"error": ...}``); then batches
(lists of completed items) until ``None``, after which the child closes its sinks and
answers with what it logged: ``{"counts", "resent", "live_sent", "error"}``.

What stays the same: the file's channels, schemas, messages and stamps (the child runs
the same :class:`~diffbot_hw.mcap_log._Channels`), the late viewer's scene (the child's
server), the live-only queue's bound and its drop count (the parent's queue). What
differs: ``counts``, ``resent`` and ``live_sent`` are known once :meth:`close` returned;
a failed start-up is reported as the child's error text.
"""

from __future__ import annotations

import os
import pickle
import select
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

from diffbot_hw.mcap_log import FoxgloveLog, _Source

#: what a failed start-up raises in the parent, by name (as FoxgloveLog's would)
_ERRORS: dict[str, type[Exception]] = {
    "OSError": OSError,
    "RuntimeError": RuntimeError,
    "ValueError": ValueError,
}

#: [s] the parent waits for the child to open its sinks, and to finish the file at close
START_TIMEOUT = 60.0
CLOSE_TIMEOUT = 60.0


class WireFrame(NamedTuple):
    """A CAN frame as shipped to the writer process: the attributes the channels read of
    a ``can.Message``, as a plain tuple (pickled in a few hundred nanoseconds)."""

    arbitration_id: int
    is_extended_id: bool
    is_remote_frame: bool
    is_error_frame: bool
    dlc: int
    data: bytes
    channel: Any


class FoxgloveProcessLog(_Source):
    """:class:`~diffbot_hw.mcap_log.FoxgloveLog`'s interface and sinks, with the messages
    built and logged in a child process (see the module's docstring)."""

    thread_name = "foxglove-ship"

    def _open(self) -> None:
        self._batch: list[tuple] = []
        self._final: dict[str, Any] = {}
        self._port: int | None = None
        env = dict(os.environ)
        # the child imports this same tree (a worktree, an installed copy)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "diffbot_hw.mcap_process"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
        )
        options = {
            "mcap": None if self.path is None else str(self.path),
            "live_port": self.live_port,
            "columns": self.columns,
            "live_queue": self.live_queue,
            "name": self.name,
            "metadata": self.metadata,
        }
        try:
            self._send(options)
            answer = self._receive(START_TIMEOUT)
        except BaseException:
            self._kill()
            raise
        if "error" in answer:
            self._kill()
            kind, text = answer["error"]
            raise _ERRORS.get(kind, RuntimeError)(text)
        self._port = answer.get("port")

    # -- what the child reports --------------------------------------------------------------

    @property
    def port(self) -> int | None:
        """The live server's port (the OS's choice for ``live_port=0``), or None."""
        return self._port

    @property
    def counts(self) -> dict[str, int]:
        """Messages logged per topic; known after :meth:`close` (empty before)."""
        return dict(self._final.get("counts", {}))

    @property
    def resent(self) -> int:
        return int(self._final.get("resent", 0))

    @property
    def live_sent(self) -> int:
        return int(self._final.get("live_sent", 0))

    # -- writer thread -----------------------------------------------------------------------

    def write(self, item: tuple) -> None:
        item = self.complete(item)
        kind = item[0]
        if kind == "rx" or kind == "tx":
            f = item[2]
            item = (kind, item[1], WireFrame(
                f.arbitration_id, f.is_extended_id, f.is_remote_frame, f.is_error_frame,
                f.dlc, bytes(f.data), f.channel,
            ))  # fmt: skip
        self._batch.append(item)

    def _drain(self) -> int:
        n = super()._drain()
        if self._batch:
            batch, self._batch = self._batch, []
            self._send(batch)  # the pipe's write releases the GIL
        return n

    def close_sink(self) -> None:
        try:
            self._send(None)
            self._final = self._receive(CLOSE_TIMEOUT)
        finally:
            self._kill()
        error = self._final.get("error")
        if error:
            raise RuntimeError(f"MCAP/live writer process: {error}")

    # -- pipe --------------------------------------------------------------------------------

    def _send(self, obj: Any) -> None:
        stdin = self._proc.stdin
        assert stdin is not None
        pickle.dump(obj, stdin, protocol=pickle.HIGHEST_PROTOCOL)
        stdin.flush()

    def _receive(self, timeout: float) -> dict[str, Any]:
        stdout = self._proc.stdout
        assert stdout is not None
        ready, _, _ = select.select([stdout], [], [], timeout)
        if not ready:
            raise RuntimeError(f"MCAP/live writer process: no answer in {timeout:g} s")
        try:
            return pickle.load(stdout)
        except EOFError:
            code = self._proc.wait(5.0)
            raise RuntimeError(f"MCAP/live writer process ended (exit status {code})") from None

    def _kill(self) -> None:
        proc = self._proc
        for pipe in (proc.stdin, proc.stdout):
            try:
                if pipe is not None:
                    pipe.close()
            except OSError:
                pass
        try:
            proc.wait(CLOSE_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _child() -> int:
    """The writer process: options, then batches until None (see the module docstring)."""
    stdin = sys.stdin.buffer
    # The answers get the pipe to themselves: fd 1 (print, and whatever native code of the
    # SDK writes) goes to stderr from here on.
    sys.stdout.flush()
    stdout = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr

    def answer(obj: Any) -> None:
        pickle.dump(obj, stdout, protocol=pickle.HIGHEST_PROTOCOL)
        stdout.flush()

    options = pickle.load(stdin)
    try:
        log = FoxgloveLog(
            options["mcap"],
            live_port=options["live_port"],
            columns=options["columns"],
            live_queue=options["live_queue"],
            name=options["name"],
            metadata=options["metadata"],
            flush_interval=3600.0,  # its own thread stays idle: items are logged here
        )
    except (OSError, RuntimeError, ValueError) as exc:
        kind = next(k for k, cls in _ERRORS.items() if isinstance(exc, cls))
        answer({"error": (kind, str(exc))})
        return 0
    answer({"port": log.port})
    error = ""
    try:
        while True:
            batch = pickle.load(stdin)
            if batch is None:
                break
            if error:
                continue  # keep reading: the parent must not block on a full pipe
            try:
                for item in batch:
                    log.log_completed(item)
            except Exception as exc:  # noqa: BLE001 - reported to the parent at close
                error = f"{type(exc).__name__}: {exc}"
    except EOFError:
        error = error or "the control process went away"
    try:
        log.close()
    except Exception as exc:  # noqa: BLE001
        error = error or f"{type(exc).__name__}: {exc}"
    answer({"counts": log.counts, "resent": log.resent, "live_sent": log.live_sent, "error": error})
    return 0


if __name__ == "__main__":
    sys.exit(_child())
