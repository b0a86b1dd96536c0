"""Opening zenoh sessions: the one place a session's network configuration is decided.

Deliberately light (zenoh and the standard library only), so that the fast e-stop
command (``supervisor/fast_estop.py``) can open a session without the interpreter start-up
cost of the rest of the stack. ``blackboard/bus.py`` builds its sessions here too.

Every session: multicast scouting and gossip off, zenoh's own shared-memory transport off
(it leaves files in /dev/shm when a process is SIGKILLed; our payloads are small), explicit
endpoints on the configured host only (loopback by default).
"""

from __future__ import annotations

import json

import zenoh

# The [bus] defaults (blackboard/config.py BusConfig uses these same values).
DEFAULT_ROBOT_ID = "robot1"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 7447


def key_prefix(robot_id: str) -> str:
    return f"pneurob/{robot_id}"


def session_config(host: str, port: int, mode: str, connect_timeout_s: float = 5.0) -> zenoh.Config:
    """A zenoh configuration: no multicast scouting, explicit endpoints on ``host``."""
    endpoint = f"tcp/{host}:{port}"
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("transport/shared_memory/enabled", "false")
    if mode == "router":
        cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("connect/endpoints", "[]")
    else:
        cfg.insert_json5("listen/endpoints", "[]")
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("connect/timeout_ms", json.dumps(int(connect_timeout_s * 1000)))
    return cfg


def open_session(host: str, port: int, mode: str, connect_timeout_s: float = 5.0) -> zenoh.Session:
    """Open a session; ConnectionError naming the endpoint when that fails."""
    try:
        return zenoh.open(session_config(host, port, mode, connect_timeout_s))
    except zenoh.ZError as exc:
        raise ConnectionError(f"cannot open a zenoh {mode} on tcp/{host}:{port}: {exc}") from None
