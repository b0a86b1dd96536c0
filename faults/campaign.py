"""Runs of the whole simulated robot with faults injected, checked on their recordings.

Each run: a fresh robot (its own id, port and directory) started with ``up --record``,
walking to the ball in a scenario; the nemesis applies the run's faults at their moments;
the run ends when the planner says so or when it times out; then ``down``, and the
invariants are checked on the recording. When the nemesis killed the supervisor itself, the
campaign does what the operator would: a new ``up`` of the same robot, which adopts the map,
the pose and the move journal the dead one left, and the run goes on (a second recording;
the invariants read both as one history, the restart intensity each supervisor's own). A
run with a violation keeps its directory (recordings and logs) as the evidence.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from pneurob.agents.motion.process import MIN_REAL_MOVE_AGE_S
from pneurob.blackboard import shm
from pneurob.blackboard.bus import Bus
from pneurob.blackboard.recording import RecordingError, read_recording
from pneurob.blackboard.schemas import EStopRequest, SupervisorCommand
from pneurob.faults import invariants as inv
from pneurob.faults.fuzz import Fuzzer
from pneurob.faults.link import LinkProxy
from pneurob.faults.nemesis import Fault, Hogs, Schedule, apply, children, draw, finish
from pneurob.faults.phase import AIM_WAIT_S, CycleWatch
from pneurob.system.config import load_config

TERMINAL = ("reached", "unreachable", "boxed_in", "flat", "not_found")
TARGETS = ("motion", "sonar", "camera", "fusion", "planner", "world")
LINKED = ("motion", "sonar", "camera", "fusion", "planner")  # agents the link nemesis may proxy
LASTING = ("starve", "estop", "link", "device", "router", "fuzz")
RECOVERY_MARGIN_S = 15.0  # real seconds a run must have left for a new up after a supervisor kill
START_TIMEOUT_S = 90.0  # real seconds per agent start in a campaign run


def lasts(fault: Fault) -> bool:
    """A fault that must be ended after its duration (SIGCONT, hogs stopped, link restored...)."""
    return fault.duration_s > 0 and fault.pid is not None or fault.nemesis in LASTING


def killed_supervisor(schedule: Any) -> bool:
    """Did the nemesis kill this run's supervisor (so its death is a fault, not a failure)?"""
    return any(f.nemesis == "kill" and f.target == "supervisor" and f.pid is not None
               for f in schedule.faults)


@dataclass
class RunResult:
    name: str
    scenario: str
    faults: list[Fault]
    state: str = ""
    reached: bool = False
    contacts: int = 0
    wall_s: float = 0.0
    violations: list[inv.Violation] = field(default_factory=list)
    facts: dict[str, Any] = field(default_factory=dict)
    recovery_s: dict[str, list[float]] = field(default_factory=dict)
    kept: str = ""
    exit_code: int | None = None
    supervisors: int = 1  # more when the nemesis killed one and a new up carried the run on
    seed: int = 0  # the world's seed (the room's noise): a control run without faults reuses it


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Robot:
    """One supervised robot for one run, started and ended by pid only."""

    def __init__(self, directory: Path, scenario: str, seed: int, time_scale: float,
                 proxied: str | None = None, router_outage: bool = False, cores: str = "") -> None:
        self.dir = directory
        self.robot_id = f"faults{os.getpid()}x{seed}"
        self.port = _free_port()
        self.time_scale = time_scale
        self.config_path = directory / "pneurob.toml"
        # the link nemesis: one agent reaches the router through a proxy of ours
        self.proxied = proxied
        self.link = LinkProxy(self.port) if proxied else None
        # the run's credentials where the campaign, running elsewhere, finds them
        table: dict[str, Any] = {"world": {"scenario": scenario, "seed": seed},
                                 "log": {"dir": str(directory / "logs")},
                                 "bus": {"credentials_dir": str(directory / "credentials")}}
        # the router nemesis: every other agent reaches the router through one proxy, which
        # cuts them all at once (what the agents see of a router that restarts)
        self.router = LinkProxy(self.port) if router_outage else None
        ports = {name: self.router.port for name in TARGETS} if self.router is not None else {}
        if self.link is not None:
            ports[proxied] = self.link.port
        # agents start slowly on a machine loaded far beyond its cores (numba, zenoh): the
        # campaign is about faults, so a start gets 90 s instead of the default 30
        table["supervisor"] = {"start_timeout_s": START_TIMEOUT_S}
        if ports:
            table["supervisor"]["agents"] = {name: {"bus_port": port} for name, port in ports.items()}
        self.cores = cores  # "0,1": the whole robot pinned there (taskset), hogs beside it
        self.config_path.write_text(tomli_w.dumps(table))
        self.config = load_config(self.config_path, robot_id=self.robot_id, port=self.port,
                                  time_scale=time_scale)
        self.recording = directory / "run.mcap"
        # one per supervisor of the run: (recording, its output, its exit code once ended)
        self.lives: list[list[Any]] = []
        self.readopted: bool | None = None
        self.proc: subprocess.Popen | None = None

    def args(self) -> list[str]:
        return ["--config", str(self.config_path), "--robot-id", self.robot_id,
                "--port", str(self.port), "--time-scale", repr(self.time_scale)]

    def up(self, record: bool = True) -> None:
        pin = ["taskset", "-c", self.cores] if self.cores else []  # inherited by every agent
        n = len(self.lives)
        recording = self.dir / ("run.mcap" if n == 0 else f"run-{n + 1}.mcap")
        out = self.dir / (("supervisor.out" if n == 0 else f"supervisor-{n + 1}.out") if record
                          else "supervisor-again.out")
        self.proc = subprocess.Popen(
            [*pin, sys.executable, "-m", "pneurob.supervisor.cli", "up", *self.args(),
             *(["--record", str(recording)] if record else [])], cwd=self.dir,
            stdin=subprocess.DEVNULL, stdout=open(out, "w"), stderr=subprocess.STDOUT)  # noqa: SIM115
        if record:
            self.lives.append([recording, out, None])

    def recover(self, wait_s: float = START_TIMEOUT_S) -> bool:
        """The operator's answer to a dead supervisor: once its agents have followed it
        (PR_SET_PDEATHSIG; motion's deadman has had its time), end whatever of the run is
        left (its recorder), then ``up`` again, recording anew. True once every agent runs."""
        self.lives[-1][2] = self.proc.returncode
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and self._leftovers():
            time.sleep(0.1)
        for pid in self._leftovers():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.up(record=True)
        deadline = time.monotonic() + wait_s
        while (time.monotonic() < deadline and self.proc.poll() is None
               and len(children(self.proc.pid)) < len(TARGETS)):
            time.sleep(0.2)
        self.readopted = self.proc.poll() is None and len(children(self.proc.pid)) >= len(TARGETS)
        return self.readopted

    def _leftovers(self) -> list[int]:
        own = os.getpid()
        return [int(e) for e in os.listdir("/proc") if e.isdigit() and int(e) != own and self._ours(int(e))]

    def segments(self) -> list[str]:
        """This robot's shared-memory files (named after its id, which only this run uses)."""
        return sorted(n for n in os.listdir(shm.SHM_DIR) if n.startswith(f"pneurob-{self.robot_id}-"))

    def down(self) -> None:
        """End the robot. If the nemesis killed the supervisor, first check what the issue
        asks of a new ``up``: that it takes over what the dead one left and ends cleanly.
        Whatever is still in /dev/shm afterwards is noted in ``left`` and then removed."""
        self._end()
        if self.lives:
            self.lives[-1][2] = self.proc.returncode
        if self.proc is not None and self.proc.returncode is not None and self.proc.returncode < 0:
            self.up(record=False)
            deadline = time.monotonic() + 2 * START_TIMEOUT_S
            while (time.monotonic() < deadline and self.proc.poll() is None
                   and len(children(self.proc.pid)) < len(TARGETS)):
                time.sleep(0.2)
            self.readopted = self.proc.poll() is None and len(children(self.proc.pid)) >= len(TARGETS)
            self._end()
        self.left = self.segments()
        for name in self.left:  # only this run's own robot id
            (shm.SHM_DIR / name).unlink(missing_ok=True)
        for proxy in (self.link, self.router):
            if proxy is not None:
                proxy.close()

    def _end(self) -> None:
        # its agents, while it is alive to be their parent (a killed one's are reparented)
        kids = list(children(self.proc.pid).values()) if self.proc is not None else []
        if self.proc is not None and self.proc.poll() is None:
            try:
                subprocess.run([sys.executable, "-m", "pneurob.supervisor.cli", "down", *self.args()],
                               cwd=self.dir, capture_output=True, timeout=60)
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:  # a down that hangs must not end the campaign
                self.proc.kill()
                self.proc.wait(timeout=10)
        # a killed supervisor's children die with it; end any we started that did not
        # and whatever else names the run's robot id (unique to this run): the recorder a
        # killed supervisor left behind (reparented, so no longer its child) ran on for an hour
        named = [int(e) for e in os.listdir("/proc") if e.isdigit() and int(e) != os.getpid()]
        for pid in {*kids, *(children(self.proc.pid).values() if self.proc else ()), *named}:
            if self._ours(pid):  # still this run's process, not a reused pid
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass

    def _ours(self, pid: int) -> bool:
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            return False
        return self.robot_id.encode() in argv


def _connect(config: Any, deadline: float) -> Bus:
    """A session as the run's operator (docs/security.md), once ``up`` wrote its credentials."""
    from pneurob.cli.client import NoSupervisorError, connect

    while time.monotonic() < deadline:
        try:
            return connect(config)
        except NoSupervisorError:
            time.sleep(0.3)
    raise RuntimeError("the robot's router did not come up")


@dataclass
class DrawnRun:
    """Everything a run takes from the campaign's random stream, drawn before it starts, so
    one run of a campaign can be played again alone (``--only``) with the same faults."""

    seed: int
    proxied: str | None
    schedule: Any


def draw_run(rng: random.Random, nemeses: list[str], faults_per_run: int,
             timeout_s: float) -> DrawnRun:
    seed = rng.randrange(1, 10_000)
    proxied = rng.choice(LINKED) if "link" in nemeses else None
    targets = [*TARGETS, "supervisor"] if "kill" in nemeses or "stop" in nemeses else list(TARGETS)
    schedule = draw(rng, nemeses, targets, faults_per_run, span_s=min(timeout_s, 30.0))
    for fault in schedule.faults:
        if fault.nemesis == "link":
            fault.target = proxied
    return DrawnRun(seed, proxied, schedule)


def run_once(index: int, rng: random.Random, nemeses: list[str], faults_per_run: int,
             scenario: str, base: Path, time_scale: float, timeout_s: float,
             cores: str = "", keep_all: bool = False, drawn: DrawnRun | None = None) -> RunResult:
    name = f"run{index:03d}"
    directory = base / name
    directory.mkdir(parents=True)
    drawn = drawn or draw_run(rng, nemeses, faults_per_run, timeout_s)
    seed, proxied, schedule = drawn.seed, drawn.proxied, drawn.schedule
    robot = Robot(directory, scenario, seed, time_scale, proxied=proxied,
                  router_outage="router" in nemeses, cores=cores)
    result = RunResult(name, scenario, schedule.faults, seed=seed)
    hogs = Hogs(cores)
    started = time.monotonic()
    bus = None
    fuzzers: list[Fuzzer] = []
    try:
        robot.up()
        bus = _connect(robot.config, started + 60)
        states: list[str] = []
        bus.subscribe("planner/state", lambda s: states.append(s.state))
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(children(robot.proc.pid)) < len(TARGETS):
            time.sleep(0.2)
        board = shm.attach_daq(robot.robot_id)  # the simulated board: device faults' lines
        fuzzer = Fuzzer(robot.config, seed)
        fuzzers.append(fuzzer)
        watch = CycleWatch()
        watch.attach(bus)
        t0 = time.monotonic()
        pending = list(schedule.faults)
        lasting: list[Fault] = []
        aimed: dict[int, tuple[Fault, float, Any]] = {}  # waiting for their phase: fault, deadline, fire
        fired: list[Fault] = []  # applied on the bus's thread, to be taken into ``lasting``
        applying = threading.Lock()

        def inject(fault: Fault, phase: str) -> None:
            with applying:
                fault.phase = phase
                apply(fault, robot.proc.pid, hogs, estop, release, robot.link, board, robot.router,
                      fuzzer)
                fired.append(fault)

        def aim(fault: Fault) -> None:
            def fire() -> None:
                if aimed.pop(id(fault), None) is not None:
                    inject(fault, fault.aim)
            aimed[id(fault)] = (fault, time.monotonic() + AIM_WAIT_S, fire)
            watch.arm(fault.aim, fire)

        def estop() -> None:
            bus.publish("operator/estop", EStopRequest(reason="nemesis", stamp=time.time()))

        def release() -> None:
            bus.publish("supervisor/command", SupervisorCommand(command="release",
                                                                reason="nemesis", stamp=time.time()))

        while time.monotonic() - t0 < timeout_s:
            if robot.proc.poll() is not None:  # the supervisor is gone: escalated, failed or killed
                if not (robot.proc.returncode < 0 and killed_supervisor(schedule)
                        and timeout_s - (time.monotonic() - t0) > RECOVERY_MARGIN_S):
                    break
                # the nemesis killed it: a new up adopts what it left, and the run goes on
                bus.close()
                bus = None
                if not robot.recover():
                    break
                bus = _connect(robot.config, time.monotonic() + 60)
                bus.subscribe("planner/state", lambda s: states.append(s.state))
                watch.attach(bus)
                board = shm.attach_daq(robot.robot_id)
                if not any(f.nemesis == "estop" for f in lasting):
                    release()  # a release the dead supervisor never heard, sent again
            now = time.monotonic() - t0
            while pending and pending[0].at <= now:
                fault = pending.pop(0)
                if fault.aim:
                    aim(fault)
                else:
                    inject(fault, watch.now())
            for key, (fault, deadline, fire) in list(aimed.items()):
                if time.monotonic() > deadline and watch.disarm(fire) and aimed.pop(key, None):
                    fault.detail = f"its phase ({fault.aim}) not heard in {AIM_WAIT_S:g} s"
                    inject(fault, watch.now())
            with applying:
                taken, fired[:] = list(fired), []
            lasting += [f for f in taken if lasts(f)]
            for fault in [f for f in lasting if time.time() - f.at >= f.duration_s]:
                finish(fault, hogs, release, robot.link, board, robot.router, fuzzer)
                lasting.remove(fault)
            if states and states[-1] in TERMINAL and not pending and not lasting and not aimed:
                break
            time.sleep(0.02)
        for fault, _deadline, fire in list(aimed.values()):
            if watch.disarm(fire):
                fault.detail = f"not applied: the run ended before its phase ({fault.aim})"
                fault.at = 0.0  # it never happened: no wall time of its own
        aimed.clear()
        with applying:
            lasting += [f for f in fired if lasts(f)]
            fired.clear()
        for fault in lasting:
            finish(fault, hogs, release, robot.link, board, robot.router, fuzzer)
        result.exit_code = robot.proc.poll()  # None: still up (down ends it); 3: escalated
        result.supervisors = max(1, len(robot.lives))
        result.state = states[-1] if states else ""
        result.reached = result.state == "reached"
    finally:
        hogs.stop()
        for fuzzer in fuzzers:
            fuzzer.stop_all()
        if bus is not None:
            bus.close()
        robot.down()
        result.wall_s = time.monotonic() - started
    _check(result, robot)
    if result.violations or keep_all:
        result.kept = str(directory)
        (directory / "faults.json").write_text(json.dumps(  # the schedule, beside its evidence
            [{"nemesis": f.nemesis, "target": f.target, "at": f.at, "ended_at": f.ended_at, "pid": f.pid,
              "detail": f.detail, "duration_s": f.duration_s, "sent": f.sent, "aim": f.aim,
              "phase": f.phase} for f in result.faults],
            indent=1))
    else:
        shutil.rmtree(directory, ignore_errors=True)
    return result


def _check(result: RunResult, robot: Robot) -> None:
    lives = getattr(robot, "lives", None) or [[robot.recording, robot.dir / "supervisor.out",
                                               result.exit_code]]
    try:
        recordings = [read_recording(life[0]) for life in lives]
    except RecordingError as exc:
        result.violations.append(inv.Violation(result.name, "-", "a readable recording", str(exc)))
        return
    tl = inv.timeline(*recordings)  # one history: the second supervisor carries the first one's run
    if robot.readopted is False:
        result.violations.append(inv.Violation(result.name, "kill supervisor", "a new up after the "
                                               "supervisor's death takes over", "it did not come up; see "
                                               "supervisor-again.out"))
    if robot.left:
        result.violations.append(inv.Violation(result.name, "-", "down leaves no shared memory",
                                               f"left in {shm.SHM_DIR}: {', '.join(robot.left)}"))
    cfg = robot.config
    deadman = cfg.motion.deadman_s
    v = result.violations
    v += inv.valves_safe_after_motion_faults(result.name, tl, result.faults, deadman)
    v += inv.estop_holds(result.name, tl, result.faults)
    dr, facts = inv.dead_reckoning(result.name, tl, cfg.world.slip_sigma_m, cfg.world.slip_sigma_deg,
                                   result.faults, slip_mean(cfg))
    v += dr
    v += inv.map_kept_after_planner_restart(result.name, tl, result.faults)
    v += inv.survives_device_faults(result.name, tl, result.faults)
    v += inv.survives_fuzz(result.name, tl, result.faults)
    v += inv.camera_recovers(result.name, tl, result.faults)
    v += inv.reconnects_after_router_outage(result.name, tl, result.faults, TARGETS)
    v += inv.no_stale_moves(result.name, tl, max(cfg.motion.max_move_age_s / cfg.clock.time_scale,
                                                 MIN_REAL_MOVE_AGE_S))
    sup = cfg.supervisor
    for index, (_recording, out, exit_code) in enumerate(lives):  # each supervisor counts its own
        life_tl = tl if len(lives) == 1 else inv.timeline(recordings[index])
        code = result.exit_code if index == len(lives) - 1 else exit_code
        v += inv.restart_intensity(result.name, life_tl, code, sup.restart_intensity,
                                   sup.restart_period_s, inv.log_restarts(Path(out)))
    result.contacts = inv.contacts(tl)
    result.facts = facts
    for fault in result.faults:
        if fault.nemesis in ("kill", "stop") and fault.pid is not None and fault.target != "supervisor":
            back = _recovered(tl, fault)
            if back is not None:
                result.recovery_s.setdefault(fault.nemesis, []).append(back)
        elif fault.nemesis == "device" and fault.target == "sonar" and fault.ended_at:
            back = next((t - fault.ended_at for t, _ in tl.get("sonar/reading", []) if t > fault.ended_at),
                        None)  # the first reading after the device came back
            if back is not None:
                result.recovery_s.setdefault("device", []).append(back)
        elif fault.nemesis == "device" and fault.target == "camera" and fault.ended_at:
            back = inv.camera_back(tl, fault)
            if back is not None:
                result.recovery_s.setdefault("device", []).append(back)
        elif fault.nemesis == "router" and fault.ended_at:
            backs = [_relinked(tl, Fault("router", agent, ended_at=fault.ended_at)) for agent in TARGETS]
            if all(b is not None for b in backs):  # every agent back on the router
                result.recovery_s.setdefault("router", []).append(max(backs))
        elif fault.nemesis == "link" and fault.ended_at:
            back = _relinked(tl, fault)
            if back is not None:
                result.recovery_s.setdefault("link", []).append(back)


def slip_mean(cfg: Any) -> tuple[float, float]:
    """The systematic slip of the run's floor and slider (metres along per step, radians per
    turn): what the slider slides on after a stroke on average (sim/mechanics.py)."""
    import numpy as np

    from pneurob.sim.mechanics import slip_model
    from pneurob.sim.scenario import load_scenario
    from pneurob.sim.world_process import drive_time

    slip = slip_model(cfg.world, load_scenario(cfg.world.scenario))
    mean = dataclasses.replace(slip, random_m=0.0, random_rad=0.0)
    rng = np.random.default_rng(0)
    along = mean.after(1.0, False, drive_time(cfg), cfg.robot, rng)[0]
    turn = mean.after(1.0, True, drive_time(cfg), cfg.robot, rng)[2]
    return along, turn


def _recovered(tl: inv.Timeline, fault: Fault) -> float | None:
    """Seconds from the fault to the agent's next health answer from a live process."""
    for t, health in tl.get(f"{fault.target}/health", []):
        if t > max(fault.at, fault.ended_at) and (fault.nemesis == "stop" or health.pid != fault.pid):
            return t - fault.at
    return None


def _relinked(tl: inv.Timeline, fault: Fault) -> float | None:
    """Seconds from the link's restoration to the agent's next health answer on the router."""
    for t, _health in tl.get(f"{fault.target}/health", []):
        if t > fault.ended_at:
            return t - fault.ended_at
    return None


def campaign(runs: int, seed: int, nemeses: list[str], faults_per_run: int = 4,
             scenarios: tuple[str, ...] = ("thesis-room",), time_scale: float = 10.0,
             timeout_s: float = 120.0, keep_dir: Path | None = None,
             cores: str = "", keep_all: bool = False,
             only: set[int] | None = None) -> list[RunResult]:
    """``runs`` runs drawn from ``seed``; with ``only``, just those run indices are played
    (the others' faults are still drawn, so each played run is the campaign's own)."""
    rng = random.Random(seed)
    base = (keep_dir or default_keep(seed)).resolve()
    base.mkdir(parents=True, exist_ok=True)
    results = []
    for i in range(runs):
        drawn = draw_run(rng, nemeses, faults_per_run, timeout_s)
        if only is None or i in only:
            results.append(run_once(i, rng, nemeses, faults_per_run, scenarios[i % len(scenarios)],
                                    base, time_scale, timeout_s, cores, keep_all, drawn))
    return results


def controls(results: list[RunResult], base: Path, time_scale: float, timeout_s: float,
             cores: str = "") -> list[RunResult]:
    """Each run that met something or missed the ball, played again without any fault: the
    same room and world seed (Jepsen's control). A control that also meets something or
    misses says the room, not the faults, did it; one that does not points at the faults.
    Runs are not repeatable to the move (the machine's timing enters the robot clock), so
    a control is evidence about the room, not a replay of the run."""
    out = []
    for r in results:
        if r.contacts or not r.reached:
            index = int(r.name[3:]) if r.name[3:].isdigit() else 0
            control = run_once(index, random.Random(0), [], 0, r.scenario, base / "control", time_scale,
                               timeout_s, cores, drawn=DrawnRun(r.seed, None, Schedule([])))
            out.append(control)
    return out


def default_keep(seed: int) -> Path:
    """Where a campaign keeps its runs unless told: run/faults/seedS under the working directory."""
    return Path(os.getcwd()) / "run" / "faults" / f"seed{seed}"


def scenarios_with_rooms(names: str, seed: int, rooms: int, keep: Path) -> list[str]:
    """The comma-separated scenario ``names``, then ``rooms`` generated rooms in ``keep``/rooms."""
    scenarios = names.split(",")
    if rooms:
        scenarios += generated_rooms(seed, rooms, keep.resolve() / "rooms")
    return scenarios


def generated_rooms(seed: int, count: int, directory: Path, size: float = 5.0) -> list[str]:
    """``count`` generated rooms (system/rooms.py, drawn from ``seed``) written as scenario
    files for the campaign; their ball stays put (the campaign's runs end at ``reached``)."""
    from pneurob.sim.scenario_writer import scenario_toml
    from pneurob.system.rooms import generate_room

    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(count):
        room = generate_room(seed * 1000 + k, size)
        room.scenario.ball_moves = []
        path = directory / f"{room.scenario.name}.toml"
        path.write_text(scenario_toml(room.scenario, comment=f"generated for the fault campaign: "
                                      f"system.rooms seed {seed * 1000 + k}, {size:g} m"))
        paths.append(str(path))
    return paths
