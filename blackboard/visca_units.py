"""VISCA position and speed units <-> radians, in one place.

EVI-D31 (appendix C): pan FC90h..0370h (-880..880) spans ±100°, tilt FED4h..012Ch (-300..300)
spans ±25°. VISCA pan grows to the camera's right; the robot frame (ARCHITECTURE.md,
"Frames") has angles positive to the LEFT, so the pan sign flips here and nowhere else.
Tilt positive is up. It lives in the base layer because both ends of the serial line use
it: the camera's driver (agents/camera/visca.py) and the simulator's emulator
(sim/visca_emulator.py), which must not import the agents.
"""

from __future__ import annotations

import math

PAN_MIN_UNITS = -0x370  # FC90h as a signed 16-bit value
PAN_MAX_UNITS = 0x370
TILT_MIN_UNITS = -0x12C  # FED4h
TILT_MAX_UNITS = 0x12C
PAN_UNITS_PER_RAD = PAN_MAX_UNITS / math.radians(100.0)  # ≈ 504 units/rad (8.8 per degree)
TILT_UNITS_PER_RAD = TILT_MAX_UNITS / math.radians(25.0)  # ≈ 688 units/rad (12 per degree)
PAN_SPEED_MAX = 0x18
TILT_SPEED_MAX = 0x14
PAN_MAX_RAD_S = math.radians(80.0)  # appendix C: max pan speed 80°/s
TILT_MAX_RAD_S = math.radians(50.0)  # appendix C: max tilt speed 50°/s


def pan_to_rad(units: int | float) -> float:
    """VISCA pan units (positive right) to robot-frame radians (positive left)."""
    return -float(units) / PAN_UNITS_PER_RAD


def rad_to_pan(angle: float) -> int:
    """Robot-frame pan angle to VISCA units, clamped to the head's range."""
    units = round(-angle * PAN_UNITS_PER_RAD)
    return max(PAN_MIN_UNITS, min(PAN_MAX_UNITS, units))


def tilt_to_rad(units: int | float) -> float:
    return float(units) / TILT_UNITS_PER_RAD


def rad_to_tilt(angle: float) -> int:
    units = round(angle * TILT_UNITS_PER_RAD)
    return max(TILT_MIN_UNITS, min(TILT_MAX_UNITS, units))


def pan_speed_rad_s(code: int) -> float:
    """Angular speed of a pan speed code 1..24 (linear up to 80°/s; emulator and controller)."""
    return PAN_MAX_RAD_S * code / PAN_SPEED_MAX


def tilt_speed_rad_s(code: int) -> float:
    return TILT_MAX_RAD_S * code / TILT_SPEED_MAX


def pan_speed_code(rate: float) -> int:
    """Smallest speed code reaching |rate| rad/s (0 = stop), at most 18h."""
    if rate == 0 or not math.isfinite(rate):
        return 0
    return max(1, min(PAN_SPEED_MAX, math.ceil(abs(rate) / PAN_MAX_RAD_S * PAN_SPEED_MAX - 1e-9)))


def tilt_speed_code(rate: float) -> int:
    if rate == 0 or not math.isfinite(rate):
        return 0
    return max(1, min(TILT_SPEED_MAX,
                      math.ceil(abs(rate) / TILT_MAX_RAD_S * TILT_SPEED_MAX - 1e-9)))


def encode_nibbles(value: int, count: int = 4) -> bytes:
    """Signed 16-bit value as ``count`` bytes carrying one nibble each (0p 0q 0r 0s)."""
    if not -0x8000 <= value <= 0xFFFF:
        raise ValueError(f"value {value} does not fit 16 bits")
    v = value & 0xFFFF
    return bytes((v >> (4 * (count - 1 - i))) & 0x0F for i in range(count))


def decode_nibbles(data: bytes, signed: bool = True) -> int:
    """Inverse of :func:`encode_nibbles`; rejects bytes whose high nibble is not zero."""
    v = 0
    for b in data:
        if b & 0xF0:
            raise ValueError(f"byte {b:02X} is not a nibble (high bits set)")
        v = (v << 4) | b
    bits = 4 * len(data)
    if signed and v & (1 << (bits - 1)):
        v -= 1 << bits
    return v
