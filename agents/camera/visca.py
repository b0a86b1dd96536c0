"""VISCA driver for the Sony EVI-D31 pan/tilt/zoom head (thesis appendix C).

Talks real VISCA bytes through pyserial's ``serial_for_url`` so one class serves a USB
adapter (``/dev/ttyUSB0``, ``COM3``), the embedded emulator (``socket://127.0.0.1:PORT``)
and ``loop://``. The link is 9600 bps 8N1. A command is answered with an ACK
``z0 4y FF`` (y = command socket 1 or 2) and later a completion ``z0 5y FF``; an inquiry is
answered with ``z0 50 … FF``; an error is ``z0 6y EE FF`` and raises the exception class of
its code. Unrecognised bytes are dropped up to the next terminator (resynchronisation), so a
burst of line noise costs one reply, not the link.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from pneurob.blackboard.visca_units import (
    PAN_MAX_UNITS,
    PAN_MIN_UNITS,
    PAN_SPEED_MAX,
    TILT_MAX_UNITS,
    TILT_MIN_UNITS,
    TILT_SPEED_MAX,
    decode_nibbles,
    encode_nibbles,
    pan_speed_code,
    pan_to_rad,
    rad_to_pan,
    rad_to_tilt,
    tilt_speed_code,
    tilt_to_rad,
)

TERMINATOR = 0xFF
MAX_PACKET = 16  # header + 14-byte message + terminator (appendix C, "Communication protocol")


class ViscaError(Exception):
    """Base of every VISCA driver error."""


class ViscaTimeoutError(ViscaError):
    """No (complete) reply within the time-out."""


class ViscaLinkError(ViscaError):
    """The serial port could not be opened, or disappeared (unplugged, socket closed)."""


class ViscaProtocolError(ViscaError):
    """A reply that is well framed but makes no sense for the request."""


class ViscaReplyError(ViscaError):
    """An error packet ``z0 6y EE FF`` from the camera."""

    code: int = -1
    meaning = "error"

    def __init__(self, socket: int, detail: str = "") -> None:
        self.socket = socket
        msg = f"VISCA error {self.code:02X}h ({self.meaning}) on socket {socket}"
        super().__init__(f"{msg}: {detail}" if detail else msg)


class ViscaLengthError(ViscaReplyError):
    code, meaning = 0x01, "message length error"


class ViscaSyntaxError(ViscaReplyError):
    code, meaning = 0x02, "syntax error"


class ViscaBufferFullError(ViscaReplyError):
    code, meaning = 0x03, "command buffer full"


class ViscaCancelledError(ViscaReplyError):
    code, meaning = 0x04, "command cancelled"


class ViscaNoSocketError(ViscaReplyError):
    code, meaning = 0x05, "no socket (nothing to cancel)"


class ViscaNotExecutableError(ViscaReplyError):
    code, meaning = 0x41, "command not executable"


ERRORS: dict[int, type[ViscaReplyError]] = {
    cls.code: cls
    for cls in (ViscaLengthError, ViscaSyntaxError, ViscaBufferFullError, ViscaCancelledError,
                ViscaNoSocketError, ViscaNotExecutableError)
}


@dataclass(frozen=True)
class Reply:
    """One decoded reply packet."""

    kind: str  # "ack", "completion", "error", "broadcast"
    sender: int  # camera address (1..7), 8 for a broadcast
    socket: int
    payload: bytes  # inquiry data, or the error code as one byte
    raw: bytes


def parse_reply(packet: bytes) -> Reply:
    """Decode a framed reply; ViscaProtocolError when it is no VISCA reply at all."""
    if len(packet) < 3 or packet[-1] != TERMINATOR:
        raise ViscaProtocolError(f"not a VISCA packet: {packet.hex(' ')}")
    head = packet[0]
    if head == 0x88:
        return Reply("broadcast", 8, 0, packet[1:-1], packet)
    if head & 0x8F != 0x80 or not 1 <= (head >> 4) - 8 <= 7:
        raise ViscaProtocolError(f"bad reply header {head:02X}h in {packet.hex(' ')}")
    sender = (head >> 4) - 8
    kind_nib, socket = packet[1] >> 4, packet[1] & 0x0F
    if kind_nib == 0x4 and len(packet) == 3:
        return Reply("ack", sender, socket, b"", packet)
    if kind_nib == 0x5:
        return Reply("completion", sender, socket, packet[2:-1], packet)
    if kind_nib == 0x6 and len(packet) == 4:
        return Reply("error", sender, socket, packet[2:3], packet)
    raise ViscaProtocolError(f"unknown reply {packet.hex(' ')}")


def error_for(reply: Reply, detail: str = "") -> ViscaReplyError:
    code = reply.payload[0]
    cls = ERRORS.get(code)
    if cls is None:
        err = ViscaReplyError(reply.socket, detail)
        err.code = code
        return err
    return cls(reply.socket, detail)


# Pan-tiltDrive direction bytes (VISCA pan: 01 left, 02 right, 03 stop; tilt: 01 up, 02 down).
DIRECTIONS: dict[str, bytes] = {
    "up": b"\x03\x01", "down": b"\x03\x02", "left": b"\x01\x03", "right": b"\x02\x03",
    "upleft": b"\x01\x01", "upright": b"\x02\x01", "downleft": b"\x01\x02",
    "downright": b"\x02\x02", "stop": b"\x03\x03",
}


@dataclass(frozen=True)
class Version:
    vendor: int
    model: int
    rom: int
    max_socket: int


class ViscaCamera:
    """One EVI-D31 on a serial link. Not thread-safe: one owner (the camera loop) calls it.

    ``now`` is injectable so time-outs follow the process clock; serial reads still block
    for at most the remaining time-out.
    """

    def __init__(
        self,
        url: str,
        *,
        address: int = 1,
        baudrate: int = 9600,
        ack_timeout: float = 0.5,
        completion_timeout: float = 6.0,
        inquiry_timeout: float = 0.5,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 1 <= address <= 7:
            raise ValueError(f"VISCA address must be 1..7, got {address}")
        self.url = url
        self.address = address
        self.baudrate = baudrate
        self.ack_timeout = ack_timeout
        self.completion_timeout = completion_timeout
        self.inquiry_timeout = inquiry_timeout
        self.now = now
        self._ser: serial.SerialBase | None = None
        self._rx = bytearray()
        self.pending: set[int] = set()  # sockets with a command still running
        self.garbage_bytes = 0  # bytes dropped while resynchronising

    # --- link -------------------------------------------------------------------------
    def open(self) -> ViscaCamera:
        if self._ser is not None:
            return self
        try:
            self._ser = serial.serial_for_url(
                self.url, baudrate=self.baudrate, bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE, stopbits=serial.STOPBITS_ONE, timeout=0.05,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ViscaLinkError(f"cannot open VISCA port {self.url!r}: {exc}") from None
        self._rx.clear()
        self.pending.clear()
        return self

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                ser.close()

    def reconnect(self) -> None:
        """Close and reopen the port, then AddressSet + IF_Clear."""
        self.close()
        self.open()
        self.initialise()

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def __enter__(self) -> ViscaCamera:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _port(self) -> serial.SerialBase:
        if self._ser is None:
            raise ViscaLinkError(f"VISCA port {self.url!r} is not open")
        return self._ser

    def _write(self, packet: bytes) -> None:
        ser = self._port()
        try:
            ser.write(packet)
            ser.flush()
        except (serial.SerialException, OSError) as exc:
            self.close()
            raise ViscaLinkError(f"VISCA port {self.url!r} write failed: {exc}") from None

    def _read_packet(self, deadline: float) -> bytes:
        """Next framed packet; drops bytes before a header and restarts on a new header."""
        ser = self._port()
        while True:
            packet = self._take_packet()
            if packet is not None:
                return packet
            remaining = deadline - self.now()
            if remaining <= 0:
                # a half packet never completes: forget it so the next reply parses clean
                self.garbage_bytes += len(self._rx)
                self._rx.clear()
                raise ViscaTimeoutError(f"no complete VISCA reply from {self.url!r}")
            try:
                ser.timeout = min(remaining, 0.05)
                chunk = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError) as exc:
                self.close()
                raise ViscaLinkError(f"VISCA port {self.url!r} read failed: {exc}") from None
            self._rx += chunk

    def _take_packet(self) -> bytes | None:
        rx = self._rx
        while rx:
            if not rx[0] & 0x80 or rx[0] == TERMINATOR:  # not a header: garbage
                del rx[0]
                self.garbage_bytes += 1
                continue
            for i in range(1, len(rx)):
                b = rx[i]
                if b == TERMINATOR:
                    packet = bytes(rx[: i + 1])
                    del rx[: i + 1]
                    return packet
                if b & 0x80:  # a new header before the terminator: the first was cut off
                    self.garbage_bytes += i
                    del rx[:i]
                    break
                if i >= MAX_PACKET:
                    self.garbage_bytes += i
                    del rx[:i]
                    break
            else:
                return None
        return None

    def _next_reply(self, deadline: float) -> Reply:
        while True:
            packet = self._read_packet(deadline)
            try:
                reply = parse_reply(packet)
            except ViscaProtocolError:
                self.garbage_bytes += len(packet)
                continue
            if reply.kind != "broadcast" and reply.sender != self.address:
                continue  # another camera on the chain
            return reply

    # --- transactions -----------------------------------------------------------------
    def _packet(self, body: bytes) -> bytes:
        packet = bytes([0x80 | self.address]) + body + b"\xff"
        if len(packet) > MAX_PACKET:
            raise ValueError(f"VISCA message too long ({len(packet)} bytes)")
        return packet

    def command(self, body: bytes, *, wait: bool = True, timeout: float | None = None) -> int:
        """Send a command; return its socket once ACKed (and completed when ``wait``)."""
        return self.command_packet(self._packet(body), wait=wait, timeout=timeout)

    def command_packet(self, packet: bytes, *, wait: bool = True,
                       timeout: float | None = None) -> int:
        """Like :meth:`command` for a complete packet (header to FF), sent as it is."""
        body = packet[1:-1]
        self._write(packet)
        deadline = self.now() + self.ack_timeout
        while True:
            reply = self._next_reply(deadline)
            if reply.kind == "error":
                if reply.socket in self.pending and reply.payload[:1] == b"\x04":
                    self.pending.discard(reply.socket)  # an older command was cancelled
                    continue
                raise error_for(reply, f"command {body.hex(' ')}")
            if reply.kind == "completion":
                self.pending.discard(reply.socket)  # an older command finished
                continue
            if reply.kind == "ack":
                sock = reply.socket
                break
        self.pending.add(sock)
        if not wait:
            return sock
        deadline = self.now() + (self.completion_timeout if timeout is None else timeout)
        while True:
            reply = self._next_reply(deadline)
            if reply.kind == "completion":
                self.pending.discard(reply.socket)
                if reply.socket == sock:
                    return sock
            elif reply.kind == "error":
                self.pending.discard(reply.socket)
                if reply.socket == sock:
                    raise error_for(reply, f"command {body.hex(' ')}")

    def inquiry(self, body: bytes, length: int) -> bytes:
        """Send an inquiry and return its ``length`` payload bytes (``z0 50 … FF``)."""
        self._write(self._packet(body))
        deadline = self.now() + self.inquiry_timeout
        while True:
            reply = self._next_reply(deadline)
            if reply.kind == "error":
                if reply.socket in self.pending:
                    self.pending.discard(reply.socket)
                    continue
                raise error_for(reply, f"inquiry {body.hex(' ')}")
            if reply.kind == "completion":
                if reply.socket == 0 and len(reply.payload) == length:
                    return reply.payload
                if reply.socket != 0 and not reply.payload:
                    self.pending.discard(reply.socket)
                    continue
                raise ViscaProtocolError(
                    f"inquiry {body.hex(' ')}: expected {length} data bytes, got "
                    f"{reply.raw.hex(' ')}"
                )

    def drain(self, duration: float = 0.0) -> None:
        """Consume completions that arrived for commands sent with ``wait=False``.

        With ``duration`` 0 it only takes what is already received, and keeps a half
        received packet for the next read instead of discarding it as a time-out would.
        """
        if duration <= 0:
            ser = self._port()
            try:
                waiting = ser.in_waiting
                if waiting:
                    self._rx += ser.read(waiting)
            except (serial.SerialException, OSError) as exc:
                self.close()
                raise ViscaLinkError(f"VISCA port {self.url!r} read failed: {exc}") from None
            while self.pending and (packet := self._take_packet()) is not None:
                try:
                    reply = parse_reply(packet)
                except ViscaProtocolError:
                    self.garbage_bytes += len(packet)
                    continue
                if reply.kind in ("completion", "error") and reply.sender == self.address:
                    self.pending.discard(reply.socket)
            return
        deadline = self.now() + duration
        while self.pending:
            try:
                reply = self._next_reply(deadline)
            except ViscaTimeoutError:
                return
            if reply.kind in ("completion", "error"):
                self.pending.discard(reply.socket)

    # --- start-up (appendix C: AddressSet and IF_Clear before communicating) ------------
    def initialise(self) -> int:
        """AddressSet + IF_Clear broadcasts; returns the number of cameras on the chain."""
        self._write(b"\x88\x30\x01\xff")
        deadline = self.now() + self.ack_timeout
        count = None
        while count is None:
            reply = self._next_reply(deadline)
            if (reply.kind == "broadcast" and reply.payload[:1] == b"\x30"
                    and len(reply.payload) == 2):
                count = reply.payload[1] - 1
        self._write(b"\x88\x01\x00\x01\xff")
        while True:
            reply = self._next_reply(deadline)
            if reply.kind == "broadcast" and reply.payload == b"\x01\x00\x01":
                break
        self.pending.clear()
        return count

    # --- commands ---------------------------------------------------------------------
    def power(self, on: bool) -> None:
        self.command(b"\x01\x04\x00" + (b"\x02" if on else b"\x03"))

    def power_on(self) -> bool:
        return self.inquiry(b"\x09\x04\x00", 1) == b"\x02"

    def cancel(self, socket: int) -> None:
        """CommandCancel: the camera answers Cancelled (04) or No socket (05)."""
        if not 0 <= socket <= 0x0F:
            raise ValueError(f"socket must be 0..15, got {socket}")
        self._write(self._packet(bytes([0x20 | socket])))
        deadline = self.now() + self.ack_timeout
        while True:
            reply = self._next_reply(deadline)
            if reply.kind == "error" and reply.socket == socket:
                self.pending.discard(socket)
                err = error_for(reply)
                if isinstance(err, ViscaCancelledError):
                    return
                raise err
            if reply.kind == "completion":
                self.pending.discard(reply.socket)

    @staticmethod
    def _speeds(pan_speed: int, tilt_speed: int) -> bytes:
        if not 1 <= pan_speed <= PAN_SPEED_MAX:
            raise ValueError(f"pan speed must be 01h..18h, got {pan_speed:#x}")
        if not 1 <= tilt_speed <= TILT_SPEED_MAX:
            raise ValueError(f"tilt speed must be 01h..14h, got {tilt_speed:#x}")
        return bytes((pan_speed, tilt_speed))

    def drive(self, direction: str, pan_speed: int = 0x0C, tilt_speed: int = 0x0A) -> None:
        """Pan-tiltDrive up/down/left/right/diagonals/stop at the given speed codes."""
        try:
            dir_bytes = DIRECTIONS[direction]
        except KeyError:
            raise ValueError(
                f"unknown direction {direction!r}; one of {sorted(DIRECTIONS)}") from None
        self.command(b"\x01\x06\x01" + self._speeds(pan_speed, tilt_speed) + dir_bytes)

    def stop(self) -> None:
        self.drive("stop", 1, 1)

    def drive_rates(self, pan_rate: float, tilt_rate: float) -> tuple[int, int]:
        """Drive at signed robot-frame rates (rad/s, pan positive left, tilt positive up).

        Returns the signed speed codes sent (0 = that axis stopped).
        """
        pcode, tcode = pan_speed_code(pan_rate), tilt_speed_code(tilt_rate)
        pan_dir = 0 if pcode == 0 else (1 if pan_rate > 0 else 2)  # robot-left = VISCA left
        tilt_dir = 0 if tcode == 0 else (1 if tilt_rate > 0 else 2)
        name = {(0, 0): "stop", (0, 1): "up", (0, 2): "down", (1, 0): "left", (2, 0): "right",
                (1, 1): "upleft", (2, 1): "upright", (1, 2): "downleft",
                (2, 2): "downright"}[(pan_dir, tilt_dir)]
        self.drive(name, max(1, pcode), max(1, tcode))
        return (pcode if pan_rate > 0 else -pcode, tcode if tilt_rate > 0 else -tcode)

    @staticmethod
    def _position(pan_units: int, tilt_units: int) -> bytes:
        return encode_nibbles(int(pan_units)) + encode_nibbles(int(tilt_units))

    def absolute(self, pan_units: int, tilt_units: int, pan_speed: int = PAN_SPEED_MAX,
                 tilt_speed: int = TILT_SPEED_MAX, *, wait: bool = True) -> int:
        """Absolute position drive in VISCA units (pan FC90h..0370h, tilt FED4h..012Ch)."""
        if not PAN_MIN_UNITS <= pan_units <= PAN_MAX_UNITS:
            raise ValueError(f"pan {pan_units} outside {PAN_MIN_UNITS}..{PAN_MAX_UNITS}")
        if not TILT_MIN_UNITS <= tilt_units <= TILT_MAX_UNITS:
            raise ValueError(f"tilt {tilt_units} outside {TILT_MIN_UNITS}..{TILT_MAX_UNITS}")
        body = (b"\x01\x06\x02" + self._speeds(pan_speed, tilt_speed)
                + self._position(pan_units, tilt_units))
        return self.command(body, wait=wait)

    def relative(self, pan_units: int, tilt_units: int, pan_speed: int = PAN_SPEED_MAX,
                 tilt_speed: int = TILT_SPEED_MAX, *, wait: bool = True) -> int:
        body = (b"\x01\x06\x03" + self._speeds(pan_speed, tilt_speed)
                + self._position(pan_units, tilt_units))
        return self.command(body, wait=wait)

    def point(self, pan: float, tilt: float, pan_speed: int = PAN_SPEED_MAX,
              tilt_speed: int = TILT_SPEED_MAX, *, wait: bool = True) -> int:
        """Absolute drive to robot-frame angles in radians (clamped to the head's range)."""
        return self.absolute(rad_to_pan(pan), rad_to_tilt(tilt), pan_speed, tilt_speed, wait=wait)

    def home(self, *, wait: bool = True) -> int:
        return self.command(b"\x01\x06\x04", wait=wait)

    def reset(self, *, wait: bool = True) -> int:
        return self.command(b"\x01\x06\x05", wait=wait)

    def zoom(self, position: int, *, wait: bool = True) -> int:
        """CAM_Zoom Direct ``8x 01 04 47 0p 0q 0r 0s FF``: 0000h (wide) .. 03FFh (tele)."""
        if not 0 <= position <= 0x3FF:
            raise ValueError(f"zoom must be 0..03FFh, got {position:#x}")
        return self.command(b"\x01\x04\x47" + encode_nibbles(position), wait=wait)

    def zoom_drive(self, direction: str, speed: int | None = None) -> None:
        """CAM_Zoom Tele/Wide/Stop (appendix C): ``8x 01 04 07 XX FF``.

        ``direction`` is "tele", "wide" or "stop"; without ``speed`` the standard speed
        (02h tele, 03h wide), with it the variable form 2Zh / 3Zh, Z = 2 (low) .. 7 (high).
        """
        if direction == "stop":
            code = 0x00
        elif direction in ("tele", "wide"):
            if speed is None:
                code = 0x02 if direction == "tele" else 0x03
            elif 2 <= speed <= 7:
                code = (0x20 if direction == "tele" else 0x30) | speed
            else:
                raise ValueError(f"zoom speed must be 2..7, got {speed}")
        else:
            raise ValueError(f"zoom direction must be tele, wide or stop, got {direction!r}")
        self.command(bytes((0x01, 0x04, 0x07, code)))

    # --- inquiries --------------------------------------------------------------------
    def position_units(self) -> tuple[int, int]:
        """Pan-tiltPosInq: pan from reply bytes 2..5, tilt from bytes 6..9."""
        data = self.inquiry(b"\x09\x06\x12", 8)
        try:
            return decode_nibbles(data[0:4]), decode_nibbles(data[4:8])
        except ValueError as exc:
            raise ViscaProtocolError(f"bad position reply {data.hex(' ')}: {exc}") from None

    def position(self) -> tuple[float, float]:
        """Pan and tilt in robot-frame radians (pan positive left, tilt positive up)."""
        pan, tilt = self.position_units()
        return pan_to_rad(pan), tilt_to_rad(tilt)

    def max_speed(self) -> tuple[int, int]:
        data = self.inquiry(b"\x09\x06\x11", 2)
        return data[0], data[1]

    def zoom_position(self) -> int:
        """CAM_ZoomPosInq ``8x 09 04 47 FF`` -> ``y0 50 0p 0q 0r 0s FF`` (appendix C)."""
        data = self.inquiry(b"\x09\x04\x47", 4)
        try:
            return decode_nibbles(data, signed=False)
        except ValueError as exc:
            raise ViscaProtocolError(f"bad zoom reply {data.hex(' ')}: {exc}") from None

    def version(self) -> Version:
        """CAM_VersionInq ``8x 09 00 02 FF`` -> vendor, model, ROM version, max socket."""
        d = self.inquiry(b"\x09\x00\x02", 7)
        return Version((d[0] << 8) | d[1], (d[2] << 8) | d[3], (d[4] << 8) | d[5], d[6])
