"""`fleet paper` and `fleet.apps.figures`: outputs exist and are well formed; the claim checks decide from
the numbers as stated. Short runs (--t-end 2); the full-length reproduction is marked slow."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fleet.apps import paper
from fleet.apps.figures import moving_mean, relative_param_error, run_figures
from fleet.run.metrics import METRIC_KEYS
from fleet.run.scenario import CASES, CONTROLLERS, configure, load_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


def _is_png(p: Path) -> bool:
    return p.is_file() and p.stat().st_size > 1000 and p.read_bytes()[:8] == PNG_MAGIC


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    assert paper.main(["--out", str(out), "--t-end", "2"]) == 0
    return out


def test_default_scenario_is_the_repo_file():
    assert paper.DEFAULT_SCENARIO == SCENARIO and SCENARIO.is_file()


def test_metrics_json_has_3x3_entries(paper_out):
    data = json.loads((paper_out / "metrics.json").read_text())
    assert set(data) == set(CASES)
    for case in CASES:
        assert set(data[case]) == set(CONTROLLERS)
        for ctrl in CONTROLLERS:
            m = data[case][ctrl]
            for k in (*METRIC_KEYS, *paper.EXTRA_KEYS):
                assert k in m, (case, ctrl, k)
            assert m["sim_s"] == pytest.approx(2.0)
            # theta starts far from theta* (the Coriolis entries start at 0): relative error ~1
            assert m["param_error_initial"] == pytest.approx(1.0, abs=0.01)
            assert m["param_error_final"] is not None and m["param_error_final"] > 0


def test_metrics_md_and_claims(paper_out):
    md = (paper_out / "metrics.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and ("BLC" in ln or "LSMC" in ln or "| LC |" in ln)]
    assert len([r for r in rows if r.split("|")[1].strip() in CASES]) == 9
    claims = json.loads((paper_out / "claims.json").read_text())
    ids = {c["id"] for c in claims}
    assert {"nominal_convergence", "parameter_identification", "noise_only_blc_stable"} <= ids
    for c in claims:
        assert c["verdict"] in ("supported", "not supported", "partially supported")
        assert c["criterion"] and c["evidence"]
    assert "claims vs this reproduction" in md


def test_paper_figures_are_pngs(paper_out):
    expected = [f"{case}_norms.png" for case in CASES] + [f"{case}_auv1.png" for case in CASES]
    expected += [f"nominal_auv{i}.png" for i in (2, 3, 4)] + ["theta_error.png", "motion3d_blc_nominal.png"]
    for name in expected:
        assert _is_png(paper_out / name), name


def test_run_figures_writes_its_files(tmp_path):
    run = configure(load_scenario(SCENARIO), controller="lsmc", case="nominal", t_end=1.0)
    from fleet.run.engine import simulate

    res = simulate(run)
    paths = run_figures(res, run, out=tmp_path / "figs", tag="nominal_lsmc")
    names = {p.name for p in paths}
    assert names == {"nominal_lsmc_auv1.png", "nominal_lsmc_fleet.png", "nominal_lsmc_theta.png",
                     "nominal_lsmc_motion3d.png"}
    assert all(_is_png(p) for p in paths)
    # without theta: no theta figure, the rest still written
    res2 = simulate(run, record_theta=False)
    paths2 = run_figures(res2, run, out=tmp_path / "figs2", tag="x")
    assert {p.name for p in paths2} == {"x_auv1.png", "x_fleet.png", "x_motion3d.png"}


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert paper.main(["--out", str(tmp_path), "--cases", "storm"]) == 2
    assert paper.main(["--out", str(tmp_path), "--jobs", "0"]) == 2
    assert paper.main(["--out", str(tmp_path), "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert "fleet paper:" in capsys.readouterr().err


def test_relative_param_error_and_moving_mean():
    ts = np.array([[1.0, 2.0, 2.0, 4.0]])  # |theta*| = 5
    th = np.array([[[1.0, 2.0, 2.0, 4.0]], [[0.0, 0.0, 0.0, 0.0]], [[4.0, 6.0, 2.0, 4.0]]])
    np.testing.assert_allclose(relative_param_error(th, ts)[:, 0], [0.0, 1.0, 1.0])
    np.testing.assert_allclose(relative_param_error(th, ts, np.array([3]))[:, 0], [0.0, 1.0, 0.0])
    t = np.arange(100) * 0.01
    y = np.ones((100, 2))
    np.testing.assert_allclose(moving_mean(t, y, 0.1), 1.0)
    z = np.where(np.arange(100) % 2 == 0, 1.0, -1.0)
    assert np.abs(moving_mean(t, z, 0.1)[10:-10]).max() <= 0.1 + 1e-12


def _table(over: dict | None = None):
    """A synthetic 3x3 metrics table shaped like the reproduction, with per-(case, ctrl) overrides."""
    base = {
        "rms_consensus_error": 0.001, "rms_shape_error": 0.0, "rms_observation_error": 0.001, "peak_tau": 1e4,
        "control_energy": 1e7, "total_variation": 1e5, "convergence_time": 3.0, "diverged": False, "sim_s": 20.0,
        "wall_s": 1.0, "rtf": 20.0, "param_error_initial": 1.0, "param_error_final": 0.99,
        "param_error_gain_final": 0.7, "param_error_gain_half": 0.7, "rms_consensus_error_prev": 0.001,
        "max_consensus_error_last": 0.002, "diverged_at": None,
    }
    t = {case: {c: dict(base) for c in CONTROLLERS} for case in CASES}
    for (case, c), kv in (over or {}).items():
        t[case][c].update(kv)
    return t


def _verdicts(table, reference="shared"):
    return {c.id: c.verdict for c in paper.evaluate_claims(table, reference=reference)}


def test_claims_decide_from_the_numbers():
    # noise: LC and LSMC diverge, BLC bounded -> the paper's noise claim holds
    t = _table({("noise", "lc"): {"diverged": True, "diverged_at": 4.2},
                  ("noise", "lsmc"): {"diverged": True, "diverged_at": 6.0}})
    assert _verdicts(t)["noise_only_blc_stable"] == "supported"
    # all bounded and flat -> not supported
    assert _verdicts(_table())["noise_only_blc_stable"] == "not supported"
    # growth beyond GROWTH_FACTOR counts as unstable, even without divergence
    t = _table({("noise", "lc"): {"rms_consensus_error": 1.0, "rms_consensus_error_prev": 0.1}})
    assert _verdicts(t)["noise_only_blc_stable"] == "partially supported"
    # parameter identification: below PARAM_OK everywhere -> supported
    t = _table({(cs, c): {"param_error_final": 0.01} for cs in CASES for c in CONTROLLERS})
    assert _verdicts(t)["parameter_identification"] == "supported"
    assert _verdicts(_table())["parameter_identification"] == "not supported"
    # LC effort: 10x peak and energy -> supported
    t = _table({("nominal", "lc"): {"peak_tau": 1e5, "control_energy": 1e8}})
    assert _verdicts(t)["lc_effort_nominal"] == "supported"
    # a missing convergence -> nominal convergence only partially supported
    t = _table({("nominal", "lsmc"): {"convergence_time": None}})
    assert _verdicts(t)["nominal_convergence"] == "partially supported"
    # shape: fine with slots
    assert _verdicts(_table(), reference="slots")["formation_shape"] == "supported"
    # incomplete table: no claims
    t = _table()
    del t["noise"]["lc"]
    assert paper.evaluate_claims(t) == []


@pytest.mark.slow
def test_full_reproduction_in_parallel(tmp_path):
    """The paper-length run with 2 workers (~35 s on 2 cores): every run finishes, nominal converges."""
    assert paper.main(["--out", str(tmp_path), "--jobs", "2"]) == 0
    data = json.loads((tmp_path / "metrics.json").read_text())
    for c in CONTROLLERS:
        assert not data["nominal"][c]["diverged"]
        assert data["nominal"][c]["convergence_time"] is not None
    assert _is_png(tmp_path / "theta_error.png")
