"""Drive one agent's real code from a recording, on a virtual clock, as fast as it goes.

The agent class of a ``process.py`` is built with a :class:`ReplayRuntime` instead of an
``AgentRuntime``: the same ``config``, ``log``, ``subscribe`` and ``publish`` surface, but
subscriptions are fed from the recording in log-time order and every publish is captured
with the virtual time it happened at. The clock is a :class:`VirtualClock` set to each
input's source stamp (its ``stamp`` field, the recorder's log time when it has none)
before the input is delivered — the recorder's own arrival times stretch and bunch under
load, the source's stamps do not; between inputs the agent's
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

HEARTBEAT_KEY = "supervisor/heartbeat"  # the life-cycle input every agent hears
TICK_S = 0.02  # real seconds between turns of an agent's main loop (blackboard/agent.py)
FLUSH_S = 1.0  # virtual seconds the main loop turns on after the last input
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


def source_time(recorded: Recorded, message: msgspec.Struct | None) -> float:
    """When a recorded message was published: its own stamp, else the recorder's log time."""
    stamp = getattr(message, "stamp", 0.0) if message is not None else 0.0
    if not stamp:
        try:
            stamp = msgspec.json.decode(recorded.data, type=_Stamped).stamp
        except (msgspec.ValidationError, msgspec.DecodeError):
            stamp = 0.0
    return stamp if stamp > 0 else recorded.log_time_ns / 1e9


class _Stamped(msgspec.Struct):
    stamp: float = 0.0


@dataclass(frozen=True)
class Instance:
    """One live process of the agent, as its health answers show it."""

    pid: int
    first_seq: int  # the first heartbeat seq it reported: it listened from that beat on
    started_ns: int  # its first health answer
    ended_ns: int | None  # the next instance's first answer (None: it ran to the end)


def instances(recorded_health: list[tuple[int, Any]]) -> list[Instance]:
    """Split an agent's recorded health answers (log time, Health) into its processes."""
    found: list[dict[str, int]] = []
    for t, health in recorded_health:
        if not found or found[-1]["pid"] != health.pid:
            found.append({"pid": health.pid, "seq": -1, "t": t})
        if found[-1]["seq"] < 0 and health.seq >= 0:
            found[-1]["seq"] = health.seq
    out = []
    for i, f in enumerate(found):
        ended = found[i + 1]["t"] if i + 1 < len(found) else None
        out.append(Instance(f["pid"], f["seq"], f["t"], ended))
    return out


def replay(agent_factory: Callable[..., Any], name: str, config: Any,
           inputs: Iterable[Recorded], tick_s: float = TICK_S,
           lives: list[Instance] | None = None) -> ReplayRun:
    """Feed ``inputs`` (the agent's declared inputs, heartbeats included) to the agent.

    Each live process in ``lives`` becomes a new agent object (``agent_factory(rt,
    previous)``, so state that outlived a restart, such as the planner's shared map, can
    be carried over), and, like the live runtime (blackboard/agent.py), it hears inputs
    only from the heartbeat whose seq it first reported. A payload that does not decode
    is counted as rejected and skipped, as the bus's validating subscriber would.
    """
    messages = list(inputs)
    first = source_time(messages[0], None) if messages else 0.0
    clock = VirtualClock(config.clock.time_scale, start=first)
    run = ReplayRun()
    lives = lives or [Instance(pid=0, first_seq=-1, started_ns=0, ended_ns=None)]
    rt: ReplayRuntime | None = None
    agent: Any = None
    life = -1
    listening = False
    cpu_start = time.process_time()
    next_tick = first
    for recorded in messages:
        while life + 1 < len(lives) and recorded.log_time_ns >= lives[life + 1].started_ns:
            if agent is not None:
                _close(agent)
            life += 1
            clock.set(recorded.log_time_ns / 1e9)  # the process is there from its first answer
            next_tick = clock.now()
            rt = ReplayRuntime(name, config, clock)
            rt.produced = run.outputs
            agent = agent_factory(rt, agent) if agent is not None else agent_factory(rt)
            agent.start()
            listening = lives[life].first_seq < 0
        if agent is None or rt is None:
            continue
        tick = getattr(agent, "tick", None)
        is_beat = recorded.key == HEARTBEAT_KEY
        handlers = rt.handlers.get(recorded.key)
        message = None
        if handlers or is_beat:
            try:
                message = msgspec.json.decode(recorded.data, type=schema_for(recorded.key))
            except (msgspec.ValidationError, msgspec.DecodeError, ValueError):
                run.rejected += 1
        at = max(clock.now(), source_time(recorded, message))
        if tick is not None:  # the live main loop turns whether or not inputs flow yet
            if (at - next_tick) / tick_s > MAX_TICKS_PER_GAP:
                next_tick = at - MAX_TICKS_PER_GAP * tick_s
            while next_tick <= at:
                clock.set(next_tick)
                tick()
                next_tick += tick_s
        clock.set(at)
        next_tick = max(next_tick, at)
        if message is None:
            continue
        if is_beat:
            rt.heartbeat_seq = message.seq  # type: ignore[attr-defined]
            if not listening and message.seq >= lives[life].first_seq:  # type: ignore[attr-defined]
                listening = True
            continue
        if not listening:
            continue
        run.inputs += 1
        for handler in handlers or ():
            handler(message)
        if tick is not None:  # the live loop turns within one period of an input
            tick()
    if agent is not None:
        tick = getattr(agent, "tick", None)
        if tick is not None:  # the live agent ran on after the last input: let what it held
            end = clock.now() + FLUSH_S  # (fusion's reorder window) come out
            while next_tick <= end:
                clock.set(next_tick)
                tick()
                next_tick += tick_s
        _close(agent)
    run.cpu_s = time.process_time() - cpu_start
    run.span_s = clock.now() - first
    return run


def _close(agent: Any) -> None:
    close = getattr(agent, "close", None)
    if close is not None:
        close()
