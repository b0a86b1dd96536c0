"""``pneurob view``: the running robot in Foxglove, live (thesis ch. 8: the operator's display).

A Foxglove WebSocket server (the ``foxglove-sdk`` package) on 127.0.0.1 bridges the bus:
the viewer channels of ``pneurob.viz`` (video, map, scene, transforms, tables) and the
project keys they come from, each JSON with its schema. The view is read-only by
construction: it opens no publisher on the bus, only the subscriptions in
``VIEW_SUBSCRIPTIONS`` (the registry's "view" peer) and the query in ``VIEW_QUERIES``, and
its WebSocket server offers clients no capability (no client publish, parameters or
services).
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec

from pneurob.agents.registry import peers
from pneurob.blackboard.agent import common_arguments
from pneurob.blackboard.schemas import SCHEMAS
from pneurob.cli.client import OBSERVER, connect, fail
from pneurob.system.config import Config, config_from_args
from pneurob.viz.messages import schema_bytes
from pneurob.viz.record import translator_for
from pneurob.viz.translate import VIZ_TOPICS

VIEW_HOST = "127.0.0.1"  # loopback only, whatever the configuration says
DEFAULT_LISTEN = 8765  # Foxglove's usual WebSocket port
# Everything the view reads from the bus, declared once as the "view" peer in the registry
# (the access rules of its read-only identity derive from it), plus the one query it makes.
VIEW_SUBSCRIPTIONS: tuple[str, ...] = peers()["view"].inputs
VIEW_QUERIES: tuple[str, ...] = ("supervisor/status",)
STATUS_PERIOD_S = 1.0


class View:
    """The bridge: bus samples in, translated and passed-through Foxglove channels out."""

    def __init__(self, config: Config, listen: int) -> None:
        import foxglove  # here, not at the top: every pneurob command builds this module's parser

        self.foxglove = foxglove
        self.config = config
        self.context = foxglove.Context()
        self.translator = translator_for(config)
        self.lock = threading.Lock()
        self.channels: dict = {}  # topic -> foxglove.Channel
        for topic, name in VIZ_TOPICS.items():
            self._channel(topic, name, schema_bytes(name))
        for key in VIEW_SUBSCRIPTIONS:
            schema = SCHEMAS[key]
            self._channel(key, schema.__name__, msgspec.json.encode(msgspec.json.schema(schema)))
        self.server = foxglove.start_server(
            name=f"pneurob {config.bus.robot_id}", host=VIEW_HOST, port=listen,
            capabilities=[], context=self.context)
        self.bus = None
        self.messages = 0

    def _channel(self, topic: str, schema_name: str, schema_data: bytes) -> None:
        fg = self.foxglove
        schema = fg.Schema(name=schema_name, encoding="jsonschema", data=schema_data)
        self.channels[topic] = fg.Channel(topic, schema=schema, message_encoding="json",
                                          context=self.context)

    @property
    def port(self) -> int:
        return self.server.port

    def on_raw(self, key: str, payload: bytes) -> None:
        now = time.time_ns()
        with self.lock:
            rejected = self.translator.rejected
            derived = self.translator.feed(key, payload, now)
            if self.translator.rejected != rejected:
                return  # a bad payload is counted and not passed on to the viewers
            channel = self.channels.get(key)
            if channel is not None:
                channel.log(payload, log_time=now)
            for v in derived:
                self.channels[v.topic].log(v.data, log_time=now)
            self.messages += 1

    def on_status(self, payload: bytes) -> None:
        now = time.time_ns()
        with self.lock:
            for v in self.translator.feed_status(payload, now):
                self.channels[v.topic].log(v.data, log_time=now)

    def run(self, stop: threading.Event, follow_supervisor: bool = False) -> None:
        """Bridge until ``stop`` (or, with ``follow_supervisor``, the supervisor leaves)."""
        self.bus = bus = connect(self.config, identity=OBSERVER)
        try:
            for key in VIEW_SUBSCRIPTIONS:
                bus.subscribe_raw(key, self.on_raw)
            if follow_supervisor:
                bus.watch_alive(lambda agent, alive: stop.set()
                                if agent == "supervisor" and not alive else None)
            while not stop.is_set():
                for query in VIEW_QUERIES:
                    payload = bus.query(query, timeout=0.5)
                    if payload is not None:
                        self.on_status(payload)
                stop.wait(STATUS_PERIOD_S)
        finally:
            bus.close()

    def close(self) -> None:
        self.server.stop()


def cmd_view(args: argparse.Namespace) -> int:
    if not 0 <= args.listen <= 65535:
        return fail(f"pneurob view: --listen {args.listen} is not a TCP port", 2)
    config = config_from_args(args)
    connect(config, identity=OBSERVER).close()  # one clear line when no robot runs, before the server starts
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        view = View(config, args.listen)
    except RuntimeError as exc:  # e.g. the port is taken
        return fail(f"pneurob view: cannot listen on {VIEW_HOST}:{args.listen}: {exc}")
    try:
        print(f"pneurob view: robot {config.bus.robot_id} on ws://{VIEW_HOST}:{view.port} "
              f"(Foxglove: Open connection, Foxglove WebSocket; layout docs/foxglove-layout.json)",
              flush=True)
        view.run(stop, follow_supervisor=args.follow_supervisor)
    finally:
        view.close()
    print(f"pneurob view: stopped after {view.messages} bus messages", flush=True)
    return 0


def start_view(args: argparse.Namespace, config: Config, listen: int) -> subprocess.Popen:
    """``up --view``: the view as a process of its own that leaves with the supervisor."""
    argv = [sys.executable, "-m", "pneurob.cli.main", "view", "--listen", str(listen),
            "--follow-supervisor", "--robot-id", config.bus.robot_id,
            "--port", str(config.bus.port)]
    if getattr(args, "config", None):
        argv += ["--config", args.config]
    log_dir = Path(config.log.dir or "run/logs")
    log_dir.mkdir(parents=True, exist_ok=True)
    with open(log_dir / "view.out", "ab") as out:
        return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)


def stop_view(process: subprocess.Popen | None) -> None:
    if process is None or process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5)


def register(sub: argparse._SubParsersAction) -> None:
    view = sub.add_parser("view", help="watch the running robot live in Foxglove (read-only)")
    view.add_argument("--listen", type=int, default=DEFAULT_LISTEN,
                      help=f"WebSocket port on {VIEW_HOST} (default {DEFAULT_LISTEN})")
    view.add_argument("--follow-supervisor", action="store_true",
                      help="exit when the supervisor goes down (what `up --view` uses)")
    view.set_defaults(handler=cmd_view)
    common_arguments(view)
