"""The VISCA driver against the EVI-D31 emulator over socket://, and against raw bytes."""

from __future__ import annotations

import math
import threading
import time

import pytest
from camera_helpers import fast_clock

from pneurob.agents.camera.visca import (
    ERRORS,
    ViscaBufferFullError,
    ViscaCamera,
    ViscaCancelledError,
    ViscaLengthError,
    ViscaLinkError,
    ViscaNoSocketError,
    ViscaNotExecutableError,
    ViscaReplyError,
    ViscaSyntaxError,
    ViscaTimeoutError,
    error_for,
    parse_reply,
)
from pneurob.blackboard import visca_units as units
from pneurob.sim.visca_emulator import ViscaEmulator


@pytest.fixture
def emu():
    with ViscaEmulator(now=fast_clock()) as e:
        yield e


@pytest.fixture
def cam(emu):
    c = ViscaCamera(emu.url, ack_timeout=0.3, inquiry_timeout=0.3, completion_timeout=4.0)
    c.open()
    assert c.initialise() == 1
    yield c
    c.close()


# --- units and byte layout ---------------------------------------------------------------

def test_nibble_round_trip_and_limits():
    assert units.encode_nibbles(-880) == bytes([0x0F, 0x0C, 0x09, 0x00])  # FC90h
    assert units.encode_nibbles(0x012C) == bytes([0x00, 0x01, 0x02, 0x0C])
    for v in (-880, -300, -1, 0, 1, 300, 880):
        assert units.decode_nibbles(units.encode_nibbles(v)) == v
    with pytest.raises(ValueError, match="not a nibble"):
        units.decode_nibbles(b"\x10\x00\x00\x00")
    assert units.pan_to_rad(units.PAN_MAX_UNITS) == pytest.approx(-math.radians(100))
    assert units.tilt_to_rad(units.TILT_MAX_UNITS) == pytest.approx(math.radians(25))
    assert units.rad_to_pan(math.radians(30)) == -264  # left is negative VISCA pan
    assert units.rad_to_pan(10.0) == units.PAN_MIN_UNITS  # clamped


def test_position_reply_byte_order():
    # pan FC90h in bytes 2..5, tilt 012Ch in bytes 6..9 (not one byte late)
    raw = bytes([0x90, 0x50, 0x0F, 0x0C, 0x09, 0x00, 0x00, 0x01, 0x02, 0x0C, 0xFF])
    r = parse_reply(raw)
    assert r.kind == "completion" and r.socket == 0
    assert units.decode_nibbles(r.payload[0:4]) == -880
    assert units.decode_nibbles(r.payload[4:8]) == 300


def test_every_error_code_has_its_exception():
    expected = {0x01: ViscaLengthError, 0x02: ViscaSyntaxError, 0x03: ViscaBufferFullError,
                0x04: ViscaCancelledError, 0x05: ViscaNoSocketError,
                0x41: ViscaNotExecutableError}
    assert {k: v for k, v in ERRORS.items()} == expected
    for code, cls in expected.items():
        err = error_for(parse_reply(bytes([0x90, 0x61, code, 0xFF])))
        assert type(err) is cls and err.socket == 1 and f"{code:02X}h" in str(err)
    odd = error_for(parse_reply(bytes([0x90, 0x60, 0x7A, 0xFF])))
    assert type(odd) is ViscaReplyError and odd.code == 0x7A


# --- commands against the emulator -----------------------------------------------------

def test_inquiries(cam, emu):
    v = cam.version()
    assert v.vendor == 0x0020 and v.max_socket == 2
    assert cam.max_speed() == (0x18, 0x14)
    assert cam.power_on() is True
    assert cam.position_units() == (0, 0)
    assert cam.zoom_position() == 0
    assert emu.received[0] == b"\x88\x30\x01\xff"
    assert emu.received[1] == b"\x88\x01\x00\x01\xff"


def test_absolute_relative_home_reset(cam, emu):
    cam.absolute(0x100, -0x50, 0x18, 0x14)
    assert cam.position_units() == (0x100, -0x50)
    pan, tilt = cam.position()
    assert pan == pytest.approx(-0x100 / units.PAN_UNITS_PER_RAD)  # VISCA right = robot right
    assert tilt < 0
    cam.relative(-0x40, 0x20)
    assert cam.position_units() == (0xC0, -0x30)
    cam.point(math.radians(20), math.radians(5))
    pan, tilt = cam.position()
    assert math.degrees(pan) == pytest.approx(20, abs=0.15)
    assert math.degrees(tilt) == pytest.approx(5, abs=0.1)
    cam.home()
    assert cam.position_units() == (0, 0)
    cam.absolute(0x200, 0)
    cam.reset()
    assert cam.position_units() == (0, 0)


def test_absolute_takes_time_at_low_speed():
    with ViscaEmulator() as emu, ViscaCamera(emu.url) as cam:
        cam.initialise()
        t0 = time.monotonic()
        cam.absolute(0x84, 0, 0x06, 0x14)  # 15° at 20°/s: 0.75 s of real head travel
        took = time.monotonic() - t0
        # the completion waited for the head to get there: never much under 0.75 s; the upper
        # bound is generous (a loaded CI machine is slow, the head is not faster)
        assert 0.5 <= took < 5.0
        assert cam.position_units() == (0x84, 0)


def test_drive_directions_and_stop(cam):
    for direction, sign_pan, sign_tilt in (("left", 1, 0), ("right", -1, 0), ("up", 0, 1),
                                           ("down", 0, -1), ("upleft", 1, 1),
                                           ("downright", -1, -1)):
        cam.home()
        p0, t0 = cam.position()
        cam.drive(direction, 0x10, 0x10)
        time.sleep(0.08)
        cam.stop()
        p1, t1 = cam.position()
        assert math.copysign(1, p1 - p0) == sign_pan or (sign_pan == 0 and p1 == p0), direction
        assert math.copysign(1, t1 - t0) == sign_tilt or (sign_tilt == 0 and t1 == t0), direction
    p, _ = cam.position()
    time.sleep(0.05)
    assert cam.position()[0] == p  # stopped means stopped


def test_drive_rates_sign_convention(cam):
    codes = cam.drive_rates(math.radians(40), math.radians(-10))
    assert codes[0] > 0 and codes[1] < 0
    time.sleep(0.1)
    cam.stop()
    pan, tilt = cam.position()
    assert pan > 0 and tilt < 0


def test_limits_hold(cam):
    cam.drive("right", 0x18, 0x14)
    time.sleep(0.3)
    cam.absolute(units.PAN_MAX_UNITS - 10, 0)
    cam.drive("right", 0x18, 0x14)
    time.sleep(0.2)
    cam.stop()
    assert cam.position_units()[0] == units.PAN_MAX_UNITS
    with pytest.raises(ViscaNotExecutableError):
        cam.relative(0x40, 0)  # beyond the right limit
    with pytest.raises(ValueError, match="pan"):
        cam.absolute(0x400, 0)
    with pytest.raises(ValueError, match="pan speed"):
        cam.drive("left", 0x19, 1)


def test_power_zoom(cam):
    cam.zoom(0x200)
    assert cam.zoom_position() == 0x200
    cam.power(False)
    assert cam.power_on() is False
    with pytest.raises(ViscaNotExecutableError):
        cam.home()
    cam.power(True)
    cam.home()


def test_syntax_and_length_errors(cam):
    with pytest.raises(ViscaSyntaxError):
        cam.command(b"\x01\x7e\x01\x02")
    with pytest.raises(ViscaSyntaxError):
        cam.command(b"\x01\x06\x01\x00\x01\x03\x03")  # pan speed 00 is invalid
    with pytest.raises(ViscaLengthError):
        cam.command_packet(b"\x81" + b"\x01" * 16 + b"\xff")
    assert cam.position_units() == (0, 0)  # the link is fine afterwards


def test_two_sockets_buffer_full_cancel_and_no_socket(cam):
    s1 = cam.zoom(0x3FF, wait=False)
    s2 = cam.absolute(units.PAN_MAX_UNITS, 0, 0x01, 0x01, wait=False)
    assert {s1, s2} == {1, 2}
    with pytest.raises(ViscaBufferFullError):
        cam.zoom(0, wait=False)
    cam.cancel(s1)  # answered "cancelled"
    with pytest.raises(ViscaNoSocketError):
        cam.cancel(s1)
    cam.cancel(s2)
    with pytest.raises(ViscaNoSocketError):
        cam.cancel(2 if s2 == 2 else 1)


def test_waiting_command_cancelled_raises(cam, emu):
    timer = threading.Timer(0.1, emu.abort, args=(1,))  # the camera drops socket 1
    timer.start()
    try:
        with pytest.raises(ViscaCancelledError):
            cam.absolute(units.PAN_MAX_UNITS, 0, 0x01, 0x01)
    finally:
        timer.join()
    assert cam.position_units()[0] > 0  # stopped where it was


# --- faults --------------------------------------------------------------------------------

def test_garbage_is_skipped(cam, emu):
    emu.faults.garbage = b"\x12\x34\xff\x00\x7f\x99\x42"
    assert cam.position_units() == (0, 0)
    assert cam.garbage_bytes >= 7


def test_half_packet_times_out_then_recovers(cam, emu):
    emu.faults.half_packet = True
    with pytest.raises(ViscaTimeoutError):
        cam.position_units()
    assert cam.position_units() == (0, 0)


def test_no_reply_times_out(cam, emu):
    emu.faults.drop_replies = 1
    with pytest.raises(ViscaTimeoutError):
        cam.max_speed()
    assert cam.max_speed() == (0x18, 0x14)
    emu.faults.mute = True
    with pytest.raises(ViscaTimeoutError):
        cam.home()
    emu.faults.mute = False
    cam.drain(0.1)
    cam.home()


def test_not_executable_fault(cam, emu):
    emu.faults.not_executable = True
    with pytest.raises(ViscaNotExecutableError):
        cam.drive("left")
    assert cam.position_units() == (0, 0)  # inquiries still answered
    emu.faults.not_executable = False
    cam.stop()


def test_port_disappears_and_comes_back(cam, emu):
    emu.disconnect()
    with pytest.raises(ViscaLinkError):
        for _ in range(3):
            cam.position_units()
    assert not cam.is_open
    port = emu.port
    emu.stop()
    with pytest.raises(ViscaLinkError):
        cam.reconnect()
    emu.start()
    assert emu.port == port
    cam.reconnect()
    assert cam.position_units() == (0, 0)


def test_unopenable_port_is_link_error():
    with pytest.raises(ViscaLinkError, match="cannot open"):
        ViscaCamera("/dev/does-not-exist-visca").open()
    with pytest.raises(ViscaLinkError, match="not open"):
        ViscaCamera("loop://").position_units()


def test_loop_url_times_out_cleanly():
    # loop:// echoes our own packet: a command header, never a reply from camera 1
    with ViscaCamera("loop://", inquiry_timeout=0.1) as cam, pytest.raises(ViscaTimeoutError):
        cam.position_units()


def test_emulator_threads_and_socket_cleaned(emu):
    emu.stop()
    assert emu._threads == [] and emu._server is None
