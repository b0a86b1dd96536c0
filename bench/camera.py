"""Camera benchmarks: tracker speed at 640×480 and 320×240, real footage against its labels,
synthetic hard cases, the range gained with zoom, distance error vs light (thesis Fig. 13),
lock time, centring while the robot turns. ``python -m bench.camera`` writes
docs/camera_bench.md and the PNGs; ``--quick`` runs only speed, footage and zoom."""

from __future__ import annotations

import math
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import msgspec  # noqa: E402
import numpy as np  # noqa: E402

from pneurob.agents.camera.calibrate import calibrate_sim, range_scenario  # noqa: E402
from pneurob.agents.camera.config import CameraConfig  # noqa: E402
from pneurob.agents.camera.evaluate import load_labels, score, track_clip  # noqa: E402
from pneurob.agents.camera.loop import CameraRig  # noqa: E402
from pneurob.agents.camera.tracking import HueTracker, annotate  # noqa: E402
from pneurob.agents.camera.zoom import ZoomController, ZoomOptics  # noqa: E402
from pneurob.sim.camera_render import CameraRenderer, Intrinsics, ball_view  # noqa: E402
from pneurob.sim.scenario import Ball, Scenario, StartPose, load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
TRACKBALL = ROOT / "tests" / "data" / "trackball"
H_CAM, R_BALL = 0.45, 0.12


def tilt_for(d: float) -> float:
    return max(-math.radians(25), math.atan2(R_BALL - H_CAM, d))


def bench_fps(sizes=((640, 480), (320, 240)), n_window: int = 1500, n_full: int = 300) -> dict:
    """Frames per second of the tracker (window and full frame) on one OpenCV thread."""
    cv2.setNumThreads(1)  # one core, as the goal says
    out = {}
    for w, h in sizes:
        cfg = CameraConfig(image_width=w, image_height=h)
        r = CameraRenderer(range_scenario(1.0), Intrinsics(w, h, cfg.hfov_deg))
        frame = ball_view(r, 2.0, tilt=tilt_for(2.0))
        for label, use_window, n in (("window", True, n_window), ("full frame", False, n_full)):
            tr = HueTracker(msgspec.structs.replace(cfg, use_window=use_window), fixed=True)
            for i in range(15):
                tr.step(frame, 0.0, tilt_for(2.0), now=i * 0.04)
            # best of three runs (the usual way to time on a shared, noisy machine), in the
            # CPU time of this process: what one core does, whatever else shares it
            best_c = best_w = math.inf
            k = 15
            for _ in range(3):
                t0, c0 = time.perf_counter(), time.process_time()
                for _ in range(n // 3):
                    res = tr.step(frame, 0.0, tilt_for(2.0), now=k * 0.04)
                    k += 1
                best_c = min(best_c, time.process_time() - c0)
                best_w = min(best_w, time.perf_counter() - t0)
                assert res.locked
            out[(f"{w}×{h}", label)] = ((n // 3) / best_c, (n // 3) / best_w)
    cv2.setNumThreads(-1)
    return out


def bench_clip(path: Path, labels_path: Path, png: Path, frame_no: int) -> dict:
    """Score the tracker on a clip against its labels; save one annotated frame."""
    labels = load_labels(labels_path)
    results: list = []
    t0 = time.perf_counter()
    locks = track_clip(path, results=results)
    elapsed = time.perf_counter() - t0
    sc = score(labels, locks)
    cap = cv2.VideoCapture(str(path))
    cap.set(cv2.CAP_PROP_POS_FRAMES, frame_no)
    ok, frame = cap.read()
    cap.release()
    if ok:
        img = annotate_candidates(frame, results[frame_no], labels[frame_no])
        cv2.imwrite(str(png), img)
    return {"score": sc, "fps": len(locks) / elapsed, "frames": len(locks)}


def annotate_candidates(frame, result, label) -> np.ndarray:
    """The tracker's drawing plus every candidate (red: refused, with its reason) and the
    label (white dashed circle)."""
    img = annotate(frame, result)
    for c in result.candidates[1:6]:
        if c.radius < 0.4 * frame.shape[1]:
            cv2.circle(img, (round(c.u), round(c.v)), max(2, round(c.radius)), (0, 0, 255), 1)
        cv2.putText(img, c.reason[:40] or f"score {c.score:.2f}",
                    (max(0, min(frame.shape[1] - 260, round(c.u) - 60)),
                     max(40, min(frame.shape[0] - 5, round(c.v + c.radius) + 14))),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 255), 1)
    if label.visible:
        for k in range(0, 360, 30):
            cv2.ellipse(img, (round(label.u), round(label.v)),
                        (round(label.radius) + 3, round(label.radius) + 3), 0, k, k + 15,
                        (255, 255, 255), 1)
    return img


def synthetic_clip(path: Path, labels_path: Path, frames: int = 150) -> None:
    """SYNTHETIC footage (not real): a dark red-brown plank fence, red edge strips and a hand
    beside a small red ball rolling across; the labels are exact (the ball as drawn)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from camera_helpers import draw_ball, red_strip, skin_blob, wooden_fence

    rng = np.random.default_rng(11)
    scene = np.full((480, 640, 3), (170, 176, 182), np.uint8)
    wooden_fence(scene, 0, 40, 260, 480, plank_px=36, gap_px=4)
    red_strip(scene, 620, 0, 636, 480)
    red_strip(scene, 270, 20, 630, 32)
    skin_blob(scene, 430, 400)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    rows = ["frame,visible,blurred,u,v,radius"]
    for i in range(frames):
        t = i / frames
        u, v, r = 300 + 280 * t, 150 + 120 * math.sin(math.pi * t), 9 + 4 * t
        img = scene.astype(np.float32) + rng.normal(0, 3, scene.shape)
        img = np.clip(img, 0, 255).astype(np.uint8)
        draw_ball(img, u, v, r)
        out.write(img)
        rows.append(f"{i},1,0,{u:.2f},{v:.2f},{r:.2f}")
    out.release()
    labels_path.write_text("\n".join(rows) + "\n")


def far_hall(light: float = 1.0) -> Scenario:
    return Scenario(name="far", width=20.0, height=5.0, start=StartPose(1.0, 2.5, 0.0),
                    ball=Ball(18.5, 2.5, 0.12), light=light, description="long hall (ours)")


def bench_zoom(distances, w: int = 320, h: int = 240) -> list[dict]:
    """Distance error and σ at the wide end and with the zoom the controller picks."""
    cfg = CameraConfig(image_width=w, image_height=h)
    r = CameraRenderer(far_hall(), Intrinsics(w, h, cfg.hfov_deg), seed=3)
    optics = ZoomOptics.from_config(cfg)
    ctrl = ZoomController(cfg, optics)
    rows = []
    for d in distances:
        tilt = math.atan2(R_BALL - H_CAM, d)
        row = {"d": d}
        wide_radius = None
        for label in ("wide", "zoom"):
            zoom = 0
            if label == "zoom":
                zoom = cfg.zoom_limit if wide_radius is None else \
                    (ctrl.target(0, True, wide_radius, 0.0, w, lost=False) or 0)
            frames = [ball_view(r, d, tilt=tilt, hfov_deg=optics.hfov_deg(cfg.hfov_deg, zoom))
                      for _ in range(4)]
            tr = HueTracker(cfg, fixed=True)
            errs, sigs = [], []
            for i in range(16):
                res = tr.step(frames[i % 4], 0.0, tilt, now=i * 0.04, zoom=zoom)
                if i >= 10 and res.reading.valid:
                    errs.append(res.reading.distance - d)
                    sigs.append(res.reading.sigma_distance)
                if label == "wide" and res.detection is not None:
                    wide_radius = res.detection.radius
            row[label] = {"zoom": zoom, "n": len(errs),
                          "err": float(np.mean(errs)) if errs else math.nan,
                          "sd": float(np.std(errs)) if errs else math.nan,
                          "sigma": float(np.mean(sigs)) if sigs else math.nan}
        rows.append(row)
    return rows


def useful_range(rows, label: str, rel: float = 0.1) -> float:
    """Farthest distance up to which every reading's mean error and σ stay within rel·d."""
    best = 0.0
    for row in rows:
        x = row[label]
        if x["n"] and abs(x["err"]) <= rel * row["d"] and x["sigma"] <= rel * row["d"]:
            best = row["d"]
        else:
            break
    return best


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


def full_sections() -> list[str]:
    """The simulation benchmarks: distance vs light (Fig. 13), lock time, turning."""
    cfg = CameraConfig()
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
    return lines


def footage_sections() -> tuple[list[str], dict]:
    """Real clip (when present) and the synthetic hard-case clip, scored against labels."""
    import tempfile

    clips = []
    real = TRACKBALL / "trackball.mp4"
    if real.is_file():
        clips.append(("trackball.mp4 (real)", real, TRACKBALL / "labels.csv",
                      DOCS / "camera_trackball.png", 0))
    tmp = Path(tempfile.mkdtemp(prefix="pneurob-cam-"))
    synth, synth_labels = tmp / "fence.avi", tmp / "fence.csv"
    synthetic_clip(synth, synth_labels)
    clips.append(("fence, strips, hand (SYNTHETIC)", synth, synth_labels,
                  DOCS / "camera_synthetic_fence.png", 0))
    results = {}
    for name, path, labels, png, k in clips:
        print(f"footage {name} ...", flush=True)
        results[name] = bench_clip(path, labels, png, k) | {"png": png.name}
    for f in (synth, synth_labels):
        f.unlink(missing_ok=True)
    tmp.rmdir()
    lines = [
        "## Real footage and synthetic hard cases (fixed camera, cold start, no calibration)",
        "",
        "Each clip runs through a fresh tracker (`evaluate.track_clip`, defaults, no "
        "constants file) and is scored frame by frame against its labels: *locked on the "
        "ball* = a lock within 2 label radii of the labelled centre; a lock farther away is a "
        "*false lock*. Errors are in label radii.",
        "",
        "| clip | frames | ball frames | locked on the ball | median / p95 centre error "
        "[radii] | false-lock frames | longest false-lock run | tracker fps (this run) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        sc = r["score"]
        lines.append(f"| {name} | {sc.frames} | {sc.ball_frames} | {sc.locked_on_ball} "
                     f"({sc.locked_share:.1%}) | {sc.median_error:.3f} / {sc.p95_error:.3f} | "
                     f"{sc.false_locks} | {sc.longest_false_run} | {r['fps']:.0f} |")
    if not real.is_file():
        lines += ["", f"`{real.relative_to(ROOT)}` was not present: the real clip was not "
                  "measured in this run (tests/data/trackball/README.md)."]
    lines += ["", "Goals: ≥ 95 % of ball frames locked, median centre error ≤ 0.15 radius, "
              "no false lock longer than 5 frames.", ""]
    for name, r in results.items():
        lines += [f"![{name}]({r['png']})", ""]
    return lines, results


def zoom_section(distances) -> tuple[list[str], list[dict]]:
    print("zoom range ...", flush=True)
    rows = bench_zoom(distances)
    wide, zoom = useful_range(rows, "wide"), useful_range(rows, "zoom")
    lines = [
        "## Range gained with zoom (320×240, simulation, long hall)",
        "",
        "Wide: the lens at 0000h. Zoom: the position the zoom controller picks from the wide "
        "view's ball radius (the tele end when the wide view sees no ball); the tracker is "
        "told the position and uses f(zoom) for angles and distance. Mean ± std of the error "
        "of the valid readings among frames 10–15, mean σ alongside.",
        "",
        "| distance [m] | wide: error (σ) [cm] | zoom position | zoomed: error (σ) [cm] |",
        "|---|---|---|---|",
    ]

    def cell(x):
        if not x["n"]:
            return "no valid reading"
        return f"{x['err'] * 100:+.1f} ± {x['sd'] * 100:.1f} (σ {x['sigma'] * 100:.0f})"

    for row in rows:
        lines.append(f"| {row['d']:.0f} | {cell(row['wide'])} | {row['zoom']['zoom']:03X}h | "
                     f"{cell(row['zoom'])} |")
    lines += ["", f"Useful range (mean error and σ both within 10 % of the distance at every "
              f"distance up to it): wide {wide:.0f} m, with zoom {zoom:.0f} m.", ""]
    return lines, rows


def main(argv: list[str] | None = None) -> int:
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    DOCS.mkdir(exist_ok=True)
    t_start = time.monotonic()
    print("tracker fps ...", flush=True)
    fps = bench_fps()
    print(fps, flush=True)
    foot_lines, _ = footage_sections()
    zoom_lines, _ = zoom_section([2, 4, 6, 8, 10, 12, 14, 16])
    out_file = DOCS / "camera_bench.md"
    marker = "## Distance error vs distance"
    if quick:  # keep the simulation sections of the last full run
        old = out_file.read_text() if out_file.is_file() else ""
        rest = old[old.index(marker):].split("\n") if marker in old else []
    else:
        rest = full_sections()
    elapsed = time.monotonic() - t_start
    run_note = (f"({platform.python_version()}, OpenCV {cv2.__version__}, {platform.machine()}, "
                f"{os.cpu_count()} cores shared with other work, load average "
                f"{os.getloadavg()[0]:.1f} at the end; run took {elapsed:.0f} s)")
    produced = (f"Speed, footage and zoom by `python -m bench.camera --quick` {run_note}; the "
                "sections from the distance error on by the last full `python -m bench.camera`."
                if quick else f"Produced by `python -m bench.camera` {run_note}.")
    lines = [
        "# Camera agent benchmarks",
        "",
        produced + " The design and what the figures mean: [camera.md](camera.md).",
        "",
        "## Tracker speed (one OpenCV thread, ball 2 m away, rendered frame)",
        "",
        "| frame size | mode | frames per CPU second | frames per wall-clock second |",
        "|---|---|---|---|",
        *[f"| {size} | {mode} | {c:.0f} | {w:.0f} |" for (size, mode), (c, w) in fps.items()],
        "",
        "Goal: ≥ 300 fps at 640×480 with the window. Best of three runs of a third of the "
        "frames each. Frames per CPU second (the process's own CPU time) is the figure for one "
        "core; the wall-clock rate also counts the time the shared machine gave to other work "
        "during the run.",
        "",
        *foot_lines,
        *zoom_lines,
        *rest,
    ]
    out_file.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
