"""The Polaroid 6500 ranging module's receiver, simulated on a time grid (appendix B).

The echoes of one ping (delays and complex pressures from ``sim/sonar_model.py``) pass
through what the module does with them:

* the 16-cycle transmit burst (appendix B) seen through the tuned receiver: each echo's
  envelope rises and decays with the receiver's time constant Q / (pi f), so a weak echo
  crosses the threshold later than a strong one;
* the coherent sum of all echoes (the direct and floor paths of the ball interfere) plus
  band-limited receiver noise;
* the time-varying gain, stepped up in proportion to time until it is full, and one fixed
  threshold; the 2.38 ms internal blanking (appendix B);
* the detector's processing delay and the module's 420 kHz time base (appendix B): ECHO
  rises on a clock edge. With the counter's arming latency (``sim/sonar_counter.py``) this
  is the systematic over-estimate behind Fig. 29.

The threshold is a property of the module, set once from the constructor's range.
"""

from __future__ import annotations

import math

import numpy as np


def absorption_np_per_m(frequency_hz: float, temperature_k: float, humidity_pct: float,
                        pressure_kpa: float = 101.325) -> float:
    """Sound absorption of air (ISO 9613-1), as the amplitude coefficient in neper per metre.

    The intensity falls as e^(-2 alpha R) (ch. 4 "Influencing factors" writes I0 e^(-alpha R)
    for the intensity; here alpha is the pressure's coefficient).
    """
    f, T = frequency_hz, temperature_k
    T0, T01, pr = 293.15, 273.16, 101.325
    c_sat = -6.8346 * (T01 / T) ** 1.261 + 4.6151
    h = humidity_pct * 10**c_sat * (pr / pressure_kpa)
    fr_o = (pressure_kpa / pr) * (24 + 4.04e4 * h * (0.02 + h) / (0.391 + h))
    fr_n = (pressure_kpa / pr) * (T / T0) ** -0.5 * (
        9 + 280 * h * math.exp(-4.170 * ((T / T0) ** (-1 / 3) - 1)))
    db_per_m = 8.686 * f * f * (
        1.84e-11 * (pr / pressure_kpa) * (T / T0) ** 0.5
        + (T / T0) ** -2.5 * (0.01275 * math.exp(-2239.1 / T) / (fr_o + f * f / fr_o)
                              + 0.1068 * math.exp(-3352.0 / T) / (fr_n + f * f / fr_n)))
    return db_per_m / 8.686


class PolaroidReceiver:
    """Envelope, gain, threshold and ECHO timing of one ranging module."""

    def __init__(self, params, c: float) -> None:
        p = params
        self.p = p
        self.c = c
        self.bin = p.bin_s
        self.n = int(math.ceil(p.max_time_s / self.bin))
        self.t = np.arange(self.n) * self.bin
        tau_r = p.receiver_q / (math.pi * p.frequency_hz)
        pulse = p.pulse_cycles / p.frequency_hz
        tk = np.arange(int(math.ceil((pulse + 8 * tau_r) / self.bin))) * self.bin
        rise = 1 - np.exp(-tk / tau_r)
        tail = (1 - math.exp(-pulse / tau_r)) * np.exp(-(tk - pulse) / tau_r)
        kernel = np.where(tk < pulse, rise, tail)
        self.nfft = 1 << int(math.ceil(math.log2(self.n + len(kernel) + p.recovery_s * 10 / self.bin)))
        self.k_signal = np.fft.fft(kernel, self.nfft)
        # noise: white at the input, through the receiver's one-pole response
        response = np.exp(-tk / tau_r)
        response /= math.sqrt(np.sum(response**2))  # unit output variance for unit input
        # a bank of receiver-noise records (unit rms envelope); each ping takes one at a
        # random shift and phase, which costs far less than filtering fresh noise
        bank = np.random.default_rng(12345)
        white = bank.normal(0.0, 1 / math.sqrt(2), (4, 2, self.nfft))
        k_noise = np.fft.fft(response, self.nfft)
        self.noise_bank = np.fft.ifft(np.fft.fft(white[:, 0] + 1j * white[:, 1], axis=1) * k_noise,
                                      axis=1)[:, : self.n]
        # strong echoes that arrive inside the blanking drive the receiver into saturation;
        # it recovers with its own, slower time constant (the ringing the blanking hides)
        tk_near = np.arange(int(math.ceil((pulse + 10 * p.recovery_s) / self.bin))) * self.bin
        near = np.where(tk_near < pulse, 1 - np.exp(-tk_near / tau_r),
                        (1 - math.exp(-pulse / tau_r)) * np.exp(-(tk_near - pulse) / p.recovery_s))
        self.k_near = np.fft.fft(near, self.nfft)
        step = p.tvg_ramp_s / p.tvg_steps
        self.gain = np.minimum(p.tvg_steps, np.floor(self.t / step) + 1) / p.tvg_steps
        self.first = int(math.ceil(p.blanking_s / self.bin))
        self.threshold = 1.0

    def set_threshold(self, level: float) -> None:
        self.threshold = level

    def _spectrum(self, tau: np.ndarray, amp: np.ndarray) -> np.ndarray:
        """Impulses of the echoes on the grid (split between neighbouring bins), transformed."""
        keep = (tau >= 0) & (tau < self.t[-1]) & (np.abs(amp) > 0)
        tau, amp = tau[keep], amp[keep]
        if not tau.size:
            return np.zeros(self.nfft, complex)
        phasor = amp * np.exp(-2j * math.pi * self.p.frequency_hz * tau)
        pos = tau / self.bin
        i = np.floor(pos).astype(int)
        frac = pos - i
        idx = np.concatenate([i, i + 1])
        w = np.concatenate([phasor * (1 - frac), phasor * frac])
        grid = (np.bincount(idx, w.real, self.nfft) + 1j * np.bincount(idx, w.imag, self.nfft))
        return np.fft.fft(grid)

    def envelope(self, tau: np.ndarray, amp: np.ndarray, rng: np.random.Generator | None = None,
                 ) -> np.ndarray:
        """Received envelope after the gain, on the grid ``self.t`` (noise if ``rng``)."""
        near = tau < self.p.blanking_s
        spec = self._spectrum(tau[~near], amp[~near]) * self.k_signal
        if near.any():
            spec = spec + self._spectrum(tau[near], amp[near]) * self.k_near
        signal = np.fft.ifft(spec)[: self.n]
        if rng is not None and self.p.noise_rms > 0:
            record = self.noise_bank[rng.integers(len(self.noise_bank))]
            shift = int(rng.integers(self.n))
            phase = np.exp(2j * math.pi * rng.random())
            signal = signal + np.roll(record, shift) * phase * self.p.noise_rms * self.threshold
        return np.abs(signal) * self.gain

    def peak_level(self, tau: np.ndarray, amp: np.ndarray) -> float:
        """Largest envelope after the gain, without noise (sets the threshold)."""
        return float(self.envelope(tau, amp).max())

    def detect(self, tau: np.ndarray, amp: np.ndarray, rng: np.random.Generator) -> float | None:
        """Time from INIT to ECHO rising, or None when nothing crosses the threshold."""
        p = self.p
        env = self.envelope(tau, amp, rng)
        above = np.nonzero(env[self.first:] >= self.threshold)[0]
        if above.size == 0:
            return None
        k = self.first + int(above[0])
        if k > self.first:
            y0, y1 = env[k - 1], env[k]
            frac = (self.threshold - y0) / (y1 - y0) if y1 > y0 else 1.0
            crossing = self.t[k - 1] + frac * self.bin
        else:
            crossing = p.blanking_s  # already above when the blanking ends
        echo = crossing + p.processing_delay_s
        return math.ceil(echo * p.clock_hz) / p.clock_hz
