"""How well ``fusion/estimate`` follows the simulated truth over a recorded run.

Reads an MCAP recording of a simulated robot (``pneurob record``; it must hold
``sim/truth``, ``sonar/reading``, ``fusion/estimate``, ``motion/result``) and prints, for the
estimates made while the robot stood still, the median |error| of the target distance and
angle and of the obstacle distance, split by gate case:

- sonar on target   — the gate attributed the echo to the target (camera or prediction agree)
- sonar on obstacle — camera sees the target, the echo is something else
- camera lost       — no valid camera reading behind the estimate
- sonar no echo     — the newest sonar reading before the estimate had no echo

Truth (the world's ``sim/truth``, which no agent reads): the target is the ball centre,
distance = hypot(ball − robot), bearing = atan2(ball − robot) − θ, from the reference point;
the obstacle error is the distance from the point the estimate names (its distance and
bearing from the robot) to the nearest solid surface of the scenario (walls, room edge,
obstacles, the ball): is there really something where the fusion says? A remembered
obstacle that left the sonar's view is checked at its remembered bearing, not ahead.
The sonar attribution truth is the nearest surface within ±7° of the sonar axis (the
sonar's trusted angle, thesis Fig. 31), raycast from the sonar board. Also counts how
often the gate's sonar attribution (for the estimates that used an echo) agrees with it.

    python -m bench.fusion_live run.mcap [--scenario thesis-room]
"""

from __future__ import annotations

import argparse
import bisect
import math
from collections import defaultdict

import numpy as np

from pneurob.blackboard.bus import decode
from pneurob.blackboard.recording import read_messages
from pneurob.blackboard.robot import RobotGeometry, wrap_angle
from pneurob.sim.scenario import load_scenario, raycast

G = RobotGeometry()
KEYS = ["sim/truth", "sonar/reading", "camera/reading", "fusion/estimate", "motion/result"]


class Truth:
    def __init__(self, scenario: str) -> None:
        sc = self.scenario = load_scenario(scenario)
        self.segments = sc.segments(min_height=G.sonar_height_m)
        self.circles = sc.circle_array(G.sonar_height_m)
        b = sc.ball
        self.ball = np.array([[b.x, b.y, b.radius, 0.24]])

    @staticmethod
    def target(t) -> tuple[float, float]:
        dx, dy = t.ball.x - t.robot.x, t.ball.y - t.robot.y
        return math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - t.robot.theta)

    def nearest(self, t, circles: np.ndarray, segments: np.ndarray) -> float:
        """Nearest hit in the ±7° sonar cone, as a distance from the reference point."""
        x, y, th = t.robot.x, t.robot.y, t.robot.theta
        ox, oy = x + G.sonar_offset_m * math.cos(th), y + G.sonar_offset_m * math.sin(th)
        best = math.inf
        for a in np.radians(np.arange(-7.0, 7.25, 0.25)):
            d, _ = raycast(segments, circles, ox, oy, th + a)
            if math.isfinite(d):
                hx, hy = ox + d * math.cos(th + a), oy + d * math.sin(th + a)
                best = min(best, math.hypot(hx - x, hy - y))
        return best

    def surface_error(self, t, distance: float, angle: float) -> float:
        """Distance from the estimated obstacle point to the nearest solid (or the ball)."""
        a = t.robot.theta + angle
        x, y = t.robot.x + distance * math.cos(a), t.robot.y + distance * math.sin(a)
        sc = self.scenario
        room = min(abs(x), abs(y), abs(sc.width - x), abs(sc.height - y))
        ball = math.hypot(x - t.ball.x, y - t.ball.y) - t.ball.radius
        return abs(min(sc.clearance(x, y), room, ball, key=abs))

    def obstacle(self, t) -> float:
        return self.nearest(t, self.circles, self.segments)

    def ball_in_cone(self, t) -> float:
        return self.nearest(t, self.ball, np.zeros((0, 4)))


def load(path: str) -> dict[str, list[tuple[float, object]]]:
    out: dict[str, list[tuple[float, object]]] = defaultdict(list)
    for rec in read_messages(path, keys=KEYS):
        out[rec.key].append((rec.log_time_ns * 1e-9, decode(rec.key, rec.data)))
    return out


def analyse(path: str, scenario: str) -> dict:
    data = load(path)
    truth = Truth(scenario)
    truths = data["sim/truth"]
    t_times = [t for t, _ in truths]
    sonar = data["sonar/reading"]
    s_times = [t for t, _ in sonar]

    def truth_window(a: float, b: float):
        i, j = bisect.bisect_left(t_times, a), bisect.bisect_right(t_times, b)
        return [m for _, m in truths[i:j]]

    cases: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    counts: dict[str, int] = defaultdict(int)
    attribution = {"agree": 0, "total": 0}
    for at, est in data["fusion/estimate"]:
        start = est.sensed_at if est.sensed_at > 0 else at - 0.1
        window = truth_window(start, at)
        if not window or any(any(w.valves) for w in window):
            continue
        t = window[-1]
        k = bisect.bisect_right(s_times, at) - 1
        last_sonar = sonar[k][1] if k >= 0 else None
        g = est.gate
        names = []
        if g.get("sonar_on_target"):
            names.append("sonar on target")
        if g.get("sonar_on_obstacle") and g.get("camera_sees_target"):
            names.append("sonar on obstacle")
        if not g.get("camera_sees_target"):
            names.append("camera lost")
        if last_sonar is not None and last_sonar.status == "no_echo":
            names.append("sonar no echo")
        d_true, a_true = truth.target(t)
        o_true = truth.obstacle(t)
        b_true = truth.ball_in_cone(t)
        if g.get("sonar_on_target") or g.get("sonar_on_obstacle"):
            attribution["total"] += 1
            ball_seen = b_true < o_true
            attribution["agree"] += int(ball_seen == bool(g.get("sonar_on_target")))
        for name in names + ["all"]:
            counts[name] += 1
            c = cases[name]
            if est.target.valid:
                c["target_distance"].append(abs(est.target.distance - d_true))
                c["target_angle"].append(abs(math.degrees(wrap_angle(est.target.angle - a_true))))
            else:
                c["target_missing"].append(1.0)
            if est.obstacle.valid:
                c["obstacle_distance"].append(
                    truth.surface_error(t, est.obstacle.distance, est.obstacle.angle))
                c["obstacle_sigma"].append(est.obstacle.sigma_distance)
            elif not est.obstacle.valid:
                c["obstacle_missing"].append(1.0)
    return {"cases": cases, "counts": counts, "attribution": attribution,
            "estimates": len(data["fusion/estimate"]), "moves": len(data["motion/result"])}


def _med(v: list[float]) -> str:
    return f"{np.median(v):.3f}" if v else "–"


def table(res: dict) -> str:
    lines = ["| gate case | estimates | target valid | median \\|Δd\\| target (m) | "
             "median \\|Δα\\| target (°) | obstacle valid | median obstacle-to-surface (m) | "
             "median σ obstacle (m) |",
             "|---|---|---|---|---|---|---|---|"]
    for name in ("sonar on target", "sonar on obstacle", "camera lost", "sonar no echo", "all"):
        c, n = res["cases"].get(name, {}), res["counts"].get(name, 0)
        tv = len(c.get("target_distance", []))
        ov = len(c.get("obstacle_distance", []))
        lines.append(f"| {name} | {n} | {tv} | {_med(c.get('target_distance', []))} | "
                     f"{_med(c.get('target_angle', []))} | {ov} | "
                     f"{_med(c.get('obstacle_distance', []))} | "
                     f"{_med(c.get('obstacle_sigma', []))} |")
    a = res["attribution"]
    lines.append("")
    lines.append(f"Sonar attribution (gate `sonar_on_target` vs. truth: ball nearer than any "
                 f"other surface in the ±7° cone): {a['agree']} of {a['total']} agree.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording")
    p.add_argument("--scenario", default="thesis-room")
    args = p.parse_args(argv)
    res = analyse(args.recording, args.scenario)
    print(f"{res['estimates']} estimates, {res['moves']} move results")
    print(table(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
