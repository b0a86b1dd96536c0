"""Rate-limited logging of rejected payloads: a count per interval, not a line per message.

A flood of bad messages (a broken or hostile publisher) must not turn into a flood of log
lines that fills the disk and takes the CPU from the control loop. Per key, the first
rejection of an interval is logged with its reason; the others are counted and logged as
one line (``count``, the last reason) when the interval ends.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

REASON_CHARS = 200  # a reason quotes the payload at most this far


@dataclass
class _KeyState:
    window_start: float = -1e18
    suppressed: int = 0
    last_reason: str = ""


class RejectLog:
    def __init__(self, log, interval_s: float = 1.0) -> None:
        self.log = log
        self.interval_s = interval_s
        self._lock = threading.Lock()
        self._keys: dict[str, _KeyState] = {}
        self._timer: threading.Timer | None = None

    def reject(self, key: str, reason: str) -> None:
        reason = reason[:REASON_CHARS]
        now = time.monotonic()
        with self._lock:
            state = self._keys.setdefault(key, _KeyState())
            if state.suppressed == 0 and now - state.window_start >= self.interval_s:
                state.window_start = now
                emit = True
            else:
                state.suppressed += 1
                state.last_reason = reason
                emit = False
                if self._timer is None:
                    delay = max(0.0, state.window_start + self.interval_s - now)
                    self._timer = threading.Timer(delay, self.flush)
                    self._timer.daemon = True
                    self._timer.start()
        if emit:
            self.log.warning("rejected payload", key=key, reason=reason, count=1)

    def flush(self) -> None:
        """Log the counts held back so far (called by the timer, and on close)."""
        with self._lock:
            self._timer = None
            pending = [(key, st.suppressed, st.last_reason) for key, st in self._keys.items()
                       if st.suppressed]
            now = time.monotonic()
            for key, _, _ in pending:
                self._keys[key].suppressed = 0
                self._keys[key].window_start = now
        for key, count, reason in pending:
            self.log.warning("rejected payload", key=key, reason=reason, count=count,
                             interval_s=self.interval_s)

    def close(self) -> None:
        timer = self._timer
        if timer is not None:
            timer.cancel()
        self.flush()
