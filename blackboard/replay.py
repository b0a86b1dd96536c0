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

import sys
import time
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from pneurob.blackboard.clock import VirtualClock
from pneurob.blackboard.recording import Recorded
from pneurob.blackboard.schemas import schema_for

HEARTBEAT_KEY = "supervisor/heartbeat"  # the life-cycle input every agent hears
TICK_S = 0.02  # real seconds between turns of an agent's main loop (blackboard/agent.py)
FLUSH_S = 1.0  # virtual seconds the main loop turns on after the last input
BEAT_LEAD_NS = 2_000_000_000  # how long before its first answer a process's first beat may come
MAX_TICKS_PER_GAP = 5000  # a long silence in the recording is skipped past, not ticked through


@dataclass(frozen=True)
class ReplaySpec:
    """What an agent's replay needs beyond its manifest (its process module's ``REPLAY``).

    ``extra_inputs``: recorded keys it reads besides its declared inputs (the camera's own
    recorded frames, motion's reports of its bumper line); ``not_compared``: outputs that
    are the recording's input, not behaviour (the camera's frames). ``arrival``: inputs
    that reach it when the recorder heard them rather than at their stamp (``replay``).
    ``problem``: why a recording made with a configuration cannot replay it (None: it can).
    ``in_time_order``: inputs fed in the order of the times they reach the agent.
    ``changes_only``: outputs compared as the sequence of their changes, because the live
    agent also republishes them on a timer of its own (motion's idle state every 0.2 s
    real), which no replay reproduces. ``once``: outputs the live agent may send again,
    unchanged, after a supervisor-heartbeat gap (motion's results, agents/motion/resend.py);
    a repeat is left out on both sides, since whether a gap happened depends on the load.
    """

    extra_inputs: tuple[str, ...] = ()
    not_compared: tuple[str, ...] = ()
    arrival: tuple[str, ...] = ()
    # the agent's own recorded outputs it is fed (its frames, its bumper reports): not
    # gated on the first heartbeat, since the live agent published them from its start
    ungated: tuple[str, ...] = ()
    # fed in the order of the times they reach it, not the order the recorder heard them
    # in (a recorder that fell behind logs a heartbeat after a later report)
    in_time_order: bool = False
    problem: Callable[[Any], str | None] | None = None
    changes_only: tuple[str, ...] = ()
    once: tuple[str, ...] = ()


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


class ReplayLog:
    """The agent's log during a replay: its warnings and errors on stderr, one line each;
    its routine lines (a move done, a plan made) would drown the report."""

    def __init__(self, name: str) -> None:
        self.name = name

    def _say(self, level: str, event: str, **fields: Any) -> None:
        detail = " ".join(f"{k}={v}" for k, v in fields.items())
        print(f"replay {self.name}: {level}: {event} {detail}".rstrip(), file=sys.stderr)

    def debug(self, event: str, **fields: Any) -> None:
        pass

    def info(self, event: str, **fields: Any) -> None:
        pass

    def warning(self, event: str, **fields: Any) -> None:
        self._say("warning", event, **fields)

    def error(self, event: str, **fields: Any) -> None:
        self._say("error", event, **fields)

    exception = error


class ReplayRuntime:
    """The AgentRuntime surface an agent class uses, backed by a recording instead of a bus."""

    def __init__(self, name: str, config: Any, clock: VirtualClock) -> None:
        self.name = name
        self.config = config
        self.clock = clock
        self.log = ReplayLog(name)
        self.args = None
        self.state = "starting"
        self.detail = ""
        self.estop = False
        self.heartbeat_seq = -1
        self.heartbeat_at: float | None = None  # virtual time of the last heartbeat heard
        self.stopping = False
        self.handlers: dict[str, list[Callable[[Any], None]]] = {}
        self.produced: list[Produced] = []
        # set by replay(): hand the agent every input due by a virtual time (its sleeps)
        self.pump: Callable[[float], None] = lambda until: None

    # --- the AgentRuntime surface ---------------------------------------------------------

    def subscribe(self, key: str, callback: Callable[[Any], None]) -> None:
        schema_for(key)  # an unknown key is the agent's bug: fail as the bus would
        self.handlers.setdefault(key, []).append(callback)

    def publish(self, key: str, message: msgspec.Struct, block: bool = False) -> None:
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
        """Virtual seconds since the last heartbeat (the dead-man's measure)."""
        return 0.0 if self.heartbeat_at is None else self.clock.now() - self.heartbeat_at

    def sleep(self, seconds: float) -> None:
        """Real seconds pass: the inputs that arrived meanwhile are handled, as the bus's
        threads would have handled them while the agent slept (motion's valve phases)."""
        until = self.clock.now() + max(seconds, 0.0)
        self.pump(until)
        self.clock.set(until)

    def wait(self, seconds: float) -> bool:
        self.sleep(seconds)
        return self.stopping

    def close(self) -> None:
        self.stopping = True


def delivery_time(recorded: Recorded, arrival: Collection[str] = ()) -> float:
    """When an input reaches the replayed agent (``replay``)."""
    if recorded.key in arrival:
        return recorded.log_time_ns / 1e9
    return source_time(recorded, None)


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


class _Beat(msgspec.Struct):
    seq: int = -1


def _beat_seq(recorded: Recorded) -> int:
    try:
        return msgspec.json.decode(recorded.data, type=_Beat).seq
    except (msgspec.ValidationError, msgspec.DecodeError):
        return -1


@dataclass(frozen=True)
class Instance:
    """One live process of the agent, as its health answers show it."""

    pid: int
    first_seq: int  # the first heartbeat seq it reported: it listened from that beat on
    started_ns: int  # its first health answer
    ended_ns: int | None  # the next instance's first answer (None: it ran to the end)
    # its first answer already reported a heartbeat: it was listening from that beat's
    # arrival, which the recorder logged before the answer (the life starts at the beat)
    heard_before_answer: bool = False


def instances(recorded_health: list[tuple[int, Any]]) -> list[Instance]:
    """Split an agent's recorded health answers (log time, Health) into its processes."""
    found: list[dict[str, int]] = []
    for t, health in recorded_health:
        if not found or found[-1]["pid"] != health.pid:
            found.append({"pid": health.pid, "seq": -1, "t": t, "heard": int(health.seq >= 0)})
        if found[-1]["seq"] < 0 and health.seq >= 0:
            found[-1]["seq"] = health.seq
    out = []
    for i, f in enumerate(found):
        ended = found[i + 1]["t"] if i + 1 < len(found) else None
        out.append(Instance(f["pid"], f["seq"], f["t"], ended, bool(f["heard"])))
    return out


class _Peekable:
    def __init__(self, items: Iterable[Recorded]) -> None:
        self._it = iter(items)
        self._next: Recorded | None = next(self._it, None)

    def peek(self) -> Recorded | None:
        return self._next

    def pop(self) -> Recorded | None:
        item, self._next = self._next, next(self._it, None)
        return item


def replay(agent_factory: Callable[..., Any], name: str, config: Any,
           inputs: Iterable[Recorded], tick_s: float = TICK_S,
           lives: list[Instance] | None = None, arrival: Collection[str] = (),
           ungated: Collection[str] = ()) -> ReplayRun:
    """Feed ``inputs`` (the agent's declared inputs, heartbeats included) to the agent.

    Each live process in ``lives`` becomes a new agent object (``agent_factory(rt,
    previous)``, so state that outlived a restart, such as the planner's shared map, can
    be carried over), and, like the live runtime (blackboard/agent.py), it hears inputs
    only from the heartbeat whose seq it first reported (but for the keys in ``ungated``:
    its own recorded outputs, fed back). A payload that does not decode
    is counted as rejected and skipped, as the bus's validating subscriber would.

    An input reaches the agent at its source stamp, or, for a key in ``arrival``, when
    the recorder heard it: a move is stamped with its evidence's time, not its sending's,
    and motion acts on it as it comes. ``inputs`` may be a stream (camera frames are not
    held in memory); it must be in log-time order, or in delivery-time order.
    """
    feed = _Peekable(inputs)
    arrival = frozenset(arrival)
    first_rec = feed.peek()
    first = delivery_time(first_rec, arrival) if first_rec is not None else 0.0
    clock = VirtualClock(config.clock.time_scale, start=first)
    run = ReplayRun()
    lives = lives or [Instance(pid=0, first_seq=-1, started_ns=0, ended_ns=None)]
    state: dict[str, Any] = {"rt": None, "agent": None, "life": -1, "listening": False}

    def decode(recorded: Recorded) -> Any:
        rt = state["rt"]
        if rt is None or not (rt.handlers.get(recorded.key) or recorded.key == HEARTBEAT_KEY):
            return None
        try:
            return msgspec.json.decode(recorded.data, type=schema_for(recorded.key))
        except (msgspec.ValidationError, msgspec.DecodeError, ValueError):
            run.rejected += 1
            return None

    def time_of(recorded: Recorded, message: Any) -> float:
        if recorded.key in arrival:
            return recorded.log_time_ns / 1e9
        return source_time(recorded, message)

    def new_life_at(recorded: Recorded) -> bool:
        life = state["life"]
        if life + 1 >= len(lives):
            return False
        upcoming = lives[life + 1]
        if recorded.log_time_ns >= upcoming.started_ns:
            return True
        # the beat the process had heard before its first answer starts its life
        return (upcoming.heard_before_answer and recorded.key == HEARTBEAT_KEY
                and recorded.log_time_ns >= upcoming.started_ns - BEAT_LEAD_NS
                and _beat_seq(recorded) == upcoming.first_seq)

    def deliver(recorded: Recorded, message: Any) -> bool:
        """Hand one decoded input to the agent; True if it was an input it heard."""
        rt = state["rt"]
        if message is None or rt is None:
            return False
        if recorded.key == HEARTBEAT_KEY:
            rt.heartbeat_seq = message.seq
            rt.heartbeat_at = clock.now()
            rt.estop = bool(getattr(message, "estop", False))
            if not state["listening"] and message.seq >= lives[state["life"]].first_seq:
                state["listening"] = True
            return False
        if not state["listening"] and recorded.key not in ungated:
            return False
        run.inputs += 1
        for handler in rt.handlers.get(recorded.key) or ():
            handler(message)
        return True

    def pump(until: float) -> None:
        """Inputs due by ``until`` reach the agent while it sleeps (no loop turn between)."""
        while (recorded := feed.peek()) is not None and not new_life_at(recorded):
            message = decode(recorded)
            at = time_of(recorded, message)
            if at > until:
                return
            feed.pop()
            clock.set(at)
            deliver(recorded, message)

    cpu_start = time.process_time()
    next_tick = first
    try:
        while (recorded := feed.peek()) is not None:
            while new_life_at(recorded):
                if state["agent"] is not None:
                    _close(state["agent"])
                state["life"] += 1
                clock.set(recorded.log_time_ns / 1e9)  # the process is there from its first answer
                next_tick = clock.now()
                rt = ReplayRuntime(name, config, clock)
                rt.produced = run.outputs
                rt.pump = pump
                previous = state["agent"]
                state["rt"] = rt
                state["agent"] = agent_factory(rt, previous) if previous is not None \
                    else agent_factory(rt)
                state["agent"].start()
                state["listening"] = lives[state["life"]].first_seq < 0
            agent = state["agent"]
            if agent is None:
                feed.pop()
                continue
            tick = getattr(agent, "tick", None)
            message = decode(recorded)
            at = max(clock.now(), time_of(recorded, message))
            if tick is not None:  # the live main loop turns whether or not inputs flow yet
                if (at - next_tick) / tick_s > MAX_TICKS_PER_GAP:
                    next_tick = at - MAX_TICKS_PER_GAP * tick_s
                while next_tick <= at and feed.peek() is recorded:
                    clock.set(next_tick)
                    tick()  # may sleep (and be handed inputs meanwhile): a move takes time
                    next_tick = max(next_tick + tick_s, clock.now())
            if feed.peek() is not recorded:
                continue  # handed over during a loop turn's sleep
            feed.pop()
            clock.set(at)
            next_tick = max(next_tick, clock.now())
            if deliver(recorded, message) and tick is not None:
                tick()  # the live loop turns within one period of an input
                next_tick = max(next_tick, clock.now())
        agent = state["agent"]
        if agent is not None:
            tick = getattr(agent, "tick", None)
            if tick is not None:  # the live agent ran on after the last input: let what it
                end = clock.now() + FLUSH_S  # held (fusion's reorder window) come out
                while next_tick <= end:
                    clock.set(next_tick)
                    tick()
                    next_tick = max(next_tick + tick_s, clock.now())
    finally:
        if state["agent"] is not None:
            _close(state["agent"])
    run.cpu_s = time.process_time() - cpu_start
    run.span_s = clock.now() - first
    return run


def _close(agent: Any) -> None:
    close = getattr(agent, "close", None)
    if close is not None:
        close()
