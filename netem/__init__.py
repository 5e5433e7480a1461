"""Link impairment models with Linux tc-netem semantics: pure, seeded, time passed in.

* :mod:`netem.spec`: tc-netem words <-> :class:`LinkSpec`; fleet-level :class:`NetemSpec`.
* :mod:`netem.models`: the random pieces (correlation, delay distributions, loss models, reorder, rate).
* :mod:`netem.acoustic`: the underwater acoustic channel's physics (Thorp, TL, SNR, BER, PER), compiled.
* :mod:`netem.link`: :class:`Link`, one directed link: ``send``/``deliver`` with time in seconds.

Nothing in these modules does I/O, imports zenoh or reads the wall clock.
"""

from .link import STATS_WINDOW, Delivery, Link, LinkStats, link_seed
from .spec import (
    DISTRIBUTIONS,
    AcousticSpec,
    GilbertElliottLoss,
    LinkSpec,
    LossSpec,
    NetemSpec,
    RandomLoss,
    SpecError,
    StateLoss,
    format_link_spec,
    format_netem_spec,
    parse_link_spec,
    parse_netem_spec,
)

__all__ = [
    "AcousticSpec",
    "DISTRIBUTIONS",
    "Delivery",
    "GilbertElliottLoss",
    "Link",
    "LinkSpec",
    "LinkStats",
    "LossSpec",
    "NetemSpec",
    "RandomLoss",
    "STATS_WINDOW",
    "SpecError",
    "StateLoss",
    "format_link_spec",
    "format_netem_spec",
    "link_seed",
    "parse_link_spec",
    "parse_netem_spec",
]
