"""The scaffold every agent process shares: arguments, configuration, bus, presence, health.

An agent's ``process.py`` is ``serve(MANIFEST, argv, Agent, errors, load=config_from_args)``:
the runtime parses the common options, loads the configuration with the composition
root's loader (passed in: the blackboard knows no agent), opens a client session, then
``Agent(rt).run()`` declares its subscriptions, calls ``ready()`` and loops, calling
``beat()`` each turn. The runtime refuses a key the manifest does not declare. ``beat()`` answers the
supervisor's heartbeat from the agent's *main loop*, so a stopped or stuck loop shows up
as a missing health reply even while zenoh's own threads keep the liveliness token alive.
SIGTERM and SIGINT set ``stopping``; the session is always closed on the way out, because
zenoh's callback threads would otherwise keep the process from exiting.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import msgspec

from pneurob.blackboard.bus import Bus
from pneurob.blackboard.clock import Clock
from pneurob.blackboard.config import ConfigError
from pneurob.blackboard.log import get_logger, setup_logging
from pneurob.blackboard.manifest import AgentManifest, health_key
from pneurob.blackboard.schemas import Health, Heartbeat
from pneurob.blackboard.session import Identity, read_identity

CONNECT_ATTEMPTS = 3  # sessions tried at start before the agent gives up (exit 3)
IDENTITY_ENV = "PNEUROB_IDENTITY"  # the credentials file the supervisor gives each agent


def common_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every pneurob command takes."""
    parser.add_argument("--config", help="pneurob.toml to overlay on the defaults")
    parser.add_argument("--robot-id", help="robot id (key prefix and shared-memory names)")
    parser.add_argument("--port", type=int, help="the supervisor router's loopback port")
    parser.add_argument("--time-scale", type=float, help="run the simulated robot X times faster")


Loader = Callable[[argparse.Namespace], Any]  # the common options -> the full configuration


class UndeclaredKeyError(KeyError):
    """An agent used a key its manifest does not declare (a programming error)."""


class AgentRuntime:
    def __init__(self, manifest: AgentManifest, load: Loader,
                 argv: Sequence[str] | None = None) -> None:
        name = manifest.name
        parser = argparse.ArgumentParser(prog=f"python -m {manifest.entry}",
                                         description=manifest.summary)
        common_arguments(parser)
        self.args = parser.parse_args(argv)
        try:
            self.config = load(self.args)
        except ConfigError as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        self.manifest = manifest
        self.name = name
        setup_logging(name, self.config.log.dir or None, self.config.log.level,
                      self.config.bus.robot_id)
        self.log = get_logger()
        self.clock = Clock(self.config.clock.time_scale)
        self.stop_event = threading.Event()
        self._stop_flag = False
        self.heartbeat_seq = -1
        self.heartbeat_at = time.monotonic()
        self.estop = False
        self.state = "starting"
        self.detail = ""
        self._last_health_seq = -2
        self._last_health_at = 0.0
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        self.bus = self._connect()

    def _connect(self) -> Bus:
        """The agent's session, tried ``CONNECT_ATTEMPTS`` times (each bounded by
        ``bus.connect_timeout_s``): a link that drops while the agent starts (a router
        that restarts, a loaded machine) must not fail the robot's whole start (fault
        campaign, docs/reliability.md). Then it exits 3 with one line saying why."""
        identity = self._identity()
        for attempt in range(1, CONNECT_ATTEMPTS + 1):
            try:
                return Bus(self.config.bus, mode="client", identity=identity)
            except ConnectionError as exc:
                if attempt == CONNECT_ATTEMPTS or self._stop_flag:
                    self.log.error("no bus", error=str(exc), attempts=attempt)
                    raise SystemExit(3) from None
                self.log.warning("no bus yet: trying again", error=str(exc), attempt=attempt)
        raise AssertionError("unreachable")

    def _identity(self) -> Identity | None:
        """This agent's per-run credentials: the file the supervisor names in the
        environment, else the one ``up`` wrote in the credentials directory, else none (a
        router without authentication: a replay, a bench)."""
        bus = self.config.bus
        path = os.environ.get(IDENTITY_ENV) or (
            f"{bus.credentials_dir}/{bus.robot_id}/{self.name}.secret" if bus.auth else "")
        if not path:
            return None
        try:
            return read_identity(path)
        except ConnectionError as exc:
            self.log.error("bad credentials", error=str(exc))
            raise SystemExit(3) from None

    @property
    def stopping(self) -> bool:
        return self._stop_flag or self.stop_event.is_set()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        # only a flag: Event.set() takes a lock, and a second signal arriving while the
        # first handler holds it would deadlock the process
        self._stop_flag = True

    def _on_heartbeat(self, beat: Heartbeat) -> None:
        self.heartbeat_seq = beat.seq
        self.heartbeat_at = time.monotonic()
        self.estop = beat.estop

    def heartbeat_age(self) -> float:
        """Real seconds since the last supervisor heartbeat."""
        return time.monotonic() - self.heartbeat_at

    def publish(self, key: str, message: msgspec.Struct, block: bool = False) -> None:
        if key not in self.manifest.outputs:
            raise UndeclaredKeyError(f"{self.name} publishes {key!r}, not among its manifest outputs")
        try:
            self.bus.publish(key, message, block)
        except Exception as exc:  # a failing publish must not take the agent down
            self.log.error("publish failed", key=key, error=repr(exc))

    def subscribe(self, key: str, callback: Callable[[Any], None]) -> None:
        """Subscribe; messages reach ``callback`` only once the first heartbeat has.

        The heartbeat subscription is declared last (in ``ready``), so the first heartbeat
        shows that every earlier subscription is routed: from then on the agent sees every
        input, and the first heartbeat seq it reports marks where a replay of it starts.
        """
        if key not in self.manifest.inputs:
            raise UndeclaredKeyError(f"{self.name} subscribes {key!r}, not among its manifest inputs")

        def gated(message: Any) -> None:
            if self.heartbeat_seq >= 0:
                callback(message)

        self.bus.subscribe(key, gated)

    def ready(self, state: str = "running", listen_timeout_s: float = 2.0) -> None:
        """Announce presence (liveliness token) once subscriptions are in place.

        The heartbeat is subscribed last and presence is announced only once the first
        beat arrived (or ``listen_timeout_s`` passed, e.g. with no supervisor): an agent
        the supervisor reports running hears its inputs, none is dropped by the gate."""
        self.bus.subscribe("supervisor/heartbeat", self._on_heartbeat)
        deadline = time.monotonic() + listen_timeout_s
        while self.heartbeat_seq < 0 and time.monotonic() < deadline and not self.wait(0.01):
            pass
        self.state = state
        self.bus.declare_token(self.name)
        self.log.info("ready", state=state)
        self.beat(force=True)

    def wait_for(self, what: str, ready: Callable[[], bool], timeout: float) -> None:
        """Wait (bounded) for another agent's output before starting: state ``waiting``,
        one log line, and a one-line exit (``give_up``) if it does not come in time."""
        if ready():
            return
        self.state, self.detail = "waiting", f"waiting for {what}"
        self.log.info("waiting", waiting_for=what, timeout_s=timeout)
        deadline = time.monotonic() + timeout
        while not ready():
            if self.wait(0.01):
                raise SystemExit(0)
            if time.monotonic() > deadline:
                give_up(self, TimeoutError(f"{what} did not come within {timeout:g} s"))
        self.state, self.detail = "starting", ""
        self.log.info("waited", waited_for=what)

    def set_state(self, state: str, detail: str = "") -> None:
        changed = (state, detail) != (self.state, self.detail)
        self.state, self.detail = state, detail
        if changed:
            self.beat(force=True)

    def beat(self, force: bool = False) -> None:
        """Answer the newest heartbeat (call from the main loop, often)."""
        now = time.monotonic()
        if not force and self.heartbeat_seq == self._last_health_seq and \
                now - self._last_health_at < 0.5:
            return
        self._last_health_seq = self.heartbeat_seq
        self._last_health_at = now
        self.publish(health_key(self.name), Health(
            agent=self.name, pid=os.getpid(), seq=self.heartbeat_seq, state=self.state,
            detail=self.detail[:500], rejected=self.bus.rejected, stamp=time.time()))

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds`` real seconds; True if the agent is stopping."""
        deadline = time.monotonic() + seconds
        while True:
            if self._stop_flag:  # a signal's flag is seen within 0.1 s
                self.stop_event.set()
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return self.stopping
            if self.stop_event.wait(min(remaining, 0.1)):
                return True

    def close(self) -> None:
        self.log.info("stopping")
        self.bus.close()


def run_agent(runtime: AgentRuntime, body: Callable[[AgentRuntime], None]) -> int:
    """Run an agent body, always closing the session; exit code 0 on a requested stop."""
    try:
        body(runtime)
        return 0
    except Exception as exc:
        runtime.log.error("agent failed", error=repr(exc))
        return 1
    finally:
        runtime.close()


EXIT_UNAVAILABLE = 4  # a device, file or segment the agent cannot start without


def give_up(rt: AgentRuntime, exc: BaseException) -> NoReturn:
    """Say in one line why the agent cannot start (log and stderr), then exit."""
    rt.log.error(f"{rt.name} unavailable", error=str(exc))
    print(f"{rt.name}: {exc}", file=sys.stderr)
    raise SystemExit(EXIT_UNAVAILABLE)


def serve(manifest: AgentManifest, argv: Sequence[str] | None,
          build: Callable[[AgentRuntime], Any], errors: tuple[type[BaseException], ...] = (),
          *, load: Loader) -> int:
    """The whole life of an agent process: runtime, ``build(rt)``, ``run()``, ``close()``.

    An exception of ``errors`` raised while building is a clear one-line exit; the agent's
    optional ``close()`` runs however ``run()`` ends.
    """
    rt = AgentRuntime(manifest, load, argv)

    def body(rt: AgentRuntime) -> None:
        try:
            agent = build(rt)
        except errors as exc:
            give_up(rt, exc)
        try:
            agent.run()
        finally:
            close = getattr(agent, "close", None)
            if close is not None:
                close()

    return run_agent(rt, body)
