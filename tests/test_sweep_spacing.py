"""`fleet sweep --grid spacing=...`: a scale factor on the formation, for the acoustic channel's
"at which spacing does the formation break down" question (scenarios/acoustic.toml)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fleet.apps import sweep
from fleet.run.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
ACOUSTIC = ROOT / "scenarios" / "acoustic.toml"


def test_spacing_axis_parses_and_refuses_units_and_non_positive():
    assert sweep.parse_grid("spacing=0.5,1,2,4") == sweep.Axis("spacing", ("0.5", "1", "2", "4"))
    assert sweep.cell_words({"spacing": "2"}) == ""  # not a netem word: the scenario's [netem] applies
    for bad in ("spacing=0", "spacing=2m", "spacing=x", "spacing=-1", "spacing=1,1"):
        with pytest.raises(sweep.SweepError, match="spacing"):
            sweep.parse_grid(bad)


def test_scale_spacing_scales_delta_and_moves_each_start_with_its_slot():
    from fleet.foundation.formation import slot_offsets

    sc = load_scenario(ACOUSTIC)
    wide = sweep.scale_spacing(sc, factor=3.0)
    assert np.array_equal(wide.delta[:, :, :3], sc.delta[:, :, :3] * 3.0)
    assert np.array_equal(wide.delta[:, :, 3:], sc.delta[:, :, 3:])
    h = slot_offsets(delta=sc.delta, adjacency=sc.adjacency)
    h3 = slot_offsets(delta=wide.delta, adjacency=wide.adjacency)
    np.testing.assert_allclose(h3[:, :3], 3.0 * h[:, :3], atol=1e-12)
    # the square's slots (10 m edges, centred), by hand: the start's error from its slot is kept
    np.testing.assert_allclose(h[:, :2], [[-5, 5], [-5, -5], [5, -5], [5, 5]], atol=1e-12)
    np.testing.assert_allclose(wide.eta0[:, :3] - h3[:, :3], sc.eta0[:, :3] - h[:, :3], atol=1e-12)
    assert np.array_equal(wide.eta0[:, 3:], sc.eta0[:, 3:]) and np.array_equal(wide.nu0, sc.nu0)
    with pytest.raises(sweep.SweepError):
        sweep.scale_spacing(sc, factor=0.0)


def test_spacing_needs_the_inprocess_engine(tmp_path, capsys):
    out = tmp_path / "ls"
    argv = [str(ACOUSTIC), "--grid", "spacing=1,2", "--engine", "lockstep", "--t-end", "1", "--no-progress",
            "--out", str(out)]
    assert sweep.main(argv) == 2
    assert "spacing" in capsys.readouterr().err


def test_spacing_sweep_over_the_acoustic_channel(tmp_path):
    """spacing=1 is the scenario itself (the row equals `fleet sim`'s numbers); 60x wider (600 m
    edges, ~0.4 s of propagation delay per pose) tracks far worse."""
    from agents.neighbours import StalePolicy
    from fleet.run.engine import simulate
    from fleet.run.linkbus import LinkBus
    from fleet.run.metrics import metrics_of
    from fleet.run.scenario import configure
    from netem.spec import NetemSpec

    out = tmp_path / "sp"
    argv = [str(ACOUSTIC), "--grid", "spacing=1,60", "--controller", "blc", "--t-end", "8", "--no-progress",
            "--out", str(out)]
    assert sweep.main(argv) == 0
    rows = {r["spacing"]: r for r in map(json.loads, (out / sweep.RESULTS_JSONL).read_text().splitlines())}
    assert set(rows) == {"1", "60"} and all(r["status"] == "ok" for r in rows.values()), rows
    sc = load_scenario(ACOUSTIC)
    run = configure(sc, controller="blc", t_end=8.0)
    st = sc.file.stale
    bus = LinkBus(spec=NetemSpec.from_toml_dict({"default": sc.file.netem.default}), n=run.n,
                  adjacency=sc.adjacency, seed=run.seed)
    res = simulate(run, links=bus, stale=StalePolicy.from_table(policy=st.policy, timeout=st.timeout),
                   record_theta=False)
    m = metrics_of(res, run)
    assert rows["1"]["rms_shape_error"] == m["rms_shape_error"]
    assert rows["1"]["delivered"] == sum(s["delivered"] for s in res.links.values())
    assert rows["60"]["rms_shape_error"] > 10 * rows["1"]["rms_shape_error"]
