"""Listeners (issue 10): loopback unless mutual TLS is configured; a non-loopback
``bus.host`` without TLS stops every command with one line naming ``bus.host``."""

from __future__ import annotations

import threading
import time
import tomllib

import msgspec
import pytest
import tomli_w
from conftest import Robot, free_port, shm_segments
from tls_ca import have_openssl, issue, make_ca, tls_table

from pneurob.blackboard.bus import Bus
from pneurob.blackboard.config import BusConfig, ConfigError, TlsConfig, is_loopback
from pneurob.blackboard.schemas import Heartbeat
from pneurob.system.config import config_from_dict


@pytest.mark.parametrize("host, loopback", [
    ("127.0.0.1", True), ("127.8.9.10", True), ("::1", True), ("localhost", True),
    ("0.0.0.0", False), ("192.168.1.20", False), ("::", False), ("robot.lan", False),
])
def test_loopback_test(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20"])
def test_up_on_a_non_loopback_host_without_tls_is_one_line(tmp_path, host: str) -> None:
    r = Robot(tmp_path)
    data = tomllib.loads(r.config_path.read_text())
    data["bus"]["host"] = host  # written after Robot() loaded (and would have refused) it
    r.config_path.write_text(tomli_w.dumps(data))
    out = r.supervisor_cli("up", timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "bus.host" in lines[0] and host in lines[0], out.stderr
    assert "TLS" in lines[0] and "Traceback" not in out.stderr
    assert shm_segments(r.robot_id) == []
    estop = r.supervisor_cli("estop", timeout=60)  # the fast path applies the same rule
    assert estop.returncode == 2 and "bus.host" in estop.stderr


def test_partial_tls_is_a_config_error(tmp_path) -> None:
    (tmp_path / "ca.pem").write_text("x")
    with pytest.raises(ConfigError, match="bus.tls.*missing bus.tls.router_certificate"):
        config_from_dict({"bus": {"tls": {"ca": str(tmp_path / "ca.pem")}}})
    with pytest.raises(ConfigError, match="bus.tls.ca: no such file"):
        config_from_dict({"bus": {"tls": {name: str(tmp_path / "nope") for name in
                                          TlsConfig.__struct_fields__}}})


needs_openssl = pytest.mark.skipif(not have_openssl(), reason="the openssl command makes the test CA")


def tls_bus(tmp_path, tls: dict[str, str], robot_id: str = "tlsrobot") -> BusConfig:
    config = config_from_dict({"bus": {"robot_id": robot_id, "port": free_port(), "tls": tls,
                                       "connect_timeout_s": 2.0}})
    return config.bus


@needs_openssl
def test_mutual_tls_link_works_and_refuses_plain_and_foreign_clients(tmp_path) -> None:
    tls = tls_table(tmp_path / "pki")
    bus = tls_bus(tmp_path, tls)
    assert config_from_dict({"bus": {"host": "0.0.0.0", "tls": tls}}).bus.host == "0.0.0.0"
    router = Bus(bus, mode="router")
    try:
        client = Bus(bus, mode="client")
        got = threading.Event()
        client.subscribe("supervisor/heartbeat", lambda beat: got.set())
        time.sleep(0.3)
        deadline = time.monotonic() + 10
        while not got.is_set() and time.monotonic() < deadline:
            router.publish("supervisor/heartbeat", Heartbeat(seq=1))
            got.wait(0.1)
        client.close()
        assert got.is_set(), "no message over the mutual TLS link"
        plain = msgspec.structs.replace(bus, tls=TlsConfig())  # no certificate at all
        with pytest.raises(ConnectionError):
            Bus(plain, mode="client")
        other_ca = make_ca(tmp_path / "other", "other-ca")
        stranger = issue(tmp_path / "other", other_ca, "stranger")
        forged = msgspec.structs.replace(bus, tls=TlsConfig(
            ca=tls["ca"], router_certificate=tls["router_certificate"],
            router_key=tls["router_key"], client_certificate=str(stranger[0]),
            client_key=str(stranger[1])))
        with pytest.raises(ConnectionError):
            Bus(forged, mode="client")  # a certificate the robot's CA did not sign
    finally:
        router.close()
