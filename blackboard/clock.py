"""A clock whose durations shrink by a time-scale factor.

Every nominal duration in the system (valve phases, sonar recycle, heartbeat periods,
timeouts) goes through ``Clock.seconds`` so that the simulated robot can run 10-50x
faster than real time with all timing ratios kept. Supervision durations may carry a floor
(``minimum``): a hang detector cannot usefully be faster than the OS scheduler on 2 cores.
"""

from __future__ import annotations

import math
import threading
import time


class Clock:
    def __init__(self, time_scale: float = 1.0) -> None:
        if not math.isfinite(time_scale) or time_scale <= 0:
            raise ValueError(f"time_scale must be a finite number > 0, got {time_scale!r}")
        self.time_scale = float(time_scale)

    def seconds(self, nominal: float, minimum: float = 0.0) -> float:
        """Real seconds that stand for ``nominal`` robot seconds (never below ``minimum``)."""
        return max(nominal / self.time_scale, minimum)

    def sleep(self, nominal: float) -> None:
        time.sleep(self.seconds(nominal))

    def wait(self, event: threading.Event, nominal: float) -> bool:
        """Wait on an event for a nominal duration; True if it was set."""
        return event.wait(self.seconds(nominal))

    def now(self) -> float:
        """Monotonic real seconds, for measuring intervals."""
        return time.monotonic()

    def robot_elapsed(self, real_start: float) -> float:
        """Nominal robot seconds elapsed since a ``now()`` reading."""
        return (self.now() - real_start) * self.time_scale

    def stamp(self) -> float:
        """Wall-clock stamp for messages (seconds since the epoch)."""
        return time.time()


class VirtualClock(Clock):
    """A clock that only moves when told: replay drives it with the recorded timestamps.

    ``now()`` and ``stamp()`` both read the one virtual time (epoch seconds of the
    recording), so an agent that measures ages and stamps messages through its runtime's
    clock behaves as it did when the recording was made, however fast the replay runs.
    """

    def __init__(self, time_scale: float = 1.0, start: float = 0.0) -> None:
        super().__init__(time_scale)
        self._t = float(start)

    def set(self, t: float) -> None:
        """Move to ``t``; virtual time never runs backwards."""
        self._t = max(self._t, float(t))

    def now(self) -> float:
        return self._t

    def stamp(self) -> float:
        return self._t

    def sleep(self, nominal: float) -> None:
        self._t += self.seconds(nominal)

    def wait(self, event: threading.Event, nominal: float) -> bool:
        if event.is_set():
            return True
        self._t += self.seconds(nominal)
        return False
