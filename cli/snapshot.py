"""``pneurob snapshot``: the display's panels in one PNG, from a running robot or a recording.

From a recording, every bus message up to ``--at`` seconds (from its first message) goes
through the same translation as the live view, so the picture shows the state at that time
with the fused series up to it. From a running robot, the tool listens until a camera frame
and a planner map came in (or ``--wait`` runs out); its plots then hold only that window.
"""

from __future__ import annotations

import argparse
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import cv2
import msgspec

from pneurob.blackboard.agent import common_arguments
from pneurob.blackboard.recording import RecordingError, read_messages
from pneurob.cli.client import OBSERVER, connect, fail
from pneurob.system.config import config_from_args
from pneurob.viz.picture import draw
from pneurob.viz.record import translator_for
from pneurob.viz.tables import AgentTable
from pneurob.viz.translate import INPUT_KEYS, Translator


def from_recording(translator: Translator, path: str, at: float | None) -> float:
    """Feed a recording up to ``at`` s after its first message; the time reached (s)."""
    messages = list(read_messages(path, viewer=True))
    if not messages:
        raise RecordingError(f"{path}: the recording holds no message")
    start = messages[0].log_time_ns
    end = start + int(at * 1e9) if at is not None else messages[-1].log_time_ns
    fed = 0
    for m in messages:
        if m.log_time_ns > end:
            break
        if m.key == "/viz/agents":  # the agent table is recorded only as a viewer channel
            try:
                translator.state.agents = msgspec.json.decode(m.data, type=AgentTable)
            except (msgspec.ValidationError, msgspec.DecodeError):
                pass
        elif not m.key.startswith("/"):
            translator.feed(m.key, m.data, m.log_time_ns)
            fed += 1
    if not fed:
        raise RecordingError(f"{path}: no bus message in the first {at} s")
    return (min(end, messages[-1].log_time_ns) - start) / 1e9


def from_robot(translator: Translator, args: argparse.Namespace) -> None:
    config = config_from_args(args)
    bus = connect(config, identity=OBSERVER)
    lock = threading.Lock()

    def on_raw(key: str, payload: bytes) -> None:
        with lock:
            translator.feed(key, payload, time.time_ns())

    try:
        for key in INPUT_KEYS:
            bus.subscribe_raw(key, on_raw)
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline:
            status = bus.query("supervisor/status", timeout=0.5)
            if status is not None:
                with lock:
                    translator.feed_status(status, time.time_ns())
            s = translator.state
            if s.frame is not None and s.map is not None and s.estimate is not None:
                break
            time.sleep(0.2)
    finally:
        bus.close()


def cmd_snapshot(args: argparse.Namespace) -> int:
    if args.at is not None and args.source is None:
        return fail("pneurob snapshot: --at needs --from REC.mcap", 2)
    if args.at is not None and args.at < 0:
        return fail("pneurob snapshot: --at must be >= 0 seconds", 2)
    config = config_from_args(args)
    translator = translator_for(config)
    if args.source:
        try:
            reached = from_recording(translator, args.source, args.at)
        except RecordingError as exc:
            return fail(f"pneurob snapshot: {exc}", 2)
        title = f"pneurob  {Path(args.source).name}  t = {reached:.1f} s"
    else:
        from_robot(translator, args)
        title = f"pneurob  robot {config.bus.robot_id}  live"
    s = translator.state
    wall = datetime.fromtimestamp(s.last_time or time.time(), UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    image = draw(s, translator.readings(s.last_time), translator.behaviour(s.last_time),
                 f"{title}   {wall}")
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        return fail(f"pneurob snapshot: folder {out.parent} does not exist", 2)
    if not cv2.imwrite(str(out), image):
        return fail(f"pneurob snapshot: cannot write {out} (give a .png name)", 2)
    print(f"wrote {out} ({image.shape[1]}x{image.shape[0]})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    snap = sub.add_parser("snapshot", help="the display's panels in one PNG (robot or recording)")
    snap.add_argument("--out", required=True, help="output .png")
    snap.add_argument("--from", dest="source", metavar="REC.mcap",
                      help="draw from a recording instead of the running robot")
    snap.add_argument("--at", type=float, default=None, metavar="SECONDS",
                      help="time in the recording, from its first message (default: its end)")
    snap.add_argument("--wait", type=float, default=8.0,
                      help="live: listen at most this long for a frame, a map and an estimate")
    snap.set_defaults(handler=cmd_snapshot)
    common_arguments(snap)
