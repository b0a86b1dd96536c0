"""Fixtures that start real pneurob processes and always clean them up.

Every robot gets its own id and loopback port, so tests (and parallel test runs) never see
each other. Teardown never relies on process groups: it ends only the pids it started or
that the supervisor reported, then unlinks the robot's ``/dev/shm`` segments.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest
import tomli_w

from pneurob.agents.registry import registry
from pneurob.blackboard import estop_line, shm
from pneurob.blackboard.bus import Bus
from pneurob.blackboard.config import merge_tables
from pneurob.blackboard.schemas import MoveCommand, MoveResult, Truth
from pneurob.cli.client import connect
from pneurob.system.config import Config, load_config

TIME_SCALE = 20.0
_ids = itertools.count()


def free_port() -> int:
    """A loopback port nobody listens on right now (bind to port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def unique_robot_id() -> str:
    return f"t{os.getpid()}x{next(_ids)}"


# The foundation's tests run the foundation's agents only; other agents have their own tests
# (and ``FULL_STACK`` below runs whatever the default configuration enables).
FOUNDATION_AGENTS = {"supervisor": {"agents": {
    name: {"enabled": name in ("world", "motion")} for name in registry()}}}
FULL_STACK: dict = {}  # marker overlay: keep the default agent set


_deep_merge = merge_tables


def write_config(directory: Path, overlay: dict, name: str = "pneurob.toml",
                 agents: dict | None = None) -> Path:
    """Write a TOML overlay; the log dir defaults to <directory>/logs.

    Unless ``agents`` says otherwise, only the foundation's agents (world, motion) run.
    """
    data = _deep_merge({"log": {"dir": str(directory / "logs")},
                        # absolute: the test process and every CLI find the run's credentials
                        "bus": {"credentials_dir": str(directory / "credentials")},
                        # The shipped 100 ms valve watchdog is for a robot PC; here ~8 test
                        # robots share 2 cores and motion's loop can be starved past it,
                        # aborting moves. 0.4 s still acts before the 0.6 s hang verdict
                        # (bench.foundation measures the shipped value).
                        "motion": {"daq": {"watchdog_timeout_s": 0.4}}},
                       FOUNDATION_AGENTS if agents is None else agents)
    data = _deep_merge(data, overlay)
    path = directory / name
    path.write_text(tomli_w.dumps(data))
    return path


def pid_alive(pid: int) -> bool:
    """As blackboard/estop_line.py's, but a zombie counts as dead (tests wait for exits)."""
    if not estop_line.pid_alive(pid):
        return False
    # a zombie still "exists": look at its state
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def shm_segments(robot_id: str) -> list[str]:
    return sorted(p.name for p in shm.SHM_DIR.glob(f"pneurob-{robot_id}-*"))


class Robot:
    """One supervised simulated robot started with ``pneurob-supervisor up``."""

    def __init__(self, directory: Path, overlay: dict | None = None,
                 time_scale: float = TIME_SCALE, agents: dict | None = None,
                 record: Path | None = None) -> None:
        self.dir = directory
        self.record = record  # ``up --record``: every key from before the first agent
        self.robot_id = unique_robot_id()
        self.port = free_port()
        self.time_scale = time_scale
        self.config_path = write_config(directory, overlay or {}, agents=agents)
        self.config: Config = load_config(self.config_path, robot_id=self.robot_id,
                                          port=self.port, time_scale=time_scale)
        self.proc: subprocess.Popen | None = None
        self.known_pids: set[int] = set()
        self.extra_cleanup: list = []
        self._bus: Bus | None = None
        self._feeds: dict[str, Feed] = {}
        self._seq = itertools.count(1)

    # --- command lines -------------------------------------------------------------------

    def args(self) -> list[str]:
        return ["--config", str(self.config_path), "--robot-id", self.robot_id,
                "--port", str(self.port), "--time-scale", repr(self.time_scale)]

    def supervisor_cli(self, *command: str, timeout: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "pneurob.supervisor.cli", *command, *self.args()],
            cwd=self.dir, capture_output=True, text=True, timeout=timeout)

    def pneurob_cli(self, *command: str, timeout: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "pneurob.cli.main", *command, *self.args()],
                              cwd=self.dir, capture_output=True, text=True, timeout=timeout)

    # --- life cycle ----------------------------------------------------------------------

    def start(self) -> None:
        self.stdout = open(self.dir / "supervisor.out", "w")  # noqa: SIM115
        self.stderr = open(self.dir / "supervisor.err", "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pneurob.supervisor.cli", "up", *self.args(),
             *(["--record", str(self.record)] if self.record else [])],
            cwd=self.dir, stdin=subprocess.DEVNULL, stdout=self.stdout, stderr=self.stderr)
        self.known_pids.add(self.proc.pid)

    def stderr_text(self) -> str:
        return (self.dir / "supervisor.err").read_text()

    @property
    def bus(self) -> Bus:
        """The test process's client session (closed in teardown)."""
        if self._bus is None:
            self._bus = connect(self.config, timeout_s=5.0)
        return self._bus

    def feed(self, key: str) -> Feed:
        """A lazily created subscription on a key (given time to reach the router)."""
        if key not in self._feeds:
            self._feeds[key] = Feed(self.bus, key)
            time.sleep(0.2)
        return self._feeds[key]

    def publish_move(self, move: str) -> int:
        """Publish a test move on operator/move; its seq."""
        self.feed("motion/result")
        seq = next(self._seq) + 1_000_000
        self.bus.publish("operator/move", MoveCommand(seq=seq, move=move, source="test",
                                                      stamp=time.time()))
        return seq

    def result(self, seq: int, timeout: float = 10.0) -> MoveResult:
        return self.feed("motion/result").wait(lambda r: r.seq == seq, timeout=timeout)

    def move(self, move: str, timeout: float = 10.0) -> MoveResult:
        return self.result(self.publish_move(move), timeout)

    def truth(self, after: float | None = None) -> Truth:
        """A sim/truth message sent after ``after`` (default: now)."""
        feed = self.feed("sim/truth")
        return feed.wait(after=time.monotonic() if after is None else after)

    def status(self, timeout: float = 2.0) -> dict | None:
        """The supervisor's status as builtins (None if it did not answer)."""
        try:
            payload = self.bus.query("supervisor/status", timeout=timeout)
        except Exception:
            return None
        if payload is None:
            return None
        status = msgspec.json.decode(payload)
        for agent in status["agents"].values():
            if agent.get("pid"):
                self.known_pids.add(agent["pid"])
        return status

    def wait_for(self, predicate, timeout: float = 30.0, what: str = "condition",
                 interval: float = 0.02) -> dict:
        """Poll the status until ``predicate(status)`` holds; the status that satisfied it."""
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise AssertionError(f"supervisor exited ({self.proc.returncode}) waiting for "
                                     f"{what}: {self.stderr_text()[-2000:]}")
            status = self.status(timeout=1.0)
            if status is not None:
                last = status
                if predicate(status):
                    return status
            time.sleep(interval)
        raise AssertionError(f"timed out waiting for {what}; last status {last}")

    def wait_router(self, timeout: float = 60.0) -> None:
        """Until the supervisor's router accepts connections on this robot's port."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise AssertionError(f"supervisor exited: {self.stderr_text()[-2000:]}")
            with contextlib.suppress(OSError), socket.create_connection(
                    ("127.0.0.1", self.port), timeout=0.2):
                return
            time.sleep(0.05)
        raise AssertionError(f"router not listening on 127.0.0.1:{self.port} after {timeout} s")

    def wait_running(self, timeout: float = 60.0) -> dict:
        return self.wait_for(all_running, timeout, "all agents running")

    def daq(self) -> shm.Segment:
        return shm.attach_daq(self.robot_id)

    def cleanup(self) -> None:
        """Down, then SIGKILL whatever known pid survived, then unlink the segments."""
        for action in reversed(self.extra_cleanup):
            with contextlib.suppress(Exception):
                action()
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(Exception):
                self.status(timeout=0.5)  # learn the latest agent pids
            with contextlib.suppress(Exception):
                self.supervisor_cli("down", timeout=30)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        if self._bus is not None:
            self._bus.close()
            self._bus = None
        for pid in sorted(self.known_pids):
            if pid_alive(pid):
                for sig in (signal.SIGCONT, signal.SIGKILL):
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, sig)
        if self.proc is not None:
            with contextlib.suppress(Exception):
                self.proc.wait(timeout=5)
        for name in shm_segments(self.robot_id):
            shm.unlink_segment(name)
        for handle in (getattr(self, "stdout", None), getattr(self, "stderr", None)):
            if handle is not None:
                handle.close()


class Feed:
    """Every message received on one key, with its arrival time (monotonic)."""

    def __init__(self, bus: Bus, key: str) -> None:
        self.key = key
        self.items: list[tuple[float, msgspec.Struct]] = []
        self._cond = threading.Condition()
        bus.subscribe(key, self._on)

    def _on(self, message: msgspec.Struct) -> None:
        with self._cond:
            self.items.append((time.monotonic(), message))
            self._cond.notify_all()

    def wait(self, predicate=lambda m: True, after: float = 0.0, timeout: float = 10.0):
        """The first message that arrived after ``after`` and satisfies ``predicate``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for at, message in self.items:
                    if at >= after and predicate(message):
                        return message
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"nothing matching on {self.key} in {timeout} s")
                self._cond.wait(remaining)

    def latest(self, timeout: float = 5.0):
        return self.wait(after=time.monotonic(), timeout=timeout)


def all_running(status: dict) -> bool:
    agents = status["agents"]
    return bool(agents) and all(a["state"] == "running" and a["pid"] for a in agents.values())


@contextlib.contextmanager
def robot_running(directory: Path, overlay: dict | None = None,
                  agents: dict | None = None, feeds: tuple[str, ...] = ()) -> Iterator[Robot]:
    """``feeds``: keys subscribed as soon as the router listens, before the agents run: a
    test that counts every move must hear the first (subscribed after the agents were
    running, a loaded CI machine saw 3 of the thesis room's dozen motion results)."""
    robot = Robot(directory, overlay, agents=agents)
    try:
        robot.start()
        if feeds:
            robot.wait_router()
            for key in feeds:
                robot.feed(key)
        robot.wait_running()
        yield robot
    finally:
        robot.cleanup()


@pytest.fixture
def robot_id() -> str:
    return unique_robot_id()


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary cwd (the default log dir run/logs lands there)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture
def config_writer(tmp_path: Path):
    def write(overlay: dict, name: str = "pneurob.toml") -> Path:
        return write_config(tmp_path, overlay, name)
    return write


@pytest.fixture(scope="module")
def running_robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Robot]:
    """One robot shared by a module's tests (state is restored by each test)."""
    with robot_running(tmp_path_factory.mktemp("robot")) as robot:
        yield robot


@pytest.fixture
def robot_factory(tmp_path: Path):
    """Start a robot of one's own (with a config overlay); always cleaned up."""
    robots: list[Robot] = []

    def make(overlay: dict | None = None, wait: bool = True) -> Robot:
        directory = tmp_path / f"r{len(robots)}"
        directory.mkdir()
        robot = Robot(directory, overlay)
        robots.append(robot)
        robot.start()
        if wait:
            robot.wait_running()
        return robot

    try:
        yield make
    finally:
        for robot in robots:
            robot.cleanup()


@pytest.fixture
def daq_segment():
    """A simulated board's segment of its own (robot id, segment), unlinked afterwards."""
    robot_id = f"unit{uuid.uuid4().hex[:8]}"
    segment = shm.create_daq(robot_id)
    try:
        yield robot_id, segment
    finally:
        shm.unlink_segment(shm.segment_name(robot_id, "daq"))
