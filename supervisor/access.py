"""Identities and least privilege on the bus, derived from the agent manifests.

After SROS2 (per-node keys and permissions generated from each node's topics): ``up``
issues a fresh password for every agent and for the two operator identities, and the
supervisor's router (zenoh user/password authentication plus zenoh ``access_control``,
default deny) lets each identity do exactly what its manifest declares:

- an agent may publish its declared outputs (its own ``<name>/health`` among them, and no
  other agent's), subscribe to its declared inputs, and declare its own liveliness token;
- ``operator`` (``pneurob move``, ``release``, ``down``) may move the robot, release the
  e-stop and bring the system down, and read everything;
- ``observer`` (``echo``, ``keys``, ``record``, ``status``, ``estop``) may read everything
  and request an e-stop, nothing else: whoever can watch the robot can stop it, only the
  operator can make it go again.

A client without credentials, or with a wrong password, is refused at the handshake: it
cannot even read. docs/security.md has the threat model.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

OPERATOR = "operator"
OBSERVER = "observer"
ESTOP_REQUEST = "operator/estop"  # an e-stop request: operator and observer
COMMAND = "supervisor/command"  # release and down: the operator only
STATUS = "supervisor/status"  # the supervisor's queryable
ALIVE = "@alive"  # liveliness tokens (a verbatim chunk: ``**`` never matches it)


class Declared(Protocol):
    """What access control reads of an agent manifest (blackboard/manifest.py)."""

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


@dataclass(frozen=True)
class Grant:
    """What one identity may do, in keys relative to the robot prefix."""

    name: str
    puts: tuple[str, ...]
    reads: tuple[str, ...]
    queries: tuple[str, ...] = ()
    alive_token: bool = False  # declare @alive/<name>
    tokens: tuple[str, ...] = ()  # other liveliness tokens it may declare
    watch_alive: bool = True  # see who is alive (presence is no secret among identities)


OPERATOR_PUTS = ("operator/move", ESTOP_REQUEST, COMMAND)  # the registry's operator peer


def grants(agents: Iterable[Declared], operator_puts: Iterable[str] = OPERATOR_PUTS
           ) -> dict[str, Grant]:
    """Every identity's grant: one per agent from its manifest, plus the operator's two
    (``operator_puts``: the outputs the registry declares for the operator's tools)."""
    out = {m.name: Grant(m.name, puts=tuple(m.outputs), reads=tuple(m.inputs),
                         alive_token=True) for m in agents}
    out[OPERATOR] = Grant(OPERATOR, puts=tuple(operator_puts), reads=("**",), queries=(STATUS,))
    # the recorder (`up --record`) runs as the observer and announces itself as "recorder"
    out[OBSERVER] = Grant(OBSERVER, puts=(ESTOP_REQUEST,), reads=("**",), queries=(STATUS,),
                          tokens=("recorder",))
    return out


def access_control(prefix: str, table: dict[str, Grant]) -> dict:
    """The router's zenoh ``access_control`` section: deny by default, one policy each."""
    rules, subjects, policies = [], [], []

    def keys(relative: Iterable[str]) -> list[str]:
        return [f"{prefix}/{key}" for key in relative]

    def rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> str:
        rules.append({"id": rule_id, "messages": messages, "flows": [flow],
                      "permission": "allow", "key_exprs": key_exprs})
        return rule_id

    for name, g in table.items():
        mine = []
        if g.puts:
            mine.append(rule(f"{name}-put", ["put", "delete"], "ingress", keys(g.puts)))
            # a declared publisher sends only while it knows of a subscriber: it must be
            # told of the subscribers to its own outputs (zenoh's write-side filtering)
            mine.append(rule(f"{name}-matching", ["declare_subscriber"], "egress", keys(g.puts)))
        if g.reads:
            mine.append(rule(f"{name}-subscribe", ["declare_subscriber"], "ingress", keys(g.reads)))
            mine.append(rule(f"{name}-receive", ["put", "delete"], "egress", keys(g.reads)))
        if g.queries:
            mine.append(rule(f"{name}-query", ["query"], "ingress", keys(g.queries)))
            mine.append(rule(f"{name}-queryables", ["declare_queryable"], "egress",
                             keys(g.queries)))
            mine.append(rule(f"{name}-reply", ["reply"], "egress", keys(g.queries)))
        own = ((name,) if g.alive_token else ()) + g.tokens
        if own:
            mine.append(rule(f"{name}-token", ["liveliness_token"], "ingress",
                             keys([f"{ALIVE}/{t}" for t in own])))
        if g.watch_alive:
            mine.append(rule(f"{name}-watch", ["declare_liveliness_subscriber",
                                               "liveliness_query"], "ingress",
                             keys([f"{ALIVE}/*"])))
            mine.append(rule(f"{name}-seen", ["liveliness_token", "reply"], "egress",
                             keys([f"{ALIVE}/*"])))
        subjects.append({"id": name, "usernames": [name]})
        policies.append({"rules": mine, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# --- per-run credentials ---------------------------------------------------------------------


def credentials_dir(base: str | os.PathLike, robot_id: str) -> Path:
    return Path(base).absolute() / robot_id


def secret_path(base: str | os.PathLike, robot_id: str, name: str) -> Path:
    return credentials_dir(base, robot_id) / f"{name}.secret"


def _write_private(path: Path, text: str) -> None:
    """Create a file only its owner can read (never world- or group-readable, not even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)


def issue_credentials(base: str | os.PathLike, robot_id: str, names: Iterable[str]) -> Path:
    """Fresh passwords for this run: one ``<name>.secret`` per identity ("name:password") and
    the router's dictionary; the directory and files are the owner's only. Returns the
    dictionary's path."""
    directory = credentials_dir(base, robot_id)
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    lines = []
    for name in names:
        password = secrets.token_urlsafe(24)  # letters, digits, - and _: never a ':'
        _write_private(directory / f"{name}.secret", f"{name}:{password}\n")
        lines.append(f"{name}:{password}")
    dictionary = directory / "router.dictionary"
    _write_private(dictionary, "\n".join(lines) + "\n")
    return dictionary


def remove_credentials(base: str | os.PathLike, robot_id: str) -> None:
    shutil.rmtree(credentials_dir(base, robot_id), ignore_errors=True)
