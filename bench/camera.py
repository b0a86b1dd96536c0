"""Camera benchmarks: tracker speed, distance error vs light (thesis Fig. 13), lock time,
centring while the robot turns. ``python -m bench.camera`` writes docs/camera.md + PNGs."""

from __future__ import annotations

import math
import platform
import sys
import time
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pneurob.agents.camera.calibrate import calibrate_sim, range_scenario  # noqa: E402
from pneurob.agents.camera.config import CameraConfig  # noqa: E402
from pneurob.agents.camera.loop import CameraRig  # noqa: E402
from pneurob.agents.camera.tracking import HueTracker  # noqa: E402
from pneurob.sim.camera_render import CameraRenderer, ball_view  # noqa: E402
from pneurob.sim.scenario import load_scenario  # noqa: E402

DOCS = Path(__file__).resolve().parent.parent / "docs"
H_CAM, R_BALL = 0.45, 0.12


def tilt_for(d: float) -> float:
    return max(-math.radians(25), math.atan2(R_BALL - H_CAM, d))


def bench_fps(n_window: int = 2000, n_full: int = 400) -> dict:
    cv2.setNumThreads(1)  # one core, as the goal says
    r = CameraRenderer(range_scenario(1.0))
    frame = ball_view(r, 2.0, tilt=tilt_for(2.0))
    out = {}
    for label, use_window, n in (("window", True, n_window), ("full frame", False, n_full)):
        tr = HueTracker(CameraConfig(use_window=use_window), fixed=True)
        for i in range(15):
            tr.step(frame, 0.0, tilt_for(2.0), now=i * 0.04)
        t0 = time.perf_counter()
        for i in range(n):
            res = tr.step(frame, 0.0, tilt_for(2.0), now=(15 + i) * 0.04)
        dt = time.perf_counter() - t0
        assert res.locked
        out[label] = n / dt
    cv2.setNumThreads(-1)
    return out


def bench_distance(cfg: CameraConfig, model, distances, series) -> dict:
    """Mean and spread of the distance error per distance for each (label, light, glare)."""
    results = {}
    for label, light, glare, *rest in series:
        cfg_s = rest[0] if rest else cfg
        r = CameraRenderer(range_scenario(light), light=light, glare=glare, seed=7)
        rows = []
        for d in distances:
            tilt = tilt_for(d)
            frames = [ball_view(r, d, tilt=tilt) for _ in range(4)]  # noise differs per frame
            tr = HueTracker(cfg_s, fixed=True, distance_model=model)
            errs, sigmas = [], []
            for i in range(16):
                res = tr.step(frames[i % 4], 0.0, tilt, now=i * 0.04)
                if i >= 10 and res.reading.valid:
                    errs.append(res.reading.distance - d)
                    sigmas.append(res.reading.sigma_distance)
            rows.append((d, float(np.mean(errs)) if errs else math.nan,
                         float(np.std(errs)) if errs else math.nan,
                         float(np.mean(sigmas)) if sigmas else math.nan, len(errs)))
        results[label] = rows
    return results


def bench_lock(cfg: CameraConfig, bearings_deg) -> list[tuple[float, float | None, int]]:
    s = load_scenario("empty")
    out = []
    for b in bearings_deg:
        pose = (s.start.x + 1.0, s.start.y, -math.radians(b))  # ball at +b° left
        with CameraRig(cfg, scenario=s, pose=lambda p=pose: p) as rig:
            loop = rig.loop()
            t0 = time.monotonic()
            loop.start()
            locked, steps = None, 0
            while time.monotonic() - t0 < 15.0:
                o = loop.step()
                steps += 1
                if o.reading.valid:
                    locked = time.monotonic() - t0
                    break
            loop.close()
        out.append((b, locked, steps))
    return out


def bench_turn(cfg: CameraConfig, rate_dps: float, duration: float = 4.0) -> dict:
    s = load_scenario("empty")
    pose = [s.start.x + 1.0, s.start.y, 0.0]
    W = cfg.image_width
    with CameraRig(cfg, scenario=s, pose=lambda: tuple(pose)) as rig:
        loop = rig.loop()
        loop.start()
        for _ in range(200):
            if loop.step().reading.valid:
                break
        for _ in range(20):
            loop.step()
        t0 = last = time.monotonic()
        px, ang, ts, lost = [], [], [], 0
        while time.monotonic() - t0 < duration:
            now = time.monotonic()
            pose[2] += math.radians(rate_dps) * (now - last)
            last = now
            o = loop.step()
            if not o.reading.valid:
                lost += 1
                continue
            truth = math.atan2(s.ball.y - pose[1], s.ball.x - pose[0]) - pose[2]
            ang.append(math.degrees(o.reading.angle - truth))
            px.append(o.result.detection.u - W / 2)
            ts.append(now - t0)
        loop.close()
    return {"rate": rate_dps, "t": ts, "px": px, "ang": ang, "lost": lost,
            "rms_px": float(np.sqrt(np.mean(np.square(px)))) if px else math.nan,
            "max_px": float(np.max(np.abs(px))) if px else math.nan,
            "rms_ang": float(np.sqrt(np.mean(np.square(ang)))) if ang else math.nan,
            "frames": len(px)}


def main() -> int:
    DOCS.mkdir(exist_ok=True)
    t_start = time.monotonic()
    cfg = CameraConfig()
    print("tracker fps ...", flush=True)
    fps = bench_fps()
    print(fps, flush=True)
    print("calibration ...", flush=True)
    cal = calibrate_sim(cfg, [0.8 + 0.2 * i for i in range(17)], light=1.0)
    print(f"a={cal.model.a:.4f} b={cal.model.b:+.4f} rms {cal.rms_after * 100:.1f} cm", flush=True)
    distances = [0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5]
    series = [("good light (1.0)", 1.0, 0.0), ("dim (0.5)", 0.5, 0.0),
              ("dark (0.25)", 0.25, 0.0), ("glare (1.2, blinds open)", 1.2, 0.8),
              ("good light, chord of cut ball (thesis)", 1.0, 0.0,
               CameraConfig(partial_circle_fit=False))]
    print("distance error vs light ...", flush=True)
    dist = bench_distance(cfg, cal.model, distances, series)
    small = CameraConfig(image_width=320, image_height=240)
    print("time to lock ...", flush=True)
    lock = bench_lock(small, [0, 35, -35, 70, -70, 100])
    print(lock, flush=True)
    print("centring while turning ...", flush=True)
    turns = [bench_turn(small, 8.0), bench_turn(small, 16.0)]
    elapsed = time.monotonic() - t_start

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, rows in dist.items():
        d = [r[0] for r in rows]
        ax.errorbar(d, [r[1] * 100 for r in rows], yerr=[r[2] * 100 for r in rows], marker="o",
                    capsize=3, label=label)
    ax.axhspan(-10, 10, color="grey", alpha=0.12, label="±10 cm")
    ax.set_xlabel("true distance [m]")
    ax.set_ylabel("distance error [cm]")
    ax.set_title("Camera distance error vs distance (cf. thesis Fig. 13), simulation")
    ax.set_ylim(-120, 60)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(DOCS / "camera_distance_error.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for tr in turns:
        ax.plot(tr["t"], tr["ang"], label=f"robot turning {tr['rate']:.0f}°/s")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("bearing error [deg]")
    ax.set_title("Bearing error while the robot turns (320×240 sim)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(DOCS / "camera_turn.png", dpi=110)
    plt.close(fig)

    lines = [
        "# Camera agent benchmarks",
        "",
        "Produced by `python -m bench.camera` "
        f"({platform.python_version()}, OpenCV {cv2.__version__}, {platform.machine()}, "
        f"run took {elapsed:.0f} s).",
        "",
        "## Tracker speed (640×480, one OpenCV thread)",
        "",
        "| mode | frames/s |",
        "|---|---|",
        *[f"| {k} | {v:.0f} |" for k, v in fps.items()],
        "",
        f"Ratio window / full frame: {fps['window'] / fps['full frame']:.1f}× (same run). "
        "Goal: ≥ 300 fps with the window.",
        "",
        "## Distance error vs distance (simulation, cf. thesis Fig. 13)",
        "",
        f"Distance model fitted by `calibrate_sim` in good light on 0.8–4.0 m: "
        f"a = {cal.model.a:.4f}, b = {cal.model.b:+.4f} m, residual RMS "
        f"{cal.rms_after * 100:.1f} cm (pinhole model: {cal.rms_before * 100:.1f} cm). Each point: "
        "mean ± std of the valid readings among frames 10–15 of a fresh tracker (the first "
        "frames are the learning phase); mean σ_distance [cm] alongside. The last series "
        "measures a ball cut by the robot body by its visible chord, as the thesis did, "
        "instead of fitting a circle to its outline.",
        "",
        "![distance error](camera_distance_error.png)",
        "",
        "| distance [m] | " + " | ".join(dist) + " |",
        "|---|" + "---|" * len(dist),
    ]
    for i, d in enumerate(distances):
        cells = []
        for rows in dist.values():
            _, m, sd, sig, n = rows[i]
            cells.append("no valid reading" if n == 0
                         else f"{m * 100:+.1f} ± {sd * 100:.1f} cm (σ {sig * 100:.0f})")
        lines.append(f"| {d:.2f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Time to lock after the search starts (320×240, embedded emulator, real time)",
        "",
        "Scan order " + ", ".join(f"{p:g}°" for p in cfg.search_pan_deg)
        + f" at pan speed code {cfg.search_speed:#04x}; ball 3 m away in the empty room.",
        "",
        "| ball bearing | time to lock [s] | loop steps |",
        "|---|---|---|",
        *[f"| {b:+.0f}° | {'not locked' if t is None else f'{t:.2f}'} | {n} |" for b, t, n in lock],
        "",
        "## Centring while the robot turns (320×240, ball 3 m)",
        "",
        "| robot turn rate | frames | RMS centring error [px] | max [px] | RMS bearing error [deg] "
        "| frames without reading |",
        "|---|---|---|---|---|---|",
        *[f"| {t['rate']:.0f}°/s | {t['frames']} | {t['rms_px']:.1f} | {t['max_px']:.1f} | "
          f"{t['rms_ang']:.2f} | {t['lost']} |" for t in turns],
        "",
        "![turn](camera_turn.png)",
        "",
    ]
    (DOCS / "camera.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
