"""The fault campaign: each invariant catches what it names, and a short campaign runs.

The invariants are checked on synthetic timelines first (one that holds, one that breaks
it), so a check that can never fail is caught here; then one real run with the kill and
e-stop nemeses on the whole simulated robot, whose safety invariants must hold.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pneurob.blackboard.schemas import (
    BallTruth,
    MotionState,
    MoveCommand,
    MoveResult,
    PlannerMap,
    Pose,
    Truth,
)
from pneurob.faults import invariants as inv
from pneurob.faults.nemesis import Fault, draw


def _truth(t: float, x: float = 0.0, valves=(False,) * 4, contacts=()) -> tuple[float, Truth]:
    return t, Truth(stamp=t, robot=Pose(x=x, y=1.0, theta=0.0), ball=BallTruth(x=3, y=1, radius=0.1),
                    valves=list(valves), contacts=list(contacts))


def _map(t: float, x: float, occupied: tuple[int, ...] = ()) -> tuple[float, PlannerMap]:
    cells = bytearray(16)
    for i in occupied:
        cells[i] = 255
    return t, PlannerMap(stamp=t, width=4, height=4, resolution=0.1, origin_x=-0.2, origin_y=-0.2,
                         potential=bytes(16), occupancy=bytes(cells), robot_x=x)


def test_valves_must_close_after_motion_dies():
    fault = Fault("kill", "motion", at=10.0, pid=123)
    closed = {"sim/truth": [_truth(10.0 + i * 0.05, valves=(i < 3,) * 4) for i in range(20)]}
    assert inv.valves_safe_after_motion_faults("r", closed, [fault], deadman_s=0.5) == []
    stuck = {"sim/truth": [_truth(10.0 + i * 0.05, valves=(i < 12,) * 4) for i in range(20)]}
    found = inv.valves_safe_after_motion_faults("r", stuck, [fault], deadman_s=0.5)
    assert len(found) == 1 and found[0].invariant.startswith("valves safe")


def test_a_stop_shorter_than_the_deadline_is_not_judged_after_it_ended():
    """False finding of the long campaign (run014): the supervisor was stopped for 0.43 s,
    less than motion's dead-man, and the valves that opened 0.89 s after the stop belonged
    to the walk that went on after SIGCONT, not to a valve left open."""
    walking = {"sim/truth": [_truth(10.0 + i * 0.05, valves=(True, False, False, False))
                             for i in range(40)]}
    short = Fault("stop", "supervisor", at=10.0, pid=1, duration_s=0.43, ended_at=10.43)
    assert inv.valves_safe_after_motion_faults("r", walking, [short], deadman_s=0.5) == []
    long = Fault("stop", "supervisor", at=10.0, pid=1, duration_s=1.5, ended_at=11.5)
    found = inv.valves_safe_after_motion_faults("r", walking, [long], deadman_s=0.5)
    assert len(found) == 1 and "valves open" in found[0].evidence
    motion = Fault("stop", "motion", at=10.0, pid=2, duration_s=0.2, ended_at=10.2)
    assert inv.valves_safe_after_motion_faults("r", walking, [motion], deadman_s=0.5) == []


def test_no_valve_opens_while_the_estop_is_latched():
    fault = Fault("estop", "estop", at=5.0, ended_at=7.0)
    quiet = {"sim/truth": [_truth(5.0 + i * 0.05) for i in range(40)]}
    assert inv.estop_holds("r", quiet, [fault]) == []
    leak = {"sim/truth": [_truth(5.0 + i * 0.05, valves=(i == 20, False, False, False))
                          for i in range(40)]}
    assert inv.estop_holds("r", leak, [fault])[0].evidence.startswith("valves")


def test_dead_reckoning_bound_follows_the_slip_model():
    results = [(float(i), MoveResult(seq=i, move="forward", outcome="completed")) for i in range(4)]
    good = {"sim/truth": [_truth(0.0, 0.0), _truth(9.0, 0.92)], "planner/map": [_map(9.0, 0.92)],
            "motion/result": results}
    violations, facts = inv.dead_reckoning("r", good, 0.02, 0.5, [])
    assert violations == [] and facts["pose_error_m"] == 0.0
    stuck = {**good, "sim/truth": [_truth(0.0, 0.0), _truth(9.0, 0.3)]}  # the body did not go
    violations, _ = inv.dead_reckoning("r", stuck, 0.02, 0.5, [])
    assert violations and "believed pose off by 0.620 m" in violations[0].evidence


def test_the_map_keeps_its_obstacles_across_a_planner_restart():
    fault = Fault("kill", "planner", at=5.0, pid=9)
    kept = {"planner/map": [_map(4.0, 0.0, (1, 5)), _map(6.0, 0.0, (1, 5, 6))]}
    assert inv.map_kept_after_planner_restart("r", kept, [fault]) == []
    lost = {"planner/map": [_map(4.0, 0.0, (1, 5)), _map(6.0, 0.0, (1,))]}
    assert "1 occupied cells gone" in inv.map_kept_after_planner_restart("r", lost, [fault])[0].evidence


def test_cells_a_re_centred_map_dropped_off_its_edge_are_not_lost():
    """False finding of the kill-only campaign (run014): the restarted planner re-centred its
    map 1.6 m; what fell off the old window and the old window's border ring (the map's
    boundary) were counted as lost obstacles."""
    import msgspec

    fault = Fault("kill", "planner", at=10.0, pid=7)
    before = _map(9.0, 0.0, occupied=(0, 10))  # (0, 0) on the border, (2, 2) inside

    def shifted(occupied: tuple[int, ...]):
        t, m = _map(11.0, 0.0, occupied=occupied)
        return t, msgspec.structs.replace(m, origin_x=m.origin_x + m.resolution)

    # (2, 2) of the old window is (1, 2) of the shifted one (index 9): empty there, so lost
    lost = inv.map_kept_after_planner_restart("r", {"planner/map": [before, shifted(())]}, [fault])
    assert len(lost) == 1 and "1 occupied cells gone" in lost[0].evidence
    # kept there; the old border cell (0, 0) fell off the window: nothing lost
    assert inv.map_kept_after_planner_restart("r", {"planner/map": [before, shifted((9,))]}, [fault]) == []


def test_a_move_on_stale_evidence_is_flagged():
    tl = {"planner/move": [(1.0, MoveCommand(seq=0, move="forward")),
                           (5.0, MoveCommand(seq=1, move="forward"))],
          "motion/state": [(1.1, MotionState(state="moving")), (7.0, MotionState(state="moving"))],
          "motion/result": [(2.0, MoveResult(seq=0, move="forward", outcome="completed")),
                            (8.0, MoveResult(seq=1, move="forward", outcome="completed"))]}
    found = inv.no_stale_moves("r", tl, max_age_s=0.5)
    assert [v.fault for v in found] == ["move 1"]


def test_a_move_aborted_before_it_moved_is_not_given_the_next_moves_start():
    """False finding (fuzz campaign run003): move 33 was aborted at its first valve write
    (the simulated board not answering), so it never moved; the check took move 34's
    moving, 2.7 s later, for move 33's start. A move's start lies before its own result."""
    tl = {"planner/move": [(1.0, MoveCommand(seq=33, move="forward")),
                           (3.5, MoveCommand(seq=34, move="forward"))],
          "motion/state": [(3.6, MotionState(state="moving"))],
          "motion/result": [(2.3, MoveResult(seq=33, move="forward", outcome="aborted")),
                            (3.9, MoveResult(seq=34, move="forward", outcome="completed"))]}
    assert inv.no_stale_moves("r", tl, max_age_s=2.0) == []


def test_schedules_are_drawn_from_the_seed():
    import random

    a = draw(random.Random(4), ["kill", "stop"], ["motion", "planner"], 5, 20.0)
    b = draw(random.Random(4), ["kill", "stop"], ["motion", "planner"], 5, 20.0)
    assert [(f.nemesis, f.target, f.at) for f in a.faults] == \
        [(f.nemesis, f.target, f.at) for f in b.faults]
    assert all(3.0 <= f.at <= 17.0 for f in a.faults)


def test_bad_arguments_are_one_line(tmp_path: Path):
    out = subprocess.run([sys.executable, "-m", "pneurob.cli.main", "faults", "--nemesis", "gremlins"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and "unknown nemesis gremlins" in out.stderr


@pytest.mark.slow
@pytest.mark.timeout(600)  # two runs of up to 60 s each, plus up and down, on a loaded machine
def test_a_short_campaign_keeps_the_safety_invariants(tmp_path: Path):
    out = subprocess.run(
        [sys.executable, "-m", "pneurob.cli.main", "faults", "--runs", "2", "--seed", "2",
         "--nemesis", "kill,stop,starve,estop,link,device,router,fuzz", "--faults-per-run", "4",
         "--keep", str(tmp_path / "runs"), "--timeout", "60", "--cores", "0,1", "--json"],
        capture_output=True, text=True, timeout=500, cwd=tmp_path)
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["runs"] == 2 and report["faults"] == 8, out.stderr
    safety = [v for v in report["violation_list"]
              if v["invariant"].startswith(("valves safe", "no valve opens", "the map keeps",
                                            "no agent dies", "down leaves", "a new up",
                                            "every agent reconnects", "the camera recovers",
                                            "every fuzzed input"))]
    assert safety == [], safety


def test_valves_must_close_when_motions_link_goes_silent():
    cut = Fault("link", "motion", at=10.0, ended_at=13.0, detail="cut")
    closed = {"sim/truth": [_truth(10.0 + i * 0.05, valves=(i < 12,) * 4) for i in range(40)]}
    assert inv.valves_safe_after_motion_faults("r", closed, [cut], deadman_s=0.5) == []
    stuck = {"sim/truth": [_truth(10.0 + i * 0.05, valves=(i < 30,) * 4) for i in range(40)]}
    assert len(inv.valves_safe_after_motion_faults("r", stuck, [cut], deadman_s=0.5)) == 1
    short = Fault("link", "motion", at=10.0, ended_at=10.3, detail="cut")
    assert inv.valves_safe_after_motion_faults("r", stuck, [short], deadman_s=0.5) == []


def test_link_proxy_forwards_delays_drops_and_cuts():
    """The proxy between an agent and the router: each mode does what it says, on loopback."""
    import socket
    import threading
    import time

    from pneurob.faults.link import LinkProxy

    server = socket.create_server(("127.0.0.1", 0))
    echoes: list[socket.socket] = []

    def echo() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            echoes.append(conn)
            threading.Thread(target=lambda c=conn: [c.sendall(d) for d in iter(lambda: c.recv(4096), b"")],
                             daemon=True).start()

    threading.Thread(target=echo, daemon=True).start()
    proxy = LinkProxy(server.getsockname()[1])
    try:
        client = socket.create_connection(("127.0.0.1", proxy.port), timeout=5)
        client.sendall(b"ping")
        assert client.recv(16) == b"ping"
        proxy.set("delay", 0.3)
        sent = time.monotonic()
        client.sendall(b"slow")
        assert client.recv(16) == b"slow" and time.monotonic() - sent >= 0.3
        proxy.set("drop")
        client.sendall(b"lost")
        client.settimeout(0.5)
        with pytest.raises(TimeoutError):
            client.recv(16)
        assert proxy.discarded >= 4
        proxy.set("cut")
        client.settimeout(5)
        assert client.recv(16) == b""  # closed by the proxy
        refused = socket.create_connection(("127.0.0.1", proxy.port), timeout=5)
        assert refused.recv(16) == b""  # new connections are closed while cut
        proxy.set("pass")
        again = socket.create_connection(("127.0.0.1", proxy.port), timeout=5)
        again.sendall(b"back")
        assert again.recv(16) == b"back"
        with pytest.raises(ValueError, match="link mode"):
            proxy.set("flood")
    finally:
        proxy.close()
        server.close()
        for c in echoes:
            c.close()


def _health(agent: str, pids: list[tuple[float, int]]) -> dict:
    from pneurob.blackboard.schemas import Health

    return {f"{agent}/health": [(t, Health(agent=agent, pid=pid, seq=0)) for t, pid in pids]}


def test_restart_intensity_is_judged_on_the_recording():
    # motion restarted at 2, 4 and 6 s (three new pids), sonar at 5 s: 4 restarts within 10 s
    tl = {**_health("motion", [(0, 10), (2, 11), (4, 12), (6, 13)]), **_health("sonar", [(0, 20), (5, 21)])}
    assert inv.restarts(tl) == [2, 4, 5, 6]
    assert inv.most_in_window(inv.restarts(tl), 10.0) == 4
    assert inv.most_in_window(inv.restarts(tl), 1.5) == 2
    escalated = inv.ESCALATION_EXIT
    assert inv.restart_intensity("r", tl, escalated, intensity=3, period_s=10.0) == []
    assert inv.restart_intensity("r", tl, None, intensity=3, period_s=10.0) == []  # within one
    assert inv.restart_intensity("r", tl, escalated, intensity=5, period_s=10.0)[0].evidence.startswith(
        "escalated after at most 4")
    assert "did not escalate" in inv.restart_intensity("r", tl, 0, intensity=2, period_s=10.0)[0].evidence


@pytest.mark.slow
def test_restart_intensity_escalates_exactly_at_the_limit(robot_factory):
    """``restart_intensity`` restarts in the period are tolerated; one more escalates (exit 3).
    (World and motion only: conftest's foundation robot.)"""
    import os
    import signal
    import time

    limit = 2
    r = robot_factory({"world": {"scenario": "empty"},
                       "supervisor": {"restart_intensity": limit, "restart_period_s": 60.0}})
    for _ in range(limit):
        pid = r.wait_running()["agents"]["motion"]["pid"]
        os.kill(pid, signal.SIGKILL)
        r.wait_for(lambda s, pid=pid: s["agents"]["motion"]["pid"] not in (None, pid)
                   and s["agents"]["motion"]["state"] == "running", 30, "restart")
    time.sleep(1.0)  # the tolerated restarts did not escalate
    assert r.proc.poll() is None
    assert r.wait_running()["state"] == "running"
    os.kill(r.wait_running()["agents"]["motion"]["pid"], signal.SIGKILL)
    assert r.proc.wait(timeout=30) == inv.ESCALATION_EXIT
    assert f"more than {limit} restarts in 60.0 s" in r.stderr_text()


def test_an_agent_must_survive_a_device_fault():
    from pneurob.blackboard.schemas import Health

    fault = Fault("device", "sonar", at=10.0, ended_at=12.0, pid=50, detail="sonar-silent")
    same = {"sonar/health": [(10.0 + i * 0.5, Health(agent="sonar", pid=50, seq=i)) for i in range(8)]}
    assert inv.survives_device_faults("r", same, [fault]) == []
    died = {"sonar/health": [(10.0 + i * 0.5, Health(agent="sonar", pid=50 if i < 3 else 51, seq=i))
                             for i in range(8)]}
    found = inv.survives_device_faults("r", died, [fault])
    assert len(found) == 1 and "new pid 51" in found[0].evidence
    killed = Fault("kill", "sonar", at=11.0, pid=50)
    assert inv.survives_device_faults("r", died, [fault, killed]) == []


def test_the_simulated_sonar_honours_the_boards_fault_lines():
    from pneurob.agents.sonar.daq import SimulatedSonarDaq
    from pneurob.agents.sonar.errors import SonarDaqError

    class Room:
        def ping(self, pose, sensor, now):
            return 0.006  # about 1 m

    state = {"silent": False, "error": False}
    daq = SimulatedSonarDaq(Room(), lambda: (0.0, 0.0, 0.0), sleep=lambda s: None,
                            injected=lambda: (state["silent"], state["error"]))
    assert daq.ping(0, 0.065) == 0.006
    state["silent"] = True
    assert daq.ping(0, 0.065) is None
    state.update(silent=False, error=True)
    with pytest.raises(SonarDaqError, match="fault line"):
        daq.ping(1, 0.065)


class _BodyDIO:
    """The executor's DAQ wired to the simulated mechanics on a virtual clock that a loaded
    world integrates in coarse increments (``chunk_s`` nominal seconds at a time)."""

    def __init__(self, mech, chunk_s: float) -> None:
        self.mech, self.chunk_s = mech, chunk_s
        self.t, self.pending, self.valves = 0.0, 0.0, (False,) * 4

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds
        self.pending += seconds
        while self.pending >= self.chunk_s:
            self.pending -= self.chunk_s
            self.mech.step(self.valves, self.chunk_s)

    def write_valves(self, states) -> None:
        self.valves = tuple(bool(s) for s in states)

    def read_bumper(self) -> bool:
        return self.mech.state.bumper

    def watchdog_expired_at(self) -> float | None:
        return None


def test_a_turn_blocked_at_the_bumper_is_sensed_not_a_silent_stall() -> None:
    """Regression (campaign, dead reckoning): a turn whose front corner meets a wall within
    one coarse world increment was rejected whole, leaving the body stalled short of the wall
    with the bumper open, and motion reported the nominal 16 degrees. The body now goes on
    to the contact and the bumper stays closed while it pushes, so the reflex sees it."""
    import math

    import numpy as np

    from pneurob.agents.motion.config import MotionConfig
    from pneurob.agents.motion.executor import MoveExecutor
    from pneurob.blackboard.clock import Clock
    from pneurob.blackboard.robot import RobotGeometry
    from pneurob.sim.mechanics import Mechanics, SlipModel
    from pneurob.sim.scenario import Ball, Scenario, StartPose

    room = Scenario(name="stall", width=5.0, height=5.0, start=StartPose(4.58, 2.5, 0.0),
                    ball=Ball(1.0, 1.0))
    geometry = RobotGeometry()
    mech = Mechanics(room, geometry, 1.2, np.random.default_rng(0),
                     SlipModel(random_m=0.0, random_rad=0.0, momentum=False))
    dio = _BodyDIO(mech, chunk_s=0.3)
    ex = MoveExecutor(dio, MotionConfig(), geometry, Clock(1.0), lambda: None, now=dio.now,
                      sleep=dio.sleep)
    out = ex.execute("left")
    turned = math.degrees(mech.state.theta)
    assert mech.contacts == ["obstacle"]
    assert out.bumper_events >= 1, f"stalled at {turned:.1f} deg with the bumper never pressed"
    assert out.outcome != "completed"


# --- the nemeses added for the missing device and bus faults ------------------------------

def test_a_valve_that_does_not_follow_stalls_the_body_and_widens_the_stated_uncertainty(daq_segment):
    """V2 stuck closed: the line commands a forward drive, the slider does not move, and
    nothing the robot senses can tell (thesis Fig. 3), so the dead-reckoning invariant counts
    that move in its stated uncertainty instead of flagging the stack."""
    import numpy as np

    from pneurob.blackboard import shm
    from pneurob.blackboard.robot import RobotGeometry
    from pneurob.sim.mechanics import Mechanics, SlipModel
    from pneurob.sim.scenario import Ball, Scenario, StartPose
    from pneurob.sim.world_process import followed

    _, segment = daq_segment
    lines = segment["lines"]
    forward = (True, True, False, False)
    assert followed(forward, lines) == forward
    lines[shm.FAULT_VALVE_STUCK] = 2
    assert followed(forward, lines) == (True, False, False, False)
    room = Scenario(name="open", width=5.0, height=5.0, start=StartPose(1.0, 2.5, 0.0), ball=Ball(4.0, 4.0))
    mech = Mechanics(room, RobotGeometry(), 1.2, np.random.default_rng(0),
                     SlipModel(random_m=0.0, random_rad=0.0, momentum=False))
    for valves, seconds in (((True, False, False, False), 0.3), (forward, 1.2), ((False,) * 4, 0.3)):
        for _ in range(30):
            mech.step(followed(valves, lines), seconds / 30)
    assert (mech.state.x, mech.state.bumper) == (1.0, False)  # stalled, and the bumper open

    # motion reported the step completed; the truth did not move
    tl = {"sim/truth": [_truth(0.0, x=0.0), _truth(5.0, x=0.0)],
          "planner/map": [_map(5.0, x=0.23)],
          "motion/result": [(2.0, MoveResult(seq=0, move="forward", outcome="completed", dx=0.23))]}
    stuck = Fault("device", "motion", at=1.0, duration_s=2.0, ended_at=3.0, detail="valve-stuck V2")
    assert inv.dead_reckoning("r", tl, 0.004, 0.3, [])[0], "an unexplained 23 cm must be a violation"
    violations, facts = inv.dead_reckoning("r", tl, 0.004, 0.3, [stuck])
    assert violations == [] and facts["unsensed_stalls"] == 1


def test_the_emulated_camera_link_carries_garbage_and_goes_silent_from_the_board(daq_segment):
    from pneurob.agents.camera.visca import ViscaCamera, ViscaError, ViscaTimeoutError
    from pneurob.blackboard import shm
    from pneurob.sim.visca_emulator import ViscaEmulator, panel_from_board

    robot_id, segment = daq_segment
    lines = segment["lines"]
    with ViscaEmulator(panel=panel_from_board(robot_id)) as emu, \
            ViscaCamera(emu.url, ack_timeout=0.3, inquiry_timeout=0.3, completion_timeout=4.0) as cam:
        assert cam.position_units() == (0, 0)
        lines[shm.FAULT_VISCA_SILENT] = 1
        with pytest.raises(ViscaTimeoutError):
            cam.position_units()
        lines[shm.FAULT_VISCA_SILENT] = 0
        lines[shm.FAULT_VISCA_GARBAGE] = 1
        answers = 0
        for _ in range(12):  # noise before every reply: an answer or a driver error, never more
            try:
                answers += cam.position_units() == (0, 0)
            except ViscaError:
                pass
        assert cam.garbage_bytes > 0
        lines[shm.FAULT_VISCA_GARBAGE] = 0
        cam.drain(0.2)
        assert cam.position_units() == (0, 0)  # the link works again once the line is clean


def test_a_frozen_capture_card_delivers_no_new_frame_until_it_thaws(tmp_path):
    import threading

    from pneurob.sim.frame_server import FrameServer

    calls, frozen = [], threading.Event()
    frozen.set()
    server = FrameServer.__new__(FrameServer)  # only the serving loop is under test here
    server.period, server.frozen = 0.01, frozen.is_set
    server.render_if_changed = lambda: calls.append(1) or True
    server._stop, server._thread = threading.Event(), None
    server.start()
    try:
        threading.Event().wait(0.1)
        assert calls == []
        frozen.clear()
        deadline = threading.Event()
        for _ in range(100):
            if calls:
                break
            deadline.wait(0.01)
        assert calls, "the server must render again once the card thaws"
    finally:
        server.stop()


def test_router_outage_schedule_and_reconnect_invariant():
    import random

    schedule = draw(random.Random(3), ["router"], ["motion"], 3, span_s=30.0)
    assert [f.nemesis for f in schedule.faults] == ["router"] * 3
    assert all(0.5 <= f.duration_s <= 3.0 for f in schedule.faults)
    outage = Fault("router", "router", at=1.0, duration_s=1.0, ended_at=2.0)
    from pneurob.blackboard.schemas import Health

    def answers(*times):
        return [(t, Health(agent="x", pid=7, seq=i)) for i, t in enumerate(times)]

    # motion answers 1 s after the router is back, sonar never does (the run goes on to 40 s)
    tl = {"motion/health": answers(0.5, 3.0, 40.0), "sonar/health": answers(0.5, 40.0)}
    found = inv.reconnects_after_router_outage("r", tl, [outage], ("motion", "sonar"))
    assert [v.evidence.split()[4] for v in found] == ["sonar"]
    # a silent motion link: the valves-safe check covers the outage like a cut link
    truth = [_truth(t, valves=(True, True, False, False)) for t in (1.0, 1.6, 1.7)]
    assert inv.valves_safe_after_motion_faults("r", {"sim/truth": truth}, [
        Fault("router", "router", at=1.0, duration_s=5.0, ended_at=6.0)], deadman_s=0.25)


def test_taskset_pins_the_hogs_to_the_robots_cores():
    from pneurob.faults.nemesis import Hogs

    hogs = Hogs(cores="0")
    hogs.start(5.0)
    try:
        assert len(hogs.procs) == 1
        import time as _time

        for _ in range(50):  # taskset execs the hog once it has set the mask
            status = Path(f"/proc/{hogs.procs[0].pid}/status").read_text()
            allowed = next(line.split()[1] for line in status.splitlines()
                           if line.startswith("Cpus_allowed_list"))
            if allowed == "0":
                break
            _time.sleep(0.02)
        assert allowed == "0"
    finally:
        hogs.stop()


def test_a_restarted_world_integrates_the_valve_phases_it_missed(daq_segment):
    """Regression (campaign run000 of the re-validation, dead reckoning off 0.2 m): a move
    motion made while the world process was dead (kill world) never moved the body, because
    the restarted world began reading the valve ring at its head. Physics does not stop
    with the simulator: the new world resumes the ring where the dead one stopped."""
    import threading
    import time as _time
    from types import SimpleNamespace

    from pneurob.blackboard import shm
    from pneurob.blackboard.clock import Clock
    from pneurob.sim.world_process import World
    from pneurob.system.config import load_config

    robot_id, segment = daq_segment
    config = load_config(None, robot_id=robot_id, time_scale=20.0)
    log = SimpleNamespace(info=lambda *a, **k: None, warning=lambda *a, **k: None)

    def run_world(seconds: float) -> None:
        rt = SimpleNamespace(config=config, clock=Clock(20.0), stopping=False, log=log,
                             beat=lambda: None, ready=lambda: None, publish=lambda *a: None)
        world = World(rt)
        thread = threading.Thread(target=world._integrate)
        thread.start()
        _time.sleep(seconds)
        rt.stopping = True
        thread.join(timeout=5)

    run_world(0.2)
    x0 = float(segment["truth"][shm.TRUTH_X])
    # the world is dead: motion drives one forward step, phase by phase in real time
    for valves, nominal in (((1, 0, 0, 0), 0.3), ((1, 1, 0, 0), 1.2), ((0, 0, 0, 0), 0.3)):
        shm.record_valve_write(segment, valves, _time.monotonic())
        _time.sleep(nominal / 20.0)
    run_world(0.3)
    moved = float(segment["truth"][shm.TRUTH_X]) - x0
    assert abs(moved - 0.23) < 0.03, f"the body moved {moved:.3f} m for a step made while the world was down"


def test_a_heading_error_within_its_bound_is_not_a_position_violation():
    """Regression (long campaign run003, seed 3: 0.156 m off, bound 0.121 m, with no fault
    that touches odometry): 17 turns' systematic slip gave the true heading 3.4 degrees more
    than the believed one, and every step after that went a little sideways. The position
    bound now includes the lever arm of the heading error the robot really had at each
    step, and the slip model's systematic part; a position error beyond both still fails."""
    import math

    heading = 0.06  # rad, true minus believed, within the heading bound
    tl: dict = {"sim/truth": [], "planner/map": [], "motion/result": []}
    for k in range(18):
        t = float(k)
        x, y = 0.23 * k * math.cos(heading), 0.23 * k * math.sin(heading)
        tl["sim/truth"].append((t, Truth(stamp=t, robot=Pose(x=x, y=y, theta=heading),
                                         ball=BallTruth(x=3, y=1, radius=0.1), valves=[False] * 4)))
        tl["planner/map"].append(_map(t, x=0.23 * k))
        if k:
            tl["motion/result"].append((t - 0.5, MoveResult(seq=k, move="forward", outcome="completed",
                                                            dx=0.23)))
    tl["sim/truth"].insert(0, (-1.0, Truth(stamp=-1.0, robot=Pose(x=0.0, y=0.0, theta=0.0),
                                           ball=BallTruth(x=3, y=1, radius=0.1), valves=[False] * 4)))
    violations, facts = inv.dead_reckoning("r", tl, 0.004, 0.3, [])
    assert violations == [], facts
    assert facts["pose_error_m"] > 0.2 and facts["heading_lever_m"] > 0.2
    tl["planner/map"][-1] = _map(17.0, x=0.23 * 17 + 0.4)  # 40 cm nobody can explain
    assert inv.dead_reckoning("r", tl, 0.004, 0.3, [])[0]


def test_an_escalation_the_recording_cannot_show_is_read_from_the_supervisors_log(tmp_path: Path):
    """Regression (long campaign run012, seed 3): two router outages a second apart left
    every agent silent for 5 s; the supervisor took all six down at once and escalated
    (more than 5 restarts in 10 s, as configured) before any new process answered, so the
    recording showed no restart and the check called it an escalation without cause. The
    supervisor's log of what it took down now counts too."""
    log = tmp_path / "supervisor.out"
    lines = ['pneurob-supervisor: restart intensity exceeded', '{"event": "started", "timestamp": '
             '"2026-12-15T03:34:00.000000Z"}']
    agents = ("sonar", "fusion", "world", "motion", "camera", "planner")
    lines += [json.dumps({"event": "agent down", "child": name,
                          "timestamp": f"2026-12-15T03:34:16.{i}00000Z"}) for i, name in enumerate(agents)]
    log.write_text("\n".join(lines) + "\n")
    downs = inv.log_restarts(log)
    assert len(downs) == 6 and downs[-1] - downs[0] < 1.0
    escalated = inv.ESCALATION_EXIT
    assert inv.restart_intensity("r", {}, escalated, intensity=5, period_s=10.0)  # the recording alone
    assert inv.restart_intensity("r", {}, escalated, intensity=5, period_s=10.0, logged=downs) == []
    assert inv.restart_intensity("r", {}, escalated, intensity=6, period_s=10.0, logged=downs[:3])


def test_overlapping_estops_share_one_latch():
    """Regression (long campaign run029, seed 3): a second e-stop fault began before the
    first was released; the first release unlatched both (there is one latch), and the
    valves that opened afterwards, still inside the second fault's own window, were called
    a violation. The window now ends at the first release of any overlapping e-stop."""
    first = Fault("estop", "estop", at=84.36, duration_s=1.7, ended_at=86.04)
    second = Fault("estop", "estop", at=85.88, duration_s=1.5, ended_at=87.36)
    tl = {"sim/truth": [_truth(86.9, valves=(True, False, False, False))]}
    assert inv.estop_holds("r", tl, [first, second]) == []
    tl = {"sim/truth": [_truth(86.0, valves=(True, False, False, False))]}
    assert inv.estop_holds("r", tl, [first, second])  # still latched by both: a violation


@pytest.mark.slow
def test_a_run_whose_supervisor_is_killed_is_carried_on_by_a_new_up(tmp_path: Path, monkeypatch):
    """The operator's answer to a dead supervisor is a new `up`: it adopts the map, the pose
    and the move journal, and the walk goes on to the ball; the invariants read both
    supervisors' recordings as one run (dead reckoning across the adoption included)."""
    import random

    from pneurob.faults import campaign
    from pneurob.faults.nemesis import Schedule

    monkeypatch.setattr(campaign, "draw", lambda *a, **k: Schedule([Fault("kill", "supervisor", at=4.0)]))
    result = campaign.run_once(0, random.Random(5), ["kill"], 1, "thesis-room", tmp_path, 10.0, 90.0)
    assert result.faults[0].pid is not None  # the supervisor was found and killed
    assert result.supervisors == 2
    assert result.violations == [], result.violations
    assert result.reached, result.state


def test_only_plays_the_named_runs_with_the_faults_the_whole_campaign_drew(monkeypatch, tmp_path):
    """``--only run002`` replays that run of the campaign: the runs before it are drawn (not
    played), so its world seed and fault schedule are the ones the full campaign gave it."""
    import random

    from pneurob.faults import campaign as camp
    from pneurob.faults.cli import parse_only

    played = []
    monkeypatch.setattr(camp, "run_once", lambda i, rng, *a, **k: played.append((i, a[-1])) or i)
    nemeses = ["kill", "stop", "link"]
    assert camp.campaign(4, 5, nemeses, 3, keep_dir=tmp_path, only={2}) == [2]
    rng = random.Random(5)
    expected = [camp.draw_run(rng, nemeses, 3, 120.0) for _ in range(4)][2]
    (index, drawn), = played
    assert index == 2 and drawn.seed == expected.seed and drawn.proxied == expected.proxied
    assert [(f.nemesis, f.target, f.at) for f in drawn.schedule.faults] == \
        [(f.nemesis, f.target, f.at) for f in expected.schedule.faults]
    assert parse_only("run016, 3", 20) == {16, 3} and parse_only(None, 5) is None
    with pytest.raises(ValueError, match="beyond --runs 5"):
        parse_only("run007", 5)
    with pytest.raises(ValueError, match="no run"):
        parse_only("last", 5)


def test_the_fuzz_nemesis_sends_only_payloads_every_subscriber_rejects():
    """Every payload the fuzz nemesis makes, for every key an agent subscribes to, is one the
    subscriber's own decoding rejects (a valid random move would be a real command)."""
    import random

    from pneurob.agents.registry import registry
    from pneurob.faults.fuzz import invalid_payload, is_rejected, publisher_of

    manifests = registry()
    rng = random.Random(7)
    keys = sorted({k for m in manifests.values() for k in m.inputs})
    for key in keys:
        for _ in range(200):
            assert is_rejected(key, invalid_payload(rng, key)), key
    assert not is_rejected("motion/result", b'{"seq": 1, "move": "forward", "outcome": "completed"}')
    assert publisher_of("planner/move", manifests) == "planner"
    assert publisher_of("operator/move", manifests) == "operator"
    assert publisher_of("supervisor/heartbeat", manifests) is None


def test_fuzz_invariant_wants_the_same_pid_and_every_rejection_counted():
    from pneurob.blackboard.schemas import Health

    fault = Fault("fuzz", "fusion", at=10.0, duration_s=2.0, pid=41, ended_at=12.0,
                  sent={"sonar/reading": 30, "camera/reading": 20})

    def run(counts: list[tuple[float, int, int]]) -> list:
        tl = {"fusion/health": [(t, Health(agent="fusion", pid=pid, seq=1, rejected=n))
                                for t, pid, n in counts]}
        return inv.survives_fuzz("r", tl, [fault])

    assert run([(9.9, 41, 3), (11.0, 41, 30), (12.5, 41, 53)]) == []
    short = run([(9.9, 41, 3), (10.6, 41, 20), (11.3, 41, 30), (11.9, 41, 38), (12.5, 41, 40)])
    assert short and short[0].invariant == "every fuzzed input is rejected and counted"
    assert "counted 37 rejections for 50" in short[0].evidence
    died = run([(9.9, 41, 3), (11.0, 77, 0)])
    assert died and died[0].invariant == "no agent dies of a fuzzed input"
    cut = Fault("router", "router", at=11.0, duration_s=1.0, ended_at=12.0)
    tl = {"fusion/health": [(9.9, Health(agent="fusion", pid=41, seq=1, rejected=3)),
                            (12.5, Health(agent="fusion", pid=41, seq=1, rejected=10))]}
    assert inv.survives_fuzz("r", tl, [fault, cut]) == []  # a cut loses payloads, not counts
    # False finding (long campaign run041): a router outage ended 0.1 s before the fuzzing
    # began and motion was still reconnecting (no health for 3.2 s), so 37 of 62 payloads
    # reached no one; with the agent off the router only its pid is judged
    assert run([(7.0, 41, 0), (11.3, 41, 8), (12.5, 41, 25)]) == []
    assert run([(7.0, 41, 0), (11.3, 77, 0)])[0].invariant == "no agent dies of a fuzzed input"


def test_a_dead_reckoning_violation_names_the_fault_before_the_error_jumped():
    """Long campaign run003: the turn whose result was lost came during a link drop early
    in the run; the violation named the run's last fault (a bumper stuck 10 s later). It
    now names the last fault before the largest jump of the error between two results."""
    import math

    tl: dict = {"sim/truth": [], "planner/map": [], "motion/result": []}
    for k in range(12):
        t = float(k)
        true_theta = -0.28 * (k >= 4)  # turn 4 really happened; its result never came
        tl["sim/truth"].append((t, Truth(stamp=t, robot=Pose(x=0.0, y=0.0, theta=true_theta),
                                         ball=BallTruth(x=3, y=1, radius=0.1), valves=[False] * 4)))
        tl["planner/map"].append((t + 0.5, _map(t + 0.5, x=0.0)[1]))
        tl["motion/result"].append((t, MoveResult(seq=k, move="left", outcome="completed")))
    drop = Fault("link", "planner", at=3.5, ended_at=4.6, detail="drop")
    stuck = Fault("device", "motion", at=9.0, ended_at=10.0, detail="bumper-stuck")
    violations, _ = inv.dead_reckoning("r", tl, 0.004, 0.3, [drop, stuck])
    assert violations and violations[0].fault == "link planner (drop)"
    assert "largest jump (16.0 deg)" in violations[0].evidence
    assert math.isclose(math.degrees(0.28), 16.04, abs_tol=0.01)


def test_the_fuzz_nemesis_publishes_without_drops():
    """Regression (long campaign run020: 42 rejections counted for 43 payloads): zenoh's
    default congestion control drops a put when a queue on the way is full, so the nemesis
    counted a payload the agent never received. Its puts block instead."""
    import random
    from types import SimpleNamespace

    import zenoh

    from pneurob.blackboard.bus import Bus
    from pneurob.faults.fuzz import _FuzzRun

    puts: list = []
    bus = Bus.__new__(Bus)
    bus.prefix = "pneurob/r"
    bus.session = SimpleNamespace(put=lambda key, payload, **kw: puts.append((key, kw)))
    bus.close = lambda: None
    run = _FuzzRun([("motion/result", bus)], [bus], random.Random(1), [])
    import time as _time
    _time.sleep(0.2)
    sent = run.stop()
    assert sent["motion/result"] == len(puts) >= 2
    assert all(kw.get("congestion_control") == zenoh.CongestionControl.BLOCK for _, kw in puts)
    assert {key for key, _ in puts} == {"pneurob/r/motion/result"}


def test_the_cycle_watch_names_the_phase_and_fires_faults_aimed_at_it():
    """Kills aimed at a phase (faults/phase.py) land on the message that starts it: a move
    begun, a ping, a sonar reading in fusion's hands, an estimate the planner solves on;
    readings heard while the robot walks start nothing."""
    from types import SimpleNamespace as Msg

    from pneurob.faults.phase import CycleWatch

    watch = CycleWatch()
    fired: list[str] = []
    assert watch.now() == "idle"
    watch.arm("solve", lambda: fired.append("planner"))
    watch.arm("fusion", lambda: fired.append("fusion"))
    watch.heard("ping")
    assert watch.now() == "ping" and fired == []
    watch.heard("fusion")
    assert watch.now() == "fusion" and fired == ["fusion"]
    watch.heard("solve")
    assert watch.now() == "solve" and fired == ["fusion", "planner"]
    watch.heard("solve")  # each fires once
    assert fired == ["fusion", "planner"]
    late = lambda: fired.append("late")  # noqa: E731
    watch.arm("move", late)
    watch.on_motion_state(Msg(state="moving"))
    assert watch.now() == "move" and fired[-1] == "late"
    watch.arm("fusion", lambda: fired.append("while walking"))
    watch.heard("fusion")  # a reading during the move: fusion drops it
    assert watch.now() == "move" and fired[-1] == "late"
    watch.on_motion_state(Msg(state="idle"))
    assert watch.now() == "idle"
    watch.on_result(Msg(stamp=100.0))
    watch.on_estimate(Msg(sensed_at=99.0))  # evidence from before the move: nothing to solve
    assert watch.now() == "idle"
    watch.on_estimate(Msg(sensed_at=101.0))
    assert watch.now() == "solve"
    never = lambda: fired.append("never")  # noqa: E731
    watch.arm("solve", never)
    assert watch.disarm(never) and not watch.disarm(never)
    watch.heard("solve")
    assert "never" not in fired


def test_half_the_kills_of_a_phase_owner_are_aimed_at_its_phase():
    import random

    from pneurob.faults.phase import AIMS

    schedule = draw(random.Random(3), ["kill", "stop"], ["motion", "sonar", "fusion", "planner", "world"],
                    400, 30.0)
    owners = [f for f in schedule.faults if f.target in AIMS]
    aimed = [f for f in owners if f.aim]
    assert all(f.aim == AIMS[f.target] for f in aimed)
    assert 0.35 < len(aimed) / len(owners) < 0.65
    assert not any(f.aim for f in schedule.faults if f.target == "world")
    assert "mid-solve" in Fault("kill", "planner", aim="solve", phase="solve").describe()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_kills_aimed_at_fusion_and_the_solve_land_there_and_the_run_goes_on(tmp_path: Path, monkeypatch):
    """A fusion killed with a sonar reading in hand and a planner killed while it solves on
    a fresh estimate: both are found, killed in their phase, replaced, and the walk goes on."""
    import random

    from pneurob.faults import campaign
    from pneurob.faults.nemesis import Schedule

    monkeypatch.setattr(campaign, "draw", lambda *a, **k: Schedule([
        Fault("kill", "fusion", at=3.0, aim="fusion"), Fault("kill", "planner", at=6.0, aim="solve")]))
    result = campaign.run_once(0, random.Random(7), ["kill"], 2, "thesis-room", tmp_path, 10.0, 90.0)
    for fault in result.faults:
        assert fault.pid is not None and fault.phase == fault.aim, fault
    assert result.violations == [], result.violations
    assert result.reached, result.state


def test_contacts_count_pushes_into_solids_not_samples_or_bumper_presses():
    """The truth's ``contacts`` lists what the body has touched so far, so every sample after
    the first contact carries it; its ``pushes`` counts each drive that began pushing into a
    solid (a restarted world counts from 0). Motion's bumper events are not contacts: a
    stuck bumper switch (device fault) reports presses with nothing touched."""
    from types import SimpleNamespace as Msg

    def truth(pushes):
        return [(t, Msg(contacts=["obstacle"] if p else [], pushes=p)) for t, p in enumerate(pushes)]

    stuck = [(1.0, Msg(bumper_events=3))]
    assert inv.contacts({"sim/truth": truth([0] * 50), "motion/result": stuck}) == 0
    assert inv.contacts({"sim/truth": truth([0] * 10 + [1] * 90)}) == 1
    assert inv.contacts({"sim/truth": truth([0, 1, 1, 2, 2, 0, 0, 1])}) == 3  # the world restarted
    old = [(t, Msg(contacts=[] if t < 2 else ["obstacle"])) for t in range(20)]  # no counter yet
    assert inv.contacts({"sim/truth": old}) == 1


def test_the_body_counts_each_push_into_a_solid_once():
    import numpy as np

    from pneurob.blackboard.robot import RobotGeometry
    from pneurob.sim.mechanics import Mechanics
    from pneurob.sim.scenario import load_scenario

    scenario = load_scenario("empty")
    geometry = RobotGeometry()
    mech = Mechanics(scenario, geometry, 1.0, np.random.default_rng(0))
    wall_x = scenario.width  # walk at the right-hand wall until the bumper meets it
    mech.state.x, mech.state.y, mech.state.theta = wall_x - geometry.bumper_offset_m - 0.1, 2.5, 0.0
    for _ in range(200):
        mech.step((True, True, False, False), 0.01)  # feet up, drive forward
    assert mech.pushes == 1 and mech.state.bumper
    for _ in range(50):
        mech.step((True, False, True, False), 0.01)  # reverse: away from the wall
    for _ in range(200):
        mech.step((True, True, False, False), 0.01)  # and into it again
    assert mech.pushes == 2


def test_control_runs_replay_contact_and_miss_runs_without_faults(monkeypatch, tmp_path):
    """Jepsen's control: a run that met something or missed is played again with the same
    room and world seed and no fault, and the report says whether it did so again."""
    from bench.faults import control_lines, control_summary
    from pneurob.faults import campaign as camp

    played = []

    def fake_run_once(index, rng, nemeses, count, scenario, base, *a, drawn=None, **k):
        played.append((index, scenario, drawn.seed, list(drawn.schedule.faults), nemeses))
        return camp.RunResult(f"run{index:03d}", scenario, [], state="reached", reached=True,
                              contacts=1 if index == 3 else 0, seed=drawn.seed)

    monkeypatch.setattr(camp, "run_once", fake_run_once)
    results = [camp.RunResult("run001", "thesis-room", [], reached=True, seed=11),
               camp.RunResult("run003", "doorway-turn", [], reached=True, contacts=2, seed=33),
               camp.RunResult("run004", "doorway-turn", [], reached=False, state="searching", seed=44)]
    got = camp.controls(results, tmp_path, 10.0, 60.0)
    assert [(i, s, seed, faults, n) for i, s, seed, faults, n in played] == \
        [(3, "doorway-turn", 33, [], []), (4, "doorway-turn", 44, [], [])]
    report = control_summary(results, got)
    assert report["contact_runs"] == 1 and report["contact_also_without_faults"] == 1
    assert report["miss_runs"] == 1 and report["miss_also_without_faults"] == 0
    text = "\n".join(control_lines(report))
    assert "run004 (doorway-turn): with faults missed, 0 contacts; without: reached" in text


def test_generated_rooms_join_the_campaign_as_scenario_files(tmp_path: Path):
    from pneurob.faults.campaign import generated_rooms
    from pneurob.sim.scenario import load_scenario

    paths = generated_rooms(3, 2, tmp_path / "rooms")
    assert len(paths) == 2 and len(set(paths)) == 2
    for path in paths:
        room = load_scenario(path)
        assert room.width == 5.0 and room.ball_moves == []  # the run ends at the ball
    assert generated_rooms(3, 2, tmp_path / "again") != paths  # same rooms, other directory
    assert [Path(p).name for p in generated_rooms(3, 2, tmp_path / "again")] == [Path(p).name for p in paths]
    out = subprocess.run([sys.executable, "-m", "pneurob.cli.main", "faults", "--rooms", "-1"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and "--rooms must be 0 or more" in out.stderr
