"""The underwater acoustic channel's physics: absorption, transmission loss, SNR, bit and packet errors.

Pure, compiled (numba ``@njit``), no I/O, no clock. The link pipeline (``netem.link.Link``) calls
:func:`packet_error_rate` once per message on an ``acoustic`` link, in the single-process engine and
in the netem node alike, so both paths share this one implementation (and agree bit for bit).

The model (units: distance in m, frequency in kHz for Thorp, levels in dB):

* Thorp's absorption (Thorp 1967, as written by Stojanovic 2007 and the textbooks; f in kHz,
  alpha in dB/km, valid above a few hundred Hz)::

      alpha(f) = 0.11 f^2 / (1 + f^2) + 44 f^2 / (4100 + f^2) + 2.75e-4 f^2 + 0.003

* Transmission loss at range d (m), re 1 m::

      TL(d) = spread * 10 log10(d) + alpha(f) * d / 1000        (d clamped to >= 1 m)

  ``spread`` is the spreading exponent: 1 cylindrical, 2 spherical, 1.5 "practical".
* SNR (dB) = SL - TL - NL, SL the source level (dB re 1 uPa at 1 m), NL the noise level in the
  receiver's band (dB re 1 uPa).
* Convention for the bit energy: the SNR is taken as Eb/N0, i.e. the receiver's noise bandwidth
  equals the bit rate (B = R). (For another bandwidth, add 10 log10(B/R) to NL.)
* Bit error rate from gamma = Eb/N0 (linear): BPSK (coherent) ``0.5 erfc(sqrt(gamma))``;
  non-coherent binary FSK ``0.5 exp(-gamma / 2)``.
* Packet error rate of a packet of ``bits`` bits with independent bit errors (no coding):
  ``PER = 1 - (1 - BER)^bits``; beyond ``range_m`` the packet is lost (PER = 1).
"""

from __future__ import annotations

from fleet import _numba_cache as _numba_cache  # noqa: F401  (before numba is imported)

import math
from typing import TYPE_CHECKING

from fleet._numba_cache import njit

if TYPE_CHECKING:
    from .spec import AcousticSpec

__all__ = [
    "MODULATIONS",
    "MODULATION_CODE",
    "thorp_db_per_km",
    "transmission_loss_db",
    "snr_db",
    "bit_error_rate",
    "packet_error_rate",
    "link_budget",
]

MODULATIONS: tuple[str, ...] = ("bpsk", "fsk")
"""Modulations: coherent BPSK, non-coherent binary FSK."""
MODULATION_CODE: dict[str, int] = {"bpsk": 0, "fsk": 1}
"""The integer the compiled functions take for each modulation."""


@njit(cache=True)
def thorp_db_per_km(f_khz: float) -> float:
    """Thorp's absorption coefficient alpha(f) (dB/km) at frequency ``f_khz`` (kHz)."""
    f2 = f_khz * f_khz
    return 0.11 * f2 / (1.0 + f2) + 44.0 * f2 / (4100.0 + f2) + 2.75e-4 * f2 + 0.003


@njit(cache=True)
def transmission_loss_db(distance_m: float, spread: float, alpha_db_km: float) -> float:
    """TL (dB re 1 m) = spread * 10 log10(d) + alpha * d / 1000, d (m) clamped to >= 1 m."""
    d = distance_m if distance_m > 1.0 else 1.0
    return spread * 10.0 * math.log10(d) + alpha_db_km * d * 1e-3


@njit(cache=True)
def snr_db(distance_m: float, spread: float, alpha_db_km: float, source_level_db: float, noise_level_db: float) -> float:
    """SNR (dB) = SL - TL(d) - NL at ``distance_m`` (m); SL, NL in dB re 1 uPa."""
    return source_level_db - transmission_loss_db(distance_m, spread, alpha_db_km) - noise_level_db


@njit(cache=True)
def bit_error_rate(snr: float, modulation: int) -> float:
    """BER for an SNR ``snr`` (dB) taken as Eb/N0: 0 = BPSK ``0.5 erfc(sqrt(g))``, 1 = BFSK ``0.5 exp(-g/2)``."""
    g = 10.0 ** (snr / 10.0)
    if modulation == 0:
        return 0.5 * math.erfc(math.sqrt(g))
    return 0.5 * math.exp(-0.5 * g)


@njit(cache=True)
def packet_error_rate(
    distance_m: float,
    spread: float,
    alpha_db_km: float,
    source_level_db: float,
    noise_level_db: float,
    bits: int,
    modulation: int,
    range_m: float,
) -> float:
    """P(packet lost) at ``distance_m`` (m): 1 beyond ``range_m`` (m), else ``1 - (1 - BER)^bits``.

    ``(1 - BER)^bits`` is computed as ``exp(bits * log1p(-BER))`` (accurate for tiny BER).
    """
    if not distance_m <= range_m:  # also catches NaN
        return 1.0
    ber = bit_error_rate(snr_db(distance_m, spread, alpha_db_km, source_level_db, noise_level_db), modulation)
    if ber >= 1.0:
        return 1.0
    return -math.expm1(bits * math.log1p(-ber))


def link_budget(*, spec: "AcousticSpec", distance_m: float) -> tuple[float, float]:
    """(SNR in dB, delivery probability 1 - PER) of an acoustic link ``spec`` at ``distance_m`` (m).

    The same compiled functions the link uses; for displays (the viewer's edge colours).
    """
    alpha = thorp_db_per_km(spec.freq_hz * 1e-3)
    snr = snr_db(distance_m, spec.spread, alpha, spec.source_level_db, spec.noise_level_db)
    per = packet_error_rate(distance_m, spec.spread, alpha, spec.source_level_db, spec.noise_level_db, spec.bits,
                            MODULATION_CODE[spec.modulation], spec.range_m)
    return float(snr), 1.0 - float(per)
