"""What the campaign does to a running robot: kill, stop, starve, e-stop, link, device,
router and fuzz faults (docs/reliability.md).

Every fault acts on processes this campaign started (the supervisor it launched and that
supervisor's children, found through /proc by parent pid) and is logged with the wall
time it was applied, so the invariants can be checked against the recording afterwards.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

from pneurob.faults.phase import AIMS

AIMED_SHARE = 0.5  # of kills and stops on motion, sonar, fusion, planner: aimed at their phase
NEMESES = ("kill", "stop", "starve", "estop", "link", "device", "router", "fuzz")
FUZZED = ("motion", "sonar", "camera", "fusion", "planner")  # agents with inputs we may publish
LINK_FAULTS = ("delay", "drop", "cut")
# device faults: the simulated board's fault line (blackboard/shm.py) and the agent that must survive it
DEVICE_FAULTS = {"sonar-silent": ("FAULT_SONAR_SILENT", "sonar"),
                 "sonar-error": ("FAULT_SONAR_ERROR", "sonar"),
                 "bumper-stuck": ("FAULT_BUMPER_STUCK", "motion"),
                 "valve-stuck": ("FAULT_VALVE_STUCK", "motion"),  # detail "valve-stuck V2"
                 "visca-garbage": ("FAULT_VISCA_GARBAGE", "camera"),
                 "visca-silent": ("FAULT_VISCA_SILENT", "camera"),
                 "frames-frozen": ("FAULT_FRAMES_FROZEN", "camera")}


@dataclass
class Fault:
    """One injected fault: what, to whom, when (wall seconds) and how long."""

    nemesis: str
    target: str
    at: float = 0.0
    duration_s: float = 0.0
    pid: int | None = None
    detail: str = ""
    ended_at: float = 0.0
    sent: dict[str, int] = field(default_factory=dict)  # fuzz: invalid payloads sent per key
    aim: str = ""  # kill/stop: the cycle phase it waits for (faults/phase.py); "" a random moment
    phase: str = ""  # the phase the campaign saw when it was applied

    def describe(self) -> str:
        where = f" mid-{self.phase}" if self.nemesis in ("kill", "stop") and self.phase not in ("", "idle") \
            else ""
        return f"{self.nemesis} {self.target}{where}" + (f" ({self.detail})" if self.detail else "")


@dataclass
class Schedule:
    """The faults of one run, drawn from a seed."""

    faults: list[Fault] = field(default_factory=list)


def children(parent: int) -> dict[str, int]:
    """The agent processes of a supervisor, by agent name (from their ``-m`` module)."""
    from pneurob.agents.registry import registry

    entries = {m.entry: name for name, m in registry().items()}
    found: dict[str, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as handle:
                ppid = int(handle.read().decode(errors="replace").rsplit(")", 1)[1].split()[1])
            if ppid != parent:
                continue
            with open(f"/proc/{entry}/cmdline", "rb") as handle:
                argv = handle.read().decode(errors="replace").split("\0")
        except (OSError, ValueError, IndexError):
            continue
        if "-m" in argv:
            name = entries.get(argv[argv.index("-m") + 1])
            if name:
                found[name] = int(entry)
    return found


def draw(rng: random.Random, nemeses: list[str], agents: list[str], count: int,
         span_s: float) -> Schedule:
    """``count`` faults at random moments of the first ``span_s`` seconds of a run."""
    faults = []
    for _ in range(count):
        nemesis = rng.choice(nemeses)
        at = rng.uniform(0.15, 0.85) * span_s
        if nemesis in ("kill", "stop"):
            target = rng.choice(agents)
            duration = rng.uniform(0.2, 2.0) if nemesis == "stop" else 0.0
            # half of the faults on an agent that owns a phase wait for it (faults/phase.py)
            aim = AIMS[target] if target in AIMS and rng.random() < AIMED_SHARE else ""
            faults.append(Fault(nemesis, target, at=at, duration_s=duration, aim=aim))
            continue
        elif nemesis == "starve":
            target, duration = "cpu", rng.uniform(2.0, 6.0)
        elif nemesis == "link":  # the proxied agent's link; the mode is drawn here too
            target, duration = "link", rng.uniform(0.5, 3.0)
            mode = rng.choice(LINK_FAULTS)
            detail = f"{mode} {rng.uniform(0.05, 0.5):.2f} s" if mode == "delay" else mode
            faults.append(Fault(nemesis, target, at=at, duration_s=duration, detail=detail))
            continue
        elif nemesis == "device":
            name = rng.choice(sorted(DEVICE_FAULTS))
            detail = f"{name} V{rng.randint(1, 4)}" if name == "valve-stuck" else name
            faults.append(Fault(nemesis, DEVICE_FAULTS[name][1], at=at, duration_s=rng.uniform(1.0, 4.0),
                                detail=detail))
            continue
        elif nemesis == "router":  # every agent's link to the router at once
            target, duration = "router", rng.uniform(0.5, 3.0)
        elif nemesis == "fuzz":  # invalid payloads on one agent's inputs (faults/fuzz.py)
            target, duration = rng.choice(FUZZED), rng.uniform(1.0, 3.0)
        else:
            target, duration = "estop", rng.uniform(0.5, 2.0)
        faults.append(Fault(nemesis, target, at=at, duration_s=duration))
    faults.sort(key=lambda f: f.at)
    return Schedule(faults)


class Hogs:
    """CPU hogs beside the robot: one busy process per core, for a while."""

    def __init__(self, cores: str = "") -> None:
        self.procs: list[subprocess.Popen] = []
        self.cores = cores  # "0,1": the hogs share the cores the robot is pinned to (taskset)

    def start(self, seconds: float) -> None:
        count = len(self.cores.split(",")) if self.cores else os.cpu_count() or 2
        pin = ["taskset", "-c", self.cores] if self.cores else []
        for _ in range(count):
            self.procs.append(subprocess.Popen(
                [*pin, sys.executable, "-c", f"import time\nend = time.time() + {seconds}\n"
                 "while time.time() < end: pass"],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=5)
        self.procs.clear()


def _device_line(fault: Fault) -> tuple[int, int]:
    """The board's fault line of a device fault and the value that sets it."""
    from pneurob.blackboard import shm

    name, *valve = fault.detail.split()
    return int(getattr(shm, DEVICE_FAULTS[name][0])), int(valve[0][1:]) if valve else 1


def apply(fault: Fault, supervisor_pid: int, hogs: Hogs, estop, release, link=None, board=None,
          router=None, fuzzer=None) -> None:
    """Inject one fault now; a stop, starve, link, device or fuzz fault ends after its duration."""
    fault.at = time.time()
    if fault.nemesis == "fuzz":
        fault.pid = children(supervisor_pid).get(fault.target)  # the agent that must survive it
        fuzzer.start(id(fault), fault.target)
        return
    if fault.nemesis == "device":
        fault.pid = children(supervisor_pid).get(fault.target)  # the agent that must survive it
        line, value = _device_line(fault)
        board["lines"][line] = value
        return
    if fault.nemesis == "router":
        router.set("cut")
        if link is not None:
            link.set("cut")
        return
    if fault.nemesis == "link":
        mode, *delay = fault.detail.split()
        link.set(mode, float(delay[0]) if delay else 0.0)
        return
    if fault.nemesis in ("kill", "stop"):
        pid = supervisor_pid if fault.target == "supervisor" else children(supervisor_pid).get(fault.target)
        if pid is None:
            fault.detail = "not running (restarting)"
            return
        fault.pid = pid
        os.kill(pid, signal.SIGKILL if fault.nemesis == "kill" else signal.SIGSTOP)
    elif fault.nemesis == "starve":
        hogs.start(fault.duration_s)
    elif fault.nemesis == "estop":
        estop()


def finish(fault: Fault, hogs: Hogs, release, link=None, board=None, router=None,
           fuzzer=None) -> None:
    """End a fault that lasts: SIGCONT, stop the hogs, release the e-stop, restore the link
    or the device, stop fuzzing."""
    if fault.nemesis == "fuzz":
        fault.sent, unreachable = fuzzer.stop(id(fault))
        fault.detail = f"{sum(fault.sent.values())} payloads on {len(fault.sent)} keys" + (
            f"; not reached: {'; '.join(unreachable)}"[:200] if unreachable else "")
    elif fault.nemesis == "link":
        link.set("pass")
    elif fault.nemesis == "device":
        board["lines"][_device_line(fault)[0]] = 0
    elif fault.nemesis == "router":
        router.set("pass")
        if link is not None:
            link.set("pass")
    elif fault.nemesis == "stop" and fault.pid is not None:
        try:
            os.kill(fault.pid, signal.SIGCONT)
        except ProcessLookupError:
            fault.detail = "replaced while stopped"
    elif fault.nemesis == "starve":
        hogs.stop()
    elif fault.nemesis == "estop":
        release()
    fault.ended_at = time.time()
