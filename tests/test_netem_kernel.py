"""The compiled link kernel (`netem.kernel.LinkKernel`) equals the pure-Python `netem.link.Link` bit for bit.

Same spec, same seed, one message per sample at t = k h: every copy's arrival time, every loss and
duplicate, the loss model's state, through live spec changes (the Python model is the reference).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from netem.kernel import DROP_DUP, DROP_ORIG, DUP_MADE, LinkKernel, loss_state_name
from netem.link import Link, link_seed
from netem.spec import parse_link_spec

H = 0.001

SPECS = [
    "",
    "delay 50ms",
    "delay 50ms loss 10%",
    "delay 30ms 10ms",
    "delay 30ms 10ms 40% distribution normal",
    "delay 30ms 20ms distribution pareto",
    "delay 30ms 20ms 25% distribution paretonormal",
    "delay 5ms 4ms loss 20% 60%",
    "loss gemodel 2% 30% 90% 1%",
    "loss state 5% 40% 10% 80% 1%",
    "delay 10ms 5ms duplicate 20% loss 15%",
    "delay 10ms 5ms duplicate 20% 30% loss 15% 50%",
    "delay 10ms 5ms duplicate 30% loss gemodel 5% 20% 80% 2%",
    "delay 20ms reorder 25% 50% gap 3",
    "delay 20ms 10ms reorder 25% duplicate 10% loss 5%",
    "delay 2ms rate 64kbit",
    "delay 1ms 1ms rate 200kbit 20 64 5 loss 3%",
    "delay 10ms 8ms fifo",
    "cut",
    "delay 10ms cut",
    "loss 100%",
    "duplicate 100% loss 100%",
]


def _python(link: Link, *, k0: int, k1: int) -> None:
    for k in range(k0, k1):
        link.send(t=k * H, payload=k)


def _kernel_copies(kern: LinkKernel, steps: int, updates=()) -> tuple:
    arr0, arr1 = np.full(steps, np.nan), np.full(steps, np.nan)
    flags, ls = np.zeros(steps, np.int8), np.zeros(steps, np.int8)
    k0 = 0
    for k_upd, spec in [*updates, (steps, None)]:
        kern.run(k0=k0, k1=k_upd, h=H, arr0=arr0, arr1=arr1, flags=flags, loss_state=ls)
        if spec is not None:
            kern.set_spec(spec)
        k0 = k_upd
    return arr0, arr1, flags, ls


def _compare(link: Link, arr0, arr1, flags, ls, steps: int) -> None:
    got = {}
    for d in link.deliver(t=1e9):
        got[(d.payload, d.duplicate)] = d.t_arrival
    want = {}
    for k in range(steps):
        if math.isfinite(arr0[k]):
            want[(k, False)] = arr0[k]
        if math.isfinite(arr1[k]):
            want[(k, True)] = arr1[k]
    assert got.keys() == want.keys()
    assert all(got[key] == want[key] for key in got)  # exact
    st = link.stats
    assert st.sent == steps
    assert st.duplicated == int(np.count_nonzero(flags & DUP_MADE))
    assert st.dropped == int(np.count_nonzero(flags & DROP_ORIG) + np.count_nonzero(flags & DROP_DUP))
    assert st.ge_state == loss_state_name(int(ls[-1]))


def _compare_through_changes(seq, *, steps: int, seed: int) -> None:
    """Link and LinkKernel through the live changes `seq` ([(sample, spec text)], the first at 0)."""
    specs = [(k, parse_link_spec(t)) for k, t in seq]
    link = Link(specs[0][1], seed=seed)
    for (k0, _), (k1, nxt) in zip(specs, [*specs[1:], (steps, None)]):
        _python(link, k0=k0, k1=k1)
        if nxt is not None:
            link.set_spec(nxt, t=k1 * H)
    _compare(link, *_kernel_copies(LinkKernel(specs[0][1], seed=seed), steps, specs[1:]), steps)


@pytest.mark.parametrize("text", SPECS)
@pytest.mark.parametrize("seed", [0, 7])
def test_kernel_equals_link(text, seed):
    spec = parse_link_spec(text)
    steps = 3000
    s = link_seed(run_seed=seed, src=1, dst=2)
    link = Link(spec, seed=s)
    _python(link, k0=0, k1=steps)
    _compare(link, *_kernel_copies(LinkKernel(spec, seed=s), steps), steps)


@pytest.mark.parametrize("seed", [1, 2])
def test_kernel_equals_link_through_live_changes(seed):
    seq = [(0, "delay 10ms 5ms loss 10% 30% duplicate 5%"), (700, "delay 10ms 5ms loss 20% 30% duplicate 5%"),
           (1200, "loss gemodel 5% 20% 80% 2%"), (1500, "cut"), (1800, "loss gemodel 9% 20%"),
           (2100, "delay 40ms 30ms 50% distribution pareto reorder 10% gap 2"), (2500, "rate 100kbit"),
           (2600, "loss state 5% 40%"), (2800, "")]
    _compare_through_changes(seq, steps=3200, seed=link_seed(run_seed=seed, src=3, dst=1))


@pytest.mark.parametrize("text", ["delay 10ms 5ms duplicate 90% loss 30%", "delay 10ms 5ms duplicate 90% 20% loss 30% 40% reorder 50% 10%"])
def test_kernel_equals_link_across_block_refills(text):
    """Many sends: every stream refills its blocks several times, the copy stream drawing both
    uniforms and normals (the order of its refills is part of the stream)."""
    spec = parse_link_spec(text)
    steps = 6000
    s = link_seed(run_seed=5, src=2, dst=4)
    link = Link(spec, seed=s)
    _python(link, k0=0, k1=steps)
    _compare(link, *_kernel_copies(LinkKernel(spec, seed=s), steps), steps)


@pytest.mark.parametrize("seq", [
    # uncorrelated loss draws one uniform per send from the loss stream: the kernel draws its blocks
    # ahead; correlated loss then draws normals from it (the change at 1024: on a block's boundary)
    [(0, "delay 10ms loss 10%"), (1024, "delay 10ms loss 10% 30%"), (2100, "loss 5%"), (5000, "loss 5% 50%")],
    [(0, "delay 10ms 5ms duplicate 20% loss 15% reorder 10%"), (1700, "delay 10ms 5ms duplicate 20% 30% loss 15% 50%"),
     (3000, "delay 10ms 5ms duplicate 20% loss 15% reorder 10% 40%")],
])
def test_kernel_equals_link_when_a_stream_drawn_ahead_turns_to_normals(seq):
    """A stream the spec draws only uniforms from is drawn many blocks ahead; a live change that draws
    normals from it gives the blocks drawn ahead back, so its normals are Link's."""
    _compare_through_changes(seq, steps=7000, seed=link_seed(run_seed=3, src=1, dst=4))


def test_kernel_rejects_acoustic():
    with pytest.raises(ValueError, match="acoustic"):
        LinkKernel(parse_link_spec("acoustic"), seed=1)
