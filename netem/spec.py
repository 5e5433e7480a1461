"""tc-netem words <-> frozen link specifications.

A *link spec* describes the impairment of one directed link ``i->j`` in the words of
``man tc-netem``::

    delay TIME [JITTER [CORRELATION]]
    distribution {uniform | normal | pareto | paretonormal}
    loss [random] PERCENT [CORRELATION]               (``drop`` is a synonym of ``loss``)
    loss state P13 [P31 [P32 [P23 [P14]]]]
    loss gemodel PERCENT [R [1-H [1-K]]]
    duplicate PERCENT [CORRELATION]
    reorder PERCENT [CORRELATION]  [gap DISTANCE]
    rate RATE [PACKETOVERHEAD [CELLSIZE [CELLOVERHEAD]]]
    fifo        (project extension: jitter never reorders, see ``netem.link``)
    cut         (project extension: the link drops everything until the word is removed)
    clear       (alone, or the empty text: an ideal link)
    acoustic [c SPEED] [freq FREQ] [sl DB] [nl DB] [spread K] [bitrate RATE] [bits N] [range DIST]
             [modulation {bpsk | fsk}] [queue N] [medium {private | shared}]
                (project extension: the underwater acoustic channel, see ``netem.acoustic``;
                 composes with delay, distribution, loss, duplicate, fifo, cut; not with rate, reorder)

Units and spellings (choices of this project, deliberately stricter than tc):

* TIME needs a unit: ``s``/``sec``/``secs``, ``ms``/``msec``/``msecs``, ``us``/``usec``/``usecs``,
  ``ns``/``nsec``/``nsecs`` (case-insensitive). A bare number is refused: tc reads it as
  microseconds, which surprises nearly everyone, so we make the writer say what is meant.
* RATE needs a unit, spelled as tc spells them (case-insensitive, like tc): ``bit``, ``kbit``,
  ``mbit``, ``gbit``, ``tbit`` (SI, powers of 1000), ``kibit``, ``mibit``, ``gibit``, ``tibit``
  (IEC, powers of 1024), and the *byte* rates ``bps``, ``kbps``, ``mbps``, ``gbps``, ``tbps``,
  ``kibps``, ``mibps``, ``gibps``, ``tibps``. Beware, exactly as in tc: ``kbps`` is kiloBYTES
  per second (8000 bit/s), ``kbit`` is kilobits per second.
* PERCENT is a number in [0, 100], with or without ``%``. CORRELATION likewise.
* Keywords are full words (tc also accepts prefixes such as ``del``; we do not).
* An optional argument is recognised, as in tc, by its first character being a digit (or ``.``,
  or ``-`` for the signed rate overheads).
* Refused like tc: ``reorder`` without a ``delay``, ``gap`` without ``reorder``, a keyword given
  twice. Accepted although tc refuses it: ``distribution`` without a jitter (it then has no effect).
* tc words this model does not implement (``limit``, ``corrupt``, ``ecn``, ``slot``, ``seed``)
  are refused with a message saying so.

Acoustic sub-words (each optional, in any order, right after ``acoustic``; defaults in brackets):
``c`` sound speed, unit ``m/s`` [1500m/s]; ``freq`` carrier, ``Hz``/``kHz`` [25kHz]; ``sl`` source
level, ``dB`` re 1 uPa at 1 m [170dB]; ``nl`` noise level in the band, ``dB`` re 1 uPa [50dB];
``spread`` spreading exponent, a bare number in [0, 4] [1.5]; ``bitrate`` the modem's rate, a tc
rate [9600bit]; ``bits`` the acoustic packet's length, an integer >= 1 [256]; ``range`` beyond which
nothing arrives, ``m``/``km`` [2km]; ``modulation`` ``bpsk`` or ``fsk`` [bpsk]; ``queue`` messages
that may wait behind the one being transmitted, an integer >= 0 [1] (more are dropped); ``medium``
``private`` (each link its own channel) or ``shared`` (packets overlapping at one receiver from two
shared-medium links collide: both are lost) [private].

Internally every quantity is in SI units and probabilities are fractions: times in seconds,
rates in bit/s, percentages as probabilities in [0, 1].

Errors raise :class:`SpecError` (a ``ValueError``) whose message quotes the bad word and gives its
1-based position, e.g. ``bad time '10xs' at word 2``.

``format_link_spec`` writes canonical words such that ``parse_link_spec(format_link_spec(s)) == s``
holds exactly (bit for bit on every float): numbers are written with the fewest significant
digits that parse back to the same double, and numbers are parsed exactly (as decimal fractions,
rounded once).

A *fleet* spec (:class:`NetemSpec`) is a default link spec plus per-link overrides, written as
clauses separated by ``;`` or newlines::

    delay 50ms loss 10%                      all links
    *: delay 20ms; 1->2: cut                 default, and an override for 1->2
    1<->2: loss 5%                           both directions 1->2 and 2->1

Vessel ids are 1-based everywhere in this package (the text, the keys of ``NetemSpec.links``
and the arguments of ``NetemSpec.for_link``), as in ``fleet.transport.keys``. An override REPLACES the
default for its link: ``*: delay 20ms; 1->2: loss 5%`` gives 1->2 a loss of 5 % and no delay.
When several clauses name the same link, the last one wins.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from decimal import ROUND_HALF_EVEN, Context, Decimal
from fractions import Fraction
from types import MappingProxyType
from typing import Literal, Union

__all__ = [
    "SpecError",
    "Distribution",
    "DISTRIBUTIONS",
    "RandomLoss",
    "StateLoss",
    "GilbertElliottLoss",
    "LossSpec",
    "AcousticSpec",
    "LinkSpec",
    "NetemSpec",
    "parse_link_spec",
    "format_link_spec",
    "parse_netem_spec",
    "format_netem_spec",
]

Distribution = Literal["uniform", "normal", "pareto", "paretonormal"]
DISTRIBUTIONS: tuple[str, ...] = ("uniform", "normal", "pareto", "paretonormal")


class SpecError(ValueError):
    """A link or fleet spec that cannot be parsed or is inconsistent.

    Attributes:
        word: the offending word (``None`` when the error is not about one word).
        position: its 1-based position among the words of the link spec (``None`` likewise).
        clause: for fleet specs, the 1-based clause number (``None`` for a single link spec).
    """

    def __init__(
        self,
        message: str,
        *,
        word: str | None = None,
        position: int | None = None,
        clause: int | None = None,
    ) -> None:
        super().__init__(message)
        self.word = word
        self.position = position
        self.clause = clause


# --------------------------------------------------------------------------------------------
# numbers


_NUMBER = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_NUMBER_RE = re.compile(rf"^{_NUMBER}$")
_NUMBER_UNIT_RE = re.compile(rf"^({_NUMBER})([A-Za-z]+)$")
_PERCENT_RE = re.compile(rf"^({_NUMBER})%?$")
_INT_RE = re.compile(r"^[0-9]+$")
_SIGNED_INT_RE = re.compile(r"^-?[0-9]+$")

_TIME_UNITS: dict[str, Fraction] = {}
for _names, _factor in (
    (("s", "sec", "secs"), Fraction(1)),
    (("ms", "msec", "msecs"), Fraction(1, 1000)),
    (("us", "usec", "usecs"), Fraction(1, 1000_000)),
    (("ns", "nsec", "nsecs"), Fraction(1, 1000_000_000)),
):
    for _n in _names:
        _TIME_UNITS[_n] = _factor

# tc's rate suffixes (iproute2 tc_util.c), matched case-insensitively like tc does.
_RATE_UNITS: dict[str, Fraction] = {
    "bit": Fraction(1),
    "kibit": Fraction(1024),
    "kbit": Fraction(1000),
    "mibit": Fraction(1024**2),
    "mbit": Fraction(1000**2),
    "gibit": Fraction(1024**3),
    "gbit": Fraction(1000**3),
    "tibit": Fraction(1024**4),
    "tbit": Fraction(1000**4),
    "bps": Fraction(8),
    "kibps": Fraction(8 * 1024),
    "kbps": Fraction(8 * 1000),
    "mibps": Fraction(8 * 1024**2),
    "mbps": Fraction(8 * 1000**2),
    "gibps": Fraction(8 * 1024**3),
    "gbps": Fraction(8 * 1000**3),
    "tibps": Fraction(8 * 1024**4),
    "tbps": Fraction(8 * 1000**4),
}


def _exact(number: str, factor: Fraction) -> float:
    """The double nearest to ``number * factor`` (decimal text, exact arithmetic, one rounding)."""
    return float(Fraction(number) * factor)


def _shortest(x: float, *, exponent: int, factor: Fraction) -> str:
    """Fewest-digit decimal text ``s`` with ``_exact(s, factor) == x``, where ``factor = 10**-exponent``.

    ``x * 10**exponent`` is a dyadic rational, so its exact decimal expansion exists and parses back
    to ``x``; the loop rounds it to 1, 2, ... significant digits and keeps the first that does.
    """
    if x == 0.0:
        return "0"
    exact = Decimal(x).scaleb(exponent, context=_WIDE)  # exact: a double has < 800 digits
    for n in range(1, len(exact.as_tuple().digits) + 1):
        s = _decimal_text(Context(prec=n, rounding=ROUND_HALF_EVEN).plus(exact))
        if _exact(s, factor) == x:
            return s
    return _decimal_text(exact)  # pragma: no cover - the full expansion always round-trips


_WIDE = Context(prec=2000)


def _decimal_text(d: Decimal) -> str:
    d = _WIDE.normalize(d)
    if -6 <= d.adjusted() <= 15:
        s = format(d, "f")
    else:
        s = format(d, "e").replace("E", "e").replace("e+", "e")
    return s


def _format_time(x: float) -> str:
    if x == 0.0:
        return "0ms"
    if x >= 1.0:
        return _shortest(x, exponent=0, factor=Fraction(1)) + "s"
    if x >= 1e-3:
        return _shortest(x, exponent=3, factor=Fraction(1, 1000)) + "ms"
    return _shortest(x, exponent=6, factor=Fraction(1, 1000_000)) + "us"


def _format_percent(p: float) -> str:
    return _shortest(p, exponent=2, factor=Fraction(1, 100)) + "%"


def _format_rate(r: float) -> str:
    for exponent, unit in ((9, "gbit"), (6, "mbit"), (3, "kbit")):
        if r >= 10.0**exponent:
            return _shortest(r, exponent=-exponent, factor=Fraction(10**exponent)) + unit
    return _shortest(r, exponent=0, factor=Fraction(1)) + "bit"


# --------------------------------------------------------------------------------------------
# the specs


def _check_probability(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{owner}.{name}: expected a probability in [0, 1], got {value!r}")
    v = float(value)
    if not (0.0 <= v <= 1.0):
        raise SpecError(f"{owner}.{name}: expected a probability in [0, 1], got {value!r}")
    return v


@dataclass(frozen=True, kw_only=True)
class RandomLoss:
    """``loss random PERCENT [CORRELATION]``: independent (or correlated) Bernoulli loss."""

    probability: float
    """Loss probability of each message, in [0, 1]."""
    correlation: float = 0.0
    """Lag-1 correlation of the underlying uniform draws, in [0, 1] (see ``netem.models``)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _check_probability("loss random", f.name, getattr(self, f.name)))


@dataclass(frozen=True, kw_only=True)
class StateLoss:
    """``loss state P13 [P31 [P32 [P23 [P14]]]]``: tc's 4-state Markov loss model (GI model).

    States: 1 = message delivered in a gap period, 2 = delivered in a burst period,
    3 = lost in a burst period, 4 = isolated loss in a gap period. ``pij`` is the probability of the
    transition from state i to state j at each message. Defaults as tc's: ``p31 = 1 - p13``,
    ``p32 = 0``, ``p23 = 1``, ``p14 = 0`` (which makes it a Bernoulli loss of probability p13).
    """

    p13: float
    """1 -> 3 transition probability, in [0, 1]."""
    p31: float | None = None
    """3 -> 1 transition probability, in [0, 1]; default ``1 - p13``."""
    p32: float = 0.0
    """3 -> 2 transition probability, in [0, 1]."""
    p23: float = 1.0
    """2 -> 3 transition probability, in [0, 1]."""
    p14: float = 0.0
    """1 -> 4 transition probability, in [0, 1]."""

    def __post_init__(self) -> None:
        if self.p31 is None:
            object.__setattr__(self, "p31", 1.0 - _check_probability("loss state", "p13", self.p13))
        for f in fields(self):
            object.__setattr__(self, f.name, _check_probability("loss state", f.name, getattr(self, f.name)))
        if self.p13 + self.p14 > 1.0:
            raise SpecError(f"loss state: p13 + p14 must be <= 100 %, got {self.p13!r} + {self.p14!r}")
        assert self.p31 is not None
        if self.p31 + self.p32 > 1.0:
            raise SpecError(f"loss state: p31 + p32 must be <= 100 %, got {self.p31!r} + {self.p32!r}")


@dataclass(frozen=True, kw_only=True)
class GilbertElliottLoss:
    """``loss gemodel PERCENT [R [1-H [1-K]]]``: the Gilbert-Elliott two-state loss model.

    Good state G, bad state B. Defaults as ``man tc-netem`` states them: ``r = 1 - p``,
    ``1-h = 1``, ``1-k = 0`` (the Bernoulli special case). Note: iproute2's code itself defaults
    ``r`` to 100 %, contrary to its man page; we follow the man page.
    """

    p: float
    """G -> B transition probability per message, in [0, 1]."""
    r: float | None = None
    """B -> G transition probability per message, in [0, 1]; default ``1 - p``."""
    one_minus_h: float = 1.0
    """Loss probability in the bad state (tc's ``1-h``), in [0, 1]."""
    one_minus_k: float = 0.0
    """Loss probability in the good state (tc's ``1-k``), in [0, 1]."""

    def __post_init__(self) -> None:
        if self.r is None:
            object.__setattr__(self, "r", 1.0 - _check_probability("loss gemodel", "p", self.p))
        for f in fields(self):
            object.__setattr__(self, f.name, _check_probability("loss gemodel", f.name, getattr(self, f.name)))


LossSpec = Union[RandomLoss, StateLoss, GilbertElliottLoss]


@dataclass(frozen=True, kw_only=True)
class AcousticSpec:
    """``acoustic ...``: the underwater acoustic channel of a link (physics in ``netem.acoustic``).

    A message's fate follows the TRUE distance d between sender and receiver at its send time:
    lost beyond ``range_m`` or with the packet error rate of the SNR at d; else it arrives
    ``queueing + bits / bitrate + d / c`` after it was sent (plus any tc ``delay``).
    """

    sound_speed_m_s: float = 1500.0
    """Speed of sound c (m/s), > 0 (``c 1500m/s``)."""
    freq_hz: float = 25e3
    """Carrier frequency (Hz), > 0, for Thorp's absorption (``freq 25kHz``)."""
    source_level_db: float = 170.0
    """Source level SL (dB re 1 uPa at 1 m) (``sl 170dB``)."""
    noise_level_db: float = 50.0
    """Noise level NL in the receiver's band (dB re 1 uPa) (``nl 50dB``)."""
    spread: float = 1.5
    """Spreading exponent k in [0, 4]: TL = k 10 log10(d) + alpha d (``spread 1.5``)."""
    bitrate_bit_s: float = 9600.0
    """The modem's bit rate (bit/s), > 0: serialisation takes bits / bitrate (``bitrate 9600bit``)."""
    bits: int = 256
    """Length of the acoustic packet (bits), >= 1, for the packet error and the serialisation (``bits 256``)."""
    range_m: float = 2000.0
    """Nothing arrives beyond this distance (m), > 0 (``range 2km``)."""
    modulation: str = "bpsk"
    """``bpsk`` (coherent) or ``fsk`` (non-coherent binary FSK) (``modulation bpsk``)."""
    queue: int = 1
    """Messages that may wait behind the one in transmission, >= 0; a message finding the queue full
    is dropped (``queue 1``)."""
    medium: str = "private"
    """``private``: the link is its own channel; ``shared``: a packet whose reception at the receiver
    overlaps another shared-medium link's packet (from another sender, within range) collides, and
    both are lost (``medium shared``)."""

    def __post_init__(self) -> None:
        for name, lo, strict in (("sound_speed_m_s", 0.0, True), ("freq_hz", 0.0, True), ("bitrate_bit_s", 0.0, True),
                                 ("range_m", 0.0, True), ("source_level_db", None, False),
                                 ("noise_level_db", None, False), ("spread", 0.0, False)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SpecError(f"acoustic {name}: expected a finite number, got {v!r}")
            if lo is not None and (v <= lo if strict else v < lo):
                raise SpecError(f"acoustic {name}: expected a number {'>' if strict else '>='} {lo:g}, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.spread > 4.0:
            raise SpecError(f"acoustic spread: expected a spreading exponent in [0, 4], got {self.spread!r}")
        for name, lo in (("bits", 1), ("queue", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise SpecError(f"acoustic {name}: expected an integer >= {lo}, got {v!r}")
        if self.modulation not in _MODULATIONS:
            raise SpecError(f"acoustic modulation: expected one of {', '.join(_MODULATIONS)}, got {self.modulation!r}")
        if self.medium not in _MEDIA:
            raise SpecError(f"acoustic medium: expected one of {', '.join(_MEDIA)}, got {self.medium!r}")

    @property
    def serialization_s(self) -> float:
        """Time (s) one packet occupies the transmitter: bits / bitrate."""
        return self.bits / self.bitrate_bit_s


_MODULATIONS = ("bpsk", "fsk")
_MEDIA = ("private", "shared")


@dataclass(frozen=True, kw_only=True)
class LinkSpec:
    """The impairment of one directed link (tc-netem semantics; see ``netem.models``/``netem.link``).

    The default instance is an ideal link: no delay, no loss, no rate limit.
    """

    delay_s: float = 0.0
    """Mean one-way delay (s), >= 0 (``delay TIME``)."""
    jitter_s: float = 0.0
    """Jitter (s), >= 0: the scale of the delay distribution (``delay TIME JITTER``)."""
    delay_correlation: float = 0.0
    """Lag-1 correlation of successive delay draws, in [0, 1]."""
    distribution: Distribution = "uniform"
    """Delay distribution: ``uniform`` (tc's default), ``normal``, ``pareto``, ``paretonormal``."""
    loss: LossSpec | None = None
    """Loss model, or ``None`` for none."""
    duplicate_prob: float = 0.0
    """Probability that a message is duplicated, in [0, 1]."""
    duplicate_correlation: float = 0.0
    """Lag-1 correlation of the duplication draws, in [0, 1]."""
    reorder_prob: float = 0.0
    """Probability that an eligible message skips the delay (is sent at once), in [0, 1]."""
    reorder_correlation: float = 0.0
    """Lag-1 correlation of the reorder draws, in [0, 1]."""
    reorder_gap: int = 1
    """tc's ``gap``: after a reordered message, the next ``gap - 1`` are always delayed; >= 1."""
    rate_bit_s: float | None = None
    """Link rate (bit/s, > 0), or ``None`` for no rate limit."""
    packet_overhead: int = 0
    """Bytes added to (or, if negative, removed from) each message's size for the rate limit."""
    cell_size: int = 0
    """If > 0, the size is rounded up to whole cells of this many bytes (ATM-style), >= 0."""
    cell_overhead: int = 0
    """Bytes added to every cell (may be negative), used only when ``cell_size > 0``."""
    fifo: bool = False
    """Keep FIFO order on this link: a message never overtakes an earlier one because of jitter."""
    cut: bool = False
    """The link is cut: every message sent while this is true is lost."""
    acoustic: AcousticSpec | None = None
    """The underwater acoustic channel (``acoustic ...``), or ``None`` for none."""

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise SpecError(f"{name}: expected a finite time >= 0 (s), got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("delay_correlation", "duplicate_prob", "duplicate_correlation", "reorder_prob", "reorder_correlation"):
            object.__setattr__(self, name, _check_probability("link", name, getattr(self, name)))
        if self.distribution not in DISTRIBUTIONS:
            raise SpecError(f"distribution: expected one of {', '.join(DISTRIBUTIONS)}, got {self.distribution!r}")
        if self.loss is not None and not isinstance(self.loss, (RandomLoss, StateLoss, GilbertElliottLoss)):
            raise SpecError(f"loss: expected RandomLoss, StateLoss, GilbertElliottLoss or None, got {self.loss!r}")
        if isinstance(self.reorder_gap, bool) or not isinstance(self.reorder_gap, int) or self.reorder_gap < 1:
            raise SpecError(f"reorder_gap: expected an integer >= 1, got {self.reorder_gap!r}")
        if self.reorder_prob > 0.0 and self.delay_s == 0.0:
            raise SpecError("reorder: reordering is not possible without some delay (as in tc)")
        if self.rate_bit_s is not None:
            r = self.rate_bit_s
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
                raise SpecError(f"rate_bit_s: expected a finite rate > 0 (bit/s) or None, got {r!r}")
            object.__setattr__(self, "rate_bit_s", float(r))
        for name in ("packet_overhead", "cell_size", "cell_overhead"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise SpecError(f"{name}: expected an integer (bytes), got {v!r}")
        if self.cell_size < 0:
            raise SpecError(f"cell_size: expected an integer >= 0 (bytes), got {self.cell_size!r}")
        if self.rate_bit_s is None and (self.packet_overhead or self.cell_size or self.cell_overhead):
            raise SpecError("packet_overhead, cell_size, cell_overhead: they apply to a rate limit, set rate_bit_s too")
        for name in ("fifo", "cut"):
            if not isinstance(getattr(self, name), bool):
                raise SpecError(f"{name}: expected a bool, got {getattr(self, name)!r}")
        if self.acoustic is not None:
            if not isinstance(self.acoustic, AcousticSpec):
                raise SpecError(f"acoustic: expected an AcousticSpec or None, got {self.acoustic!r}")
            if self.rate_bit_s is not None:
                raise SpecError("rate: an acoustic link's rate is its modem's (acoustic ... bitrate RATE), not tc's rate")
            if self.reorder_prob or self.reorder_correlation or self.reorder_gap != 1:
                raise SpecError("reorder: an acoustic link's arrival order is set by its physics, not by tc's reorder")

    def __str__(self) -> str:
        return format_link_spec(self) or "clear"

    @property
    def is_ideal(self) -> bool:
        """True when the link neither delays, loses, duplicates, reorders nor limits anything."""
        return self == _IDEAL

    def with_cut(self, cut: bool = True) -> "LinkSpec":
        """A copy with the link cut (``cut=True``) or the cut lifted, all else unchanged."""
        return replace(self, cut=cut)


_IDEAL = LinkSpec()
_DEFAULT_ACOUSTIC = AcousticSpec()


# --------------------------------------------------------------------------------------------
# parsing one link


_KEYWORDS = (
    "delay", "latency", "distribution", "loss", "drop", "duplicate", "reorder", "gap", "rate", "fifo", "cut", "clear",
    "acoustic",
)
_ACOUSTIC_WORDS = ("c", "freq", "sl", "nl", "spread", "bitrate", "bits", "range", "modulation", "queue", "medium")
_UNSUPPORTED = {
    "limit": "a queue limit is not modelled (queues are unbounded)",
    "corrupt": "corruption is not modelled (messages are delivered or lost)",
    "ecn": "ECN marking is not modelled",
    "slot": "slotting is not modelled",
    "seed": "links are seeded by the caller (netem.link.link_seed), not by the spec",
}


class _Words:
    def __init__(self, text: str) -> None:
        self.words = text.split()
        self.i = 0

    def peek(self) -> str | None:
        return self.words[self.i] if self.i < len(self.words) else None

    def take(self) -> tuple[str, int]:
        w = self.words[self.i]
        self.i += 1
        return w, self.i  # 1-based position of the word just taken

    def next_is_number(self, *, signed: bool = False) -> bool:
        w = self.peek()
        if w is None or not w:
            return False
        if w[0].isdigit() or w[0] == ".":
            return True
        return signed and len(w) > 1 and w[0] == "-" and (w[1].isdigit() or w[1] == ".")

    def need(self, what: str, after: str, at: int) -> tuple[str, int]:
        if self.peek() is None:
            raise SpecError(f"missing {what} after '{after}' (word {at})", word=after, position=at)
        return self.take()


def _bad(kind: str, word: str, pos: int, hint: str = "") -> SpecError:
    msg = f"bad {kind} '{word}' at word {pos}"
    if hint:
        msg += f" ({hint})"
    return SpecError(msg, word=word, position=pos)


def _time(word: str, pos: int) -> float:
    m = _NUMBER_UNIT_RE.match(word)
    if m is None or m.group(2).lower() not in _TIME_UNITS:
        hint = "a time needs a unit: s, ms or us, e.g. '10ms'" if _NUMBER_RE.match(word) else "expected e.g. '10ms', '1.5s' or '200us'"
        raise _bad("time", word, pos, hint)
    v = _exact(m.group(1), _TIME_UNITS[m.group(2).lower()])
    if not math.isfinite(v):
        raise _bad("time", word, pos, "too large")
    return v


def _percent(word: str, pos: int, kind: str = "percentage") -> float:
    m = _PERCENT_RE.match(word)
    if m is None:
        raise _bad(kind, word, pos, "expected a number in [0, 100], optionally followed by '%'")
    v = _exact(m.group(1), Fraction(1, 100))
    if not (0.0 <= v <= 1.0):
        raise _bad(kind, word, pos, "must be between 0 and 100 %")
    return v


def _rate(word: str, pos: int) -> float:
    m = _NUMBER_UNIT_RE.match(word)
    if m is None or m.group(2).lower() not in _RATE_UNITS:
        hint = (
            "a rate needs a unit, e.g. '1mbit' (bits) or '125kbps' (BYTES per second, as in tc)"
            if _NUMBER_RE.match(word)
            else "expected e.g. '1mbit', '250kbit' or '125kbps'"
        )
        raise _bad("rate", word, pos, hint)
    v = _exact(m.group(1), _RATE_UNITS[m.group(2).lower()])
    if not math.isfinite(v) or v <= 0.0:
        raise _bad("rate", word, pos, "must be > 0 and finite")
    return v


def _int(word: str, pos: int, kind: str, *, signed: bool = False, minimum: int | None = None) -> int:
    if not (_SIGNED_INT_RE if signed else _INT_RE).match(word):
        raise _bad(kind, word, pos, "expected an integer")
    v = int(word)
    if minimum is not None and v < minimum:
        raise _bad(kind, word, pos, f"must be >= {minimum}")
    return v


def parse_link_spec(text: str) -> LinkSpec:
    """Parse tc-netem words (see the module docstring) into a :class:`LinkSpec`.

    Args:
        text: the words, e.g. ``"delay 50ms 10ms 25% distribution normal loss 1%"``; empty or
            ``"clear"`` for an ideal link.

    Returns:
        The link spec (times in s, rates in bit/s, percentages as probabilities).

    Raises:
        SpecError: naming the bad word and its 1-based position.
    """
    if not isinstance(text, str):
        raise SpecError(f"a link spec is text, got {type(text).__name__}")
    w = _Words(text)
    if not w.words:
        return LinkSpec()
    seen: dict[str, int] = {}
    kw: dict[str, object] = {}
    reorder_pos = gap_pos = 0
    while w.peek() is not None:
        word, pos = w.take()
        key = word.lower()
        key = {"latency": "delay", "drop": "loss"}.get(key, key)
        if key in _UNSUPPORTED:
            raise SpecError(f"unsupported tc-netem word '{word}' at word {pos}: {_UNSUPPORTED[key]}", word=word, position=pos)
        if key not in _KEYWORDS:
            raise SpecError(
                f"unknown word '{word}' at word {pos} (expected one of: delay, distribution, loss, duplicate, "
                "reorder, gap, rate, fifo, cut, clear, acoustic)",
                word=word,
                position=pos,
            )
        if key in seen:
            raise SpecError(f"'{word}' at word {pos} given twice (first at word {seen[key]})", word=word, position=pos)
        seen[key] = pos
        if key == "clear":
            if len(w.words) != 1:
                raise SpecError(f"'clear' must be the only word (found at word {pos} of {len(w.words)})", word=word, position=pos)
            return LinkSpec()
        if key == "cut":
            kw["cut"] = True
        elif key == "acoustic":
            kw["acoustic"] = _parse_acoustic(w, word, pos)
        elif key == "fifo":
            kw["fifo"] = True
        elif key == "delay":
            kw["delay_s"] = _time(*w.need("time", word, pos))
            if w.next_is_number():
                kw["jitter_s"] = _time(*w.take())
                if w.next_is_number():
                    kw["delay_correlation"] = _percent(*w.take(), kind="correlation")
        elif key == "distribution":
            name, npos = w.need("distribution name", word, pos)
            if name.lower() not in DISTRIBUTIONS:
                raise _bad("distribution", name, npos, f"expected one of {', '.join(DISTRIBUTIONS)}")
            kw["distribution"] = name.lower()
        elif key == "loss":
            kw["loss"] = _parse_loss(w, word, pos)
        elif key == "duplicate":
            kw["duplicate_prob"] = _percent(*w.need("percentage", word, pos))
            if w.next_is_number():
                kw["duplicate_correlation"] = _percent(*w.take(), kind="correlation")
        elif key == "reorder":
            reorder_pos = pos
            kw["reorder_prob"] = _percent(*w.need("percentage", word, pos))
            if w.next_is_number():
                kw["reorder_correlation"] = _percent(*w.take(), kind="correlation")
        elif key == "gap":
            gap_pos = pos
            kw["reorder_gap"] = _int(*w.need("distance", word, pos), "gap", minimum=1)
        elif key == "rate":
            kw["rate_bit_s"] = _rate(*w.need("rate", word, pos))
            if w.next_is_number(signed=True):
                kw["packet_overhead"] = _int(*w.take(), "packet overhead", signed=True)
                if w.next_is_number():
                    kw["cell_size"] = _int(*w.take(), "cell size")
                    if w.next_is_number(signed=True):
                        kw["cell_overhead"] = _int(*w.take(), "cell overhead", signed=True)
    if "reorder" in seen and kw.get("reorder_prob", 0.0) > 0.0 and kw.get("delay_s", 0.0) == 0.0:
        raise SpecError(
            f"'reorder' at word {reorder_pos} needs a delay: reordering sends some messages ahead of delayed ones (as in tc)",
            word="reorder",
            position=reorder_pos,
        )
    if "acoustic" in seen:
        for other in ("rate", "reorder"):
            if other in seen:
                what = ("an acoustic link's rate is its modem's: use 'acoustic ... bitrate RATE'" if other == "rate"
                        else "an acoustic link's arrival order is set by its physics")
                raise SpecError(f"'{other}' at word {seen[other]} cannot be combined with 'acoustic' (word "
                                f"{seen['acoustic']}): {what}", word=other, position=seen[other])
    if "gap" in seen and "reorder" not in seen:
        raise SpecError(f"'gap' at word {gap_pos} given without 'reorder' (as in tc)", word="gap", position=gap_pos)
    try:
        return LinkSpec(**kw)  # type: ignore[arg-type]
    except SpecError as e:  # e.g. p13 + p14 > 100 %: point at the loss keyword
        pos = seen.get("loss")
        raise SpecError(f"{e} (at word {pos})" if pos else str(e), word="loss" if pos else None, position=pos) from None


def _parse_loss(w: _Words, word: str, pos: int) -> LossSpec:
    model, mpos = w.need("loss model or percentage", word, pos)
    m = model.lower()
    if model[0].isdigit() or model[0] == ".":
        p = _percent(model, mpos)
        c = _percent(*w.take(), kind="correlation") if w.next_is_number() else 0.0
        return RandomLoss(probability=p, correlation=c)
    if m == "random":
        p = _percent(*w.need("percentage", model, mpos))
        c = _percent(*w.take(), kind="correlation") if w.next_is_number() else 0.0
        return RandomLoss(probability=p, correlation=c)
    if m == "state":
        args = [_percent(*w.need("percentage", model, mpos))]
        while len(args) < 5 and w.next_is_number():
            args.append(_percent(*w.take()))
        names = ("p13", "p31", "p32", "p23", "p14")
        try:
            return StateLoss(**dict(zip(names, args)))
        except SpecError as e:
            raise SpecError(f"{e} (loss state at word {mpos})", word=model, position=mpos) from None
    if m == "gemodel":
        args = [_percent(*w.need("percentage", model, mpos))]
        while len(args) < 4 and w.next_is_number():
            args.append(_percent(*w.take()))
        names = ("p", "r", "one_minus_h", "one_minus_k")
        return GilbertElliottLoss(**dict(zip(names, args)))
    raise _bad("loss model", model, mpos, "expected a percentage, 'random', 'state' or 'gemodel'")


_SPEED_RE = re.compile(rf"^({_NUMBER})(m/s)$", re.IGNORECASE)
_SIGNED_NUMBER_UNIT_RE = re.compile(rf"^(-?{_NUMBER})([A-Za-z]+)$")
_FREQ_UNITS = {"hz": Fraction(1), "khz": Fraction(1000)}
_DIST_UNITS = {"m": Fraction(1), "km": Fraction(1000)}


def _unit_number(word: str, pos: int, kind: str, units: dict[str, Fraction], example: str, *, signed: bool = False) -> float:
    m = (_SIGNED_NUMBER_UNIT_RE if signed else _NUMBER_UNIT_RE).match(word)
    if m is None or m.group(2).lower() not in units:
        names = ", ".join(units)
        hint = f"needs a unit ({names}), e.g. '{example}'" if _NUMBER_RE.match(word.lstrip("-")) else f"expected e.g. '{example}' ({names})"
        raise _bad(kind, word, pos, hint)
    v = _exact(m.group(1), units[m.group(2).lower()])
    if not math.isfinite(v):
        raise _bad(kind, word, pos, "too large")
    return v


def _parse_acoustic(w: _Words, word: str, pos: int) -> AcousticSpec:
    """The sub-words after ``acoustic`` (each optional, once)."""
    kw: dict[str, object] = {}
    seen: dict[str, int] = {}
    while (nxt := w.peek()) is not None and nxt.lower() in _ACOUSTIC_WORDS:
        sub, spos = w.take()
        key = sub.lower()
        if key in seen:
            raise SpecError(f"'{sub}' at word {spos} given twice in 'acoustic' (first at word {seen[key]})", word=sub, position=spos)
        seen[key] = spos
        arg, apos = w.need({"c": "speed", "freq": "frequency", "sl": "level", "nl": "level", "spread": "exponent",
                            "bitrate": "rate", "bits": "bit count", "range": "distance", "modulation": "modulation",
                            "queue": "queue length", "medium": "medium"}[key], sub, spos)
        if key == "c":
            m = _SPEED_RE.match(arg)
            if m is None:
                raise _bad("sound speed", arg, apos, "expected e.g. '1500m/s'")
            v = _exact(m.group(1), Fraction(1))
            if not (math.isfinite(v) and v > 0.0):
                raise _bad("sound speed", arg, apos, "must be > 0 and finite")
            kw["sound_speed_m_s"] = v
        elif key == "freq":
            v = _unit_number(arg, apos, "frequency", _FREQ_UNITS, "25kHz")
            if v <= 0.0:
                raise _bad("frequency", arg, apos, "must be > 0")
            kw["freq_hz"] = v
        elif key in ("sl", "nl"):
            kw["source_level_db" if key == "sl" else "noise_level_db"] = _unit_number(
                arg, apos, "source level" if key == "sl" else "noise level", {"db": Fraction(1)}, "170dB", signed=True)
        elif key == "spread":
            if not _NUMBER_RE.match(arg):
                raise _bad("spreading exponent", arg, apos, "expected a number in [0, 4], e.g. '1.5'")
            v = _exact(arg, Fraction(1))
            if v > 4.0:
                raise _bad("spreading exponent", arg, apos, "must be in [0, 4] (1 cylindrical, 2 spherical)")
            kw["spread"] = v
        elif key == "bitrate":
            kw["bitrate_bit_s"] = _rate(arg, apos)
        elif key == "bits":
            kw["bits"] = _int(arg, apos, "packet length (bits)", minimum=1)
        elif key == "range":
            v = _unit_number(arg, apos, "range", _DIST_UNITS, "2km")
            if v <= 0.0:
                raise _bad("range", arg, apos, "must be > 0")
            kw["range_m"] = v
        elif key == "modulation":
            if arg.lower() not in _MODULATIONS:
                raise _bad("modulation", arg, apos, f"expected one of {', '.join(_MODULATIONS)}")
            kw["modulation"] = arg.lower()
        elif key == "medium":
            if arg.lower() not in _MEDIA:
                raise _bad("medium", arg, apos, f"expected one of {', '.join(_MEDIA)}")
            kw["medium"] = arg.lower()
        else:  # queue
            kw["queue"] = _int(arg, apos, "queue length", minimum=0)
    try:
        return AcousticSpec(**kw)  # type: ignore[arg-type]
    except SpecError as e:  # pragma: no cover - every sub-word is checked above
        raise SpecError(f"{e} (acoustic at word {pos})", word=word, position=pos) from None


def _format_acoustic(a: AcousticSpec) -> list[str]:
    d = _DEFAULT_ACOUSTIC
    out = ["acoustic"]
    if a.sound_speed_m_s != d.sound_speed_m_s:
        out += ["c", _shortest(a.sound_speed_m_s, exponent=0, factor=Fraction(1)) + "m/s"]
    if a.freq_hz != d.freq_hz:
        f = a.freq_hz
        out += ["freq", _shortest(f, exponent=-3, factor=Fraction(1000)) + "kHz" if f >= 1000.0
                else _shortest(f, exponent=0, factor=Fraction(1)) + "Hz"]
    if a.source_level_db != d.source_level_db:
        out += ["sl", _shortest(a.source_level_db, exponent=0, factor=Fraction(1)) + "dB"]
    if a.noise_level_db != d.noise_level_db:
        out += ["nl", _shortest(a.noise_level_db, exponent=0, factor=Fraction(1)) + "dB"]
    if a.spread != d.spread:
        out += ["spread", _shortest(a.spread, exponent=0, factor=Fraction(1))]
    if a.bitrate_bit_s != d.bitrate_bit_s:
        out += ["bitrate", _format_rate(a.bitrate_bit_s)]
    if a.bits != d.bits:
        out += ["bits", str(a.bits)]
    if a.range_m != d.range_m:
        r = a.range_m
        out += ["range", _shortest(r, exponent=-3, factor=Fraction(1000)) + "km" if r >= 1000.0
                else _shortest(r, exponent=0, factor=Fraction(1)) + "m"]
    if a.modulation != d.modulation:
        out += ["modulation", a.modulation]
    if a.queue != d.queue:
        out += ["queue", str(a.queue)]
    if a.medium != d.medium:
        out += ["medium", a.medium]
    return out


# --------------------------------------------------------------------------------------------
# formatting one link


def format_link_spec(spec: LinkSpec) -> str:
    """Canonical tc-netem words for ``spec``; ``parse_link_spec`` of the result equals ``spec``.

    Args:
        spec: the link spec.

    Returns:
        The words; the empty string for an ideal link.
    """
    out: list[str] = _format_acoustic(spec.acoustic) if spec.acoustic is not None else []
    if spec.delay_s or spec.jitter_s or spec.delay_correlation:
        out += ["delay", _format_time(spec.delay_s)]
        if spec.jitter_s or spec.delay_correlation:
            out.append(_format_time(spec.jitter_s))
            if spec.delay_correlation:
                out.append(_format_percent(spec.delay_correlation))
    if spec.distribution != "uniform":
        out += ["distribution", spec.distribution]
    loss = spec.loss
    if isinstance(loss, RandomLoss):
        out += ["loss", "random", _format_percent(loss.probability)]
        if loss.correlation:
            out.append(_format_percent(loss.correlation))
    elif isinstance(loss, StateLoss):
        vals = [loss.p13, loss.p31, loss.p32, loss.p23, loss.p14]
        defaults = [None, 1.0 - loss.p13, 0.0, 1.0, 0.0]
        while len(vals) > 1 and vals[-1] == defaults[len(vals) - 1]:
            vals.pop()
        out += ["loss", "state"] + [_format_percent(v) for v in vals]  # type: ignore[arg-type]
    elif isinstance(loss, GilbertElliottLoss):
        vals = [loss.p, loss.r, loss.one_minus_h, loss.one_minus_k]
        defaults = [None, 1.0 - loss.p, 1.0, 0.0]
        while len(vals) > 1 and vals[-1] == defaults[len(vals) - 1]:
            vals.pop()
        out += ["loss", "gemodel"] + [_format_percent(v) for v in vals]  # type: ignore[arg-type]
    if spec.duplicate_prob or spec.duplicate_correlation:
        out += ["duplicate", _format_percent(spec.duplicate_prob)]
        if spec.duplicate_correlation:
            out.append(_format_percent(spec.duplicate_correlation))
    if spec.reorder_prob or spec.reorder_correlation or spec.reorder_gap != 1:
        out += ["reorder", _format_percent(spec.reorder_prob)]
        if spec.reorder_correlation:
            out.append(_format_percent(spec.reorder_correlation))
        if spec.reorder_gap != 1:
            out += ["gap", str(spec.reorder_gap)]
    if spec.rate_bit_s is not None:
        out += ["rate", _format_rate(spec.rate_bit_s)]
        if spec.packet_overhead or spec.cell_size or spec.cell_overhead:
            out.append(str(spec.packet_overhead))
            if spec.cell_size or spec.cell_overhead:
                out.append(str(spec.cell_size))
                if spec.cell_overhead:
                    out.append(str(spec.cell_overhead))
    if spec.fifo:
        out.append("fifo")
    if spec.cut:
        out.append("cut")
    return " ".join(out)


# --------------------------------------------------------------------------------------------
# fleet-level specs


LinkKey = tuple[int, int]


@dataclass(frozen=True, kw_only=True)
class NetemSpec:
    """The impairment of every directed link of a fleet: a default and per-link overrides.

    An override REPLACES the default for its link (it is not merged with it). Vessel ids are
    1-based, ``links[(i, j)]`` being the link from vessel i to vessel j.
    """

    default: LinkSpec = field(default_factory=LinkSpec)
    """The spec of every link without an override."""
    links: Mapping[LinkKey, LinkSpec] = field(default_factory=dict)
    """Overrides ``{(src, dst): spec}`` (read-only mapping), 1-based ids, ``src != dst``."""

    def __post_init__(self) -> None:
        if not isinstance(self.default, LinkSpec):
            raise SpecError(f"default: expected a LinkSpec, got {self.default!r}")
        links: dict[LinkKey, LinkSpec] = {}
        for key, spec in dict(self.links).items():
            if (
                not isinstance(key, tuple)
                or len(key) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in key)
            ):
                raise SpecError(f"links: keys are (src, dst) pairs of vessel ids, got {key!r}")
            src, dst = key
            _check_ids(src, dst, where=f"links[{key!r}]")
            if not isinstance(spec, LinkSpec):
                raise SpecError(f"links[{key!r}]: expected a LinkSpec, got {spec!r}")
            links[(src, dst)] = spec
        object.__setattr__(self, "links", MappingProxyType(dict(sorted(links.items()))))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, NetemSpec):
            return NotImplemented
        return self.default == other.default and dict(self.links) == dict(other.links)

    def __hash__(self) -> int:
        return hash((self.default, tuple(self.links.items())))

    def for_link(self, *, src: int, dst: int) -> LinkSpec:
        """The spec of link ``src -> dst`` (1-based ids): its override if any, else the default."""
        return self.links.get((src, dst), self.default)

    def check_vessels(self, *, n_vessels: int) -> None:
        """Raise :class:`SpecError` if an override names a vessel outside ``1..n_vessels``."""
        for src, dst in self.links:
            if src > n_vessels or dst > n_vessels:
                raise SpecError(f"link {src}->{dst}: vessel ids must be in 1..{n_vessels}")

    @classmethod
    def from_toml_dict(cls, d: Mapping[str, object], *, where: str = "netem") -> "NetemSpec":
        """Build from a scenario's ``[netem]`` table.

        Example::

            [netem]
            default = "delay 10ms"
            [netem.links]
            "2->3" = "loss 5%"
            "1<->2" = "cut"

        Args:
            d: the table, with optional keys ``default`` (link-spec text) and ``links``
                (a table from ``"i->j"`` or ``"i<->j"`` to link-spec text).
            where: the table's name, used in error messages.

        Raises:
            SpecError: naming the field, e.g. ``netem.links."2->3": bad time '10xs' at word 2``.
        """
        if not isinstance(d, Mapping):
            raise SpecError(f"{where}: expected a table, got {type(d).__name__}")
        unknown = [k for k in d if k not in ("default", "links")]
        if unknown:
            raise SpecError(f"{where}.{unknown[0]}: unknown field (expected 'default' and/or 'links')")
        default_text = d.get("default", "")
        if not isinstance(default_text, str):
            raise SpecError(f"{where}.default: expected a string of tc-netem words, got {type(default_text).__name__}")
        try:
            default = parse_link_spec(default_text)
        except SpecError as e:
            raise SpecError(f"{where}.default: {e}", word=e.word, position=e.position) from None
        table = d.get("links", {})
        if not isinstance(table, Mapping):
            raise SpecError(f"{where}.links: expected a table of \"i->j\" = \"words\", got {type(table).__name__}")
        links: dict[LinkKey, LinkSpec] = {}
        for key, text in table.items():
            field_name = f'{where}.links."{key}"'
            if not isinstance(key, str):
                raise SpecError(f"{field_name}: a link is written \"i->j\" or \"i<->j\"")
            try:
                pairs = _parse_selector(key.strip(), allow_star=False)
            except SpecError as e:
                raise SpecError(f"{field_name}: {e}") from None
            if pairs is None:
                raise SpecError(f"{field_name}: a link is written \"i->j\" or \"i<->j\" with 1-based vessel ids")
            if not isinstance(text, str):
                raise SpecError(f"{field_name}: expected a string of tc-netem words, got {type(text).__name__}")
            try:
                spec = parse_link_spec(text)
            except SpecError as e:
                raise SpecError(f"{field_name}: {e}", word=e.word, position=e.position) from None
            for p in pairs:
                links[p] = spec
        return cls(default=default, links=links)

    def to_toml_dict(self) -> dict[str, object]:
        """The inverse of :meth:`from_toml_dict` (one ``"i->j"`` entry per override)."""
        return {
            "default": format_link_spec(self.default),
            "links": {f"{i}->{j}": format_link_spec(s) for (i, j), s in self.links.items()},
        }


def _check_ids(src: int, dst: int, *, where: str) -> None:
    if src < 1 or dst < 1:
        raise SpecError(f"{where}: vessel ids are 1-based, got {src}->{dst}")
    if src == dst:
        raise SpecError(f"{where}: a link joins two different vessels, got {src}->{dst}")


_SELECTOR_RE = re.compile(r"^([0-9]+)\s*(<->|->)\s*([0-9]+)$")


def _parse_selector(sel: str, *, allow_star: bool) -> list[LinkKey] | None:
    """``[]`` for ``*`` (the default), the pairs for ``i->j`` / ``i<->j``, ``None`` if malformed."""
    if allow_star and sel == "*":
        return []
    m = _SELECTOR_RE.match(sel)
    if m is None:
        return None
    i, arrow, j = int(m.group(1)), m.group(2), int(m.group(3))
    _check_ids(i, j, where=f"link '{sel}'")
    return [(i, j), (j, i)] if arrow == "<->" else [(i, j)]


def parse_netem_spec(text: str) -> NetemSpec:
    """Parse a fleet spec: words for all links, or clauses ``SELECTOR: words`` separated by ``;``/newlines.

    SELECTOR is ``*`` (the default for every link), ``i->j`` or ``i<->j`` (1-based vessel ids).
    A clause without a selector sets the default, like ``*:``. Overrides replace the default for
    their link; of several clauses naming one link the last wins; the default may be set once.

    Args:
        text: e.g. ``"*: delay 20ms; 1->2: cut"``.

    Returns:
        The fleet spec.

    Raises:
        SpecError: naming the clause (1-based), the bad word and its position within the clause's words.
    """
    if not isinstance(text, str):
        raise SpecError(f"a netem spec is text, got {type(text).__name__}")
    default: LinkSpec | None = None
    default_clause = 0
    links: dict[LinkKey, LinkSpec] = {}
    clauses = [c.strip() for c in re.split(r"[;\n]", text)]
    number = 0
    for clause in clauses:
        if not clause:
            continue
        number += 1
        sel, words = None, clause
        head, colon, rest = clause.partition(":")
        if colon:
            sel, words = head.strip(), rest
            pairs = _parse_selector_in_clause(sel, number, clause)
        else:
            pairs = []
        try:
            spec = parse_link_spec(words)
        except SpecError as e:
            raise SpecError(f"clause {number} '{clause}': {e}", word=e.word, position=e.position, clause=number) from None
        if pairs:
            for p in pairs:
                links[p] = spec
        else:
            if default is not None:
                raise SpecError(
                    f"clause {number} '{clause}': the default (all links) is already set by clause {default_clause}",
                    clause=number,
                )
            default, default_clause = spec, number
    return NetemSpec(default=default if default is not None else LinkSpec(), links=links)


def _parse_selector_in_clause(sel: str, number: int, clause: str) -> list[LinkKey]:
    try:
        pairs = _parse_selector(sel, allow_star=True)
    except SpecError as e:
        raise SpecError(f"clause {number} '{clause}': {e}", word=sel, clause=number) from None
    if pairs is None:
        raise SpecError(
            f"clause {number} '{clause}': bad link '{sel}' (expected '*', 'i->j' or 'i<->j' with 1-based vessel ids)",
            word=sel,
            clause=number,
        )
    return pairs


def format_netem_spec(spec: NetemSpec) -> str:
    """Canonical text of a fleet spec; ``parse_netem_spec`` of the result equals ``spec``.

    The default comes first as ``*: words`` (``clear`` for an ideal link), then one clause per
    override in (src, dst) order, separated by ``"; "``.
    """
    parts = [f"*: {format_link_spec(spec.default) or 'clear'}"]
    parts += [f"{i}->{j}: {format_link_spec(s) or 'clear'}" for (i, j), s in spec.links.items()]
    return "; ".join(parts)
