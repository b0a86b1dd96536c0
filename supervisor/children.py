"""Starting and ending agent processes, each its own OS process.

Children get ``PR_SET_PDEATHSIG`` so that a supervisor that dies (even by SIGKILL) takes
its agents with it: no orphan is left holding the valve lines or the port.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _child_setup(nice: int | None):
    """What runs in the child before exec: die with the parent, and take the configured
    priority before the agent's first instruction (not the supervisor's, inherited)."""
    def setup() -> None:
        _die_with_parent()
        if nice is not None:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, nice)
            except OSError:
                pass  # the supervisor tries again and logs why it failed
    return setup


@dataclass
class Child:
    name: str
    restart: str
    popen: subprocess.Popen | None = None
    state: str = "stopped"  # starting, running, restarting, stopped, failed, hung
    restarts: int = 0
    last_error: str = ""
    started_at: float = 0.0
    ready: bool = False
    last_health_at: float = 0.0
    health_state: str = ""
    quick_restarts: int = 0
    restart_at: float = 0.0

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None


def spawn(name: str, entry: str, args: list[str], log_dir: str | None,
          nice: int | None = None, env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start one agent process (``python -m entry``) at priority ``nice`` with ``env`` added;
    its stderr goes to <log_dir>/<name>.stderr."""
    command = [sys.executable, "-m", entry, *args]
    stderr = subprocess.DEVNULL
    if log_dir:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        stderr = open(Path(log_dir) / f"{name}.stderr", "ab")  # noqa: SIM115
    try:
        return subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=stderr, preexec_fn=_child_setup(nice),
                                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
    finally:
        if stderr is not subprocess.DEVNULL:
            stderr.close()


def terminate(popens: list[subprocess.Popen], grace: float) -> None:
    """SIGTERM (and SIGCONT, in case one is stopped), wait ``grace``, then SIGKILL."""
    for p in popens:
        if p.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGCONT):
                try:
                    p.send_signal(sig)
                except ProcessLookupError:
                    pass
    deadline = time.monotonic() + grace
    for p in popens:
        remaining = max(0.0, deadline - time.monotonic())
        try:
            p.wait(timeout=remaining)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def kill(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
        p.wait(timeout=5)
