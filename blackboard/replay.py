"""Drive one agent's real code from a recording, on a virtual clock, as fast as it goes.

The agent class of a ``process.py`` is built with a :class:`ReplayRuntime` instead of an
``AgentRuntime``: the same ``config``, ``log``, ``subscribe`` and ``publish`` surface, but
subscriptions are fed from the recording in log-time order and every publish is captured
with the virtual time it happened at. The clock is a :class:`VirtualClock` set to each
input's recorded log time before the input is delivered; between inputs the agent's
``tick()`` (the body of its main loop) runs at the loop period the process uses, so timers
such as fusion's fallback estimate fire at the virtual times they fired at live. Nothing
here sleeps: the replay runs as fast as the agent's own work allows (docs/replay.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from pneurob.blackboard.clock import VirtualClock
from pneurob.blackboard.log import get_logger
from pneurob.blackboard.recording import Recorded
from pneurob.blackboard.schemas import schema_for

TICK_S = 0.02  # real seconds between turns of an agent's main loop (blackboard/agent.py)
MAX_TICKS_PER_GAP = 5000  # a long silence in the recording is skipped past, not ticked through


@dataclass(frozen=True)
class Produced:
    """One message the replayed agent published, at the virtual time it published it."""

    key: str
    time_s: float
    message: msgspec.Struct


@dataclass
class ReplayRun:
    inputs: int = 0
    rejected: int = 0
    outputs: list[Produced] = field(default_factory=list)
    cpu_s: float = 0.0
    span_s: float = 0.0


class ReplayRuntime:
    """The AgentRuntime surface an agent class uses, backed by a recording instead of a bus."""

    def __init__(self, name: str, config: Any, clock: VirtualClock) -> None:
        self.name = name
        self.config = config
        self.clock = clock
        self.log = get_logger(agent=name, replay=True)
        self.args = None
        self.state = "starting"
        self.detail = ""
        self.estop = False
        self.heartbeat_seq = 0
        self.stopping = False
        self.handlers: dict[str, list[Callable[[Any], None]]] = {}
        self.produced: list[Produced] = []

    # --- the AgentRuntime surface ---------------------------------------------------------

    def subscribe(self, key: str, callback: Callable[[Any], None]) -> None:
        schema_for(key)  # an unknown key is the agent's bug: fail as the bus would
        self.handlers.setdefault(key, []).append(callback)

    def publish(self, key: str, message: msgspec.Struct) -> None:
        expected = schema_for(key)
        if type(message) is not expected:
            raise TypeError(f"{key} carries {expected.__name__}, not {type(message).__name__}")
        self.produced.append(Produced(key, self.clock.now(), message))

    def ready(self, state: str = "running") -> None:
        self.state = state

    def set_state(self, state: str, detail: str = "") -> None:
        self.state, self.detail = state, detail

    def beat(self, force: bool = False) -> None:
        """No supervisor is listening during a replay."""

    def heartbeat_age(self) -> float:
        return 0.0

    def wait(self, seconds: float) -> bool:
        self.clock.set(self.clock.now() + seconds)
        return self.stopping

    def close(self) -> None:
        self.stopping = True


def replay(agent_factory: Callable[[ReplayRuntime], Any], name: str, config: Any,
           inputs: Iterable[Recorded], tick_s: float = TICK_S) -> ReplayRun:
    """Feed ``inputs`` (already filtered to the agent's declared inputs) to a new agent.

    A payload that does not decode with its key's schema is counted as rejected and
    skipped, as the bus's validating subscriber would. The agent's ``start()`` declares its
    subscriptions; ``tick()``, if it has one, runs between inputs on the virtual clock.
    """
    messages = list(inputs)
    first = messages[0].log_time_ns / 1e9 if messages else 0.0
    clock = VirtualClock(config.clock.time_scale, start=first)
    rt = ReplayRuntime(name, config, clock)
    agent = agent_factory(rt)
    agent.start()
    tick = getattr(agent, "tick", None)
    run = ReplayRun()
    cpu_start = time.process_time()
    next_tick = first
    for recorded in messages:
        at = recorded.log_time_ns / 1e9
        if tick is not None:
            if (at - next_tick) / tick_s > MAX_TICKS_PER_GAP:
                next_tick = at - MAX_TICKS_PER_GAP * tick_s
            while next_tick <= at:
                clock.set(next_tick)
                tick()
                next_tick += tick_s
        clock.set(at)
        handlers = rt.handlers.get(recorded.key)
        if not handlers:
            continue
        try:
            message = msgspec.json.decode(recorded.data, type=schema_for(recorded.key))
        except (msgspec.ValidationError, msgspec.DecodeError, ValueError):
            run.rejected += 1
            continue
        run.inputs += 1
        for handler in handlers:
            handler(message)
    if tick is not None:  # let the last input's consequences (a deferred step) happen
        clock.set(next_tick)
        tick()
    close = getattr(agent, "close", None)
    if close is not None:
        close()
    run.cpu_s = time.process_time() - cpu_start
    run.span_s = (messages[-1].log_time_ns / 1e9 - first) if messages else 0.0
    run.outputs = rt.produced
    return run
