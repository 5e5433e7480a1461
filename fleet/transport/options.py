"""argparse option types shared by the `fleet` commands (sim, run, sweep, paper, netem, the nodes).

Each type raises ``argparse.ArgumentTypeError`` with a message that says what was expected, so
argparse prints ``fleet sim: error: argument --seed: expected an integer in 0..2**63-1, got '-1'``
and exits with code 2: bad input never reaches the numerics. The limits live here and in
`fleet.run.scenario` (the scenario file's own checks use the same numbers).
"""

from __future__ import annotations

import argparse
import math

#: seeds are non-negative 64-bit integers (numpy's SeedSequence takes any, the wire and numba int64)
SEED_MAX = 2**63 - 1
#: the highest rate (plant or control) a run may ask for, Hz (1 us per step)
RATE_MAX_HZ = 1e6


def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _integer(text: str) -> int:
    try:
        return int(str(text).strip(), 10)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def seed_value(text: str) -> int:
    """``--seed``: an integer in 0..2**63-1."""
    x = _integer(text)
    if not 0 <= x <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"expected an integer in 0..2**63-1, got {text!r}")
    return x


def positive_int(text: str) -> int:
    """An integer >= 1 (``--seeds``, ``--jobs``)."""
    x = _integer(text)
    if x < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return x


def nonneg_int(text: str) -> int:
    """An integer >= 0 (``--apply-at-step``)."""
    x = _integer(text)
    if x < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return x


def port_value(text: str) -> int:
    """A TCP port, 1..65535."""
    x = _integer(text)
    if not 1 <= x <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port in 1..65535, got {text!r}")
    return x


def positive_seconds(text: str) -> float:
    """A finite duration > 0 s (``--t-end``, ``--timeout``, ``--start-timeout``)."""
    x = _number(text)
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, got {text!r}")
    return x


def pace_value(text: str) -> float:
    """``--pace``: a finite factor of real time >= 0 (0 = unpaced)."""
    x = _number(text)
    if not (x >= 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0 (times real time), got {text!r}")
    return x


def rate_hz(text: str) -> float:
    """A rate in Hz: finite, > 0 and at most RATE_MAX_HZ (``--control-rate``, ``--telemetry-hz``, ``--rate``)."""
    x = _number(text)
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a finite rate in Hz > 0, got {text!r}")
    if x > RATE_MAX_HZ:
        raise argparse.ArgumentTypeError(f"expected a rate of at most {RATE_MAX_HZ:g} Hz, got {text!r}")
    return x


def run_id(text: str) -> str:
    """``--run``: a run id, [A-Za-z0-9_-]+ (every key lives under fleet/<run>/)."""
    from fleet.transport.keys import validate_run

    try:
        return validate_run(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a run id is letters, digits, '_' and '-' only, got {text!r}") from None
