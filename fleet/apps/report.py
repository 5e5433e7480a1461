"""`fleet report FILE.mcap --out DIR` and `fleet export FILE.mcap --csv DIR`: what a recording holds.

The report rebuilds the run from the recording alone (the scenario text and the resolved options in
its ``fleet.run`` metadata, `fleet.run.scenario.configure`), assembles the true states and inputs of every
control step and computes the metrics with `fleet.run.metrics.compute_metrics`, the function behind
`fleet sim --json`, so a recorded run reports the metrics its own --json line printed. Figures are
fleet/apps/figures.py's `run_figures`.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet.run.recording import Recording, RecordingError, read_recording, topic_control, topic_truth


@dataclass(frozen=True)
class RecordedRun:
    """The arrays of a recording at its control steps (K steps, N vessels)."""

    run: Any
    """the rebuilt fleet.run.scenario.RunSpec"""
    t: np.ndarray
    """(K,) s"""
    eta: np.ndarray
    """(K, N, 6) true pose (m, rad)"""
    nu: np.ndarray
    """(K, N, 6) true velocity (m/s, rad/s)"""
    tau: np.ndarray
    """(K, N, 6) applied input (N, N m); 0 where no control was recorded (a dead agent)"""
    v_hat: np.ndarray
    """(K, N, 6) observer state; the true nu where none was recorded"""
    z: np.ndarray
    """(K, N, 6) NaN where not recorded"""
    eta_d: np.ndarray
    """(K, N, 6) each vessel's reference"""
    diverged: bool
    wall_s: float
    reason: str


def run_of(rec: Recording) -> Any:
    """The RunSpec of a recording, from its own scenario text and options (RecordingError if absent)."""
    from fleet.run.scenario import ScenarioError, configure, parse_scenario

    meta = rec.run
    text = meta.get("scenario_text", "")
    if not text:
        raise RecordingError(f"{rec.path}: the recording holds no scenario (no plant of the run answered the "
                             "recorder: record with --scenario FILE, or with --wait S before the fleet starts)")
    try:
        opts = json.loads(meta.get("options", "{}"))
        sc = parse_scenario(text, source=meta.get("scenario_path") or "<recorded scenario>")
        if opts.get("spacing") is not None:  # a `fleet sweep --grid spacing=...` task
            from fleet.apps.sweep import scale_spacing

            sc = scale_spacing(sc, factor=float(opts["spacing"]))
        return configure(sc, controller=opts["controller"], case=opts["case"], reference=opts["reference"],
                         t_end=opts["t_end"], control_hz=opts["control_hz"], seed=opts["seed"],
                         input_delay=opts.get("input_delay"))  # (absent in older recordings: 0)
    except (ScenarioError, ValueError, KeyError, TypeError) as exc:
        raise RecordingError(f"{rec.path}: its recorded scenario/options are unusable: {exc}") from None


def assemble(rec: Recording) -> RecordedRun:
    """Every control step of the recording, in step order: from the first step with every vessel's
    true state (0, unless the recorder joined a running fleet) while every vessel's state is there."""
    from fleet.run.closedloop import DIVERGENCE_LIMIT, check_divergence, reference_all
    from fleet.foundation.reference import pack

    run = run_of(rec)
    n, h = run.n, run.h
    truth = [{r["step"]: r for r in rec.json(topic_truth(i + 1))} for i in range(n)]
    ctrl = [{r["step"]: r for r in rec.json(topic_control(i + 1))} for i in range(n)]
    if not all(truth):
        raise RecordingError(f"{rec.path}: no control step with every vessel's state")
    s0 = max(min(tr) for tr in truth)  # a recorder that joined a running fleet starts after step 0
    k = 0
    while all(s0 + k in tr for tr in truth):
        k += 1
    if k == 0:
        raise RecordingError(f"{rec.path}: no control step with every vessel's state")
    eta, nu = np.empty((k, n, 6)), np.empty((k, n, 6))
    tau, vh, z = np.zeros((k, n, 6)), np.full((k, n, 6), np.nan), np.full((k, n, 6), np.nan)
    for i in range(n):
        for s in range(k):
            r = truth[i][s0 + s]
            eta[s, i], nu[s, i] = r["eta"], r["nu"]
            c = ctrl[i].get(s0 + s)
            if c is not None:
                tau[s, i] = c["tau"]
                if c.get("v_hat") is not None:
                    vh[s, i] = c["v_hat"]
                if c.get("z") is not None:
                    z[s, i] = c["z"]
    vh = np.where(np.isfinite(vh), vh, nu)  # a dead agent reports no v_hat (as fleet run's report)
    t = np.arange(s0, s0 + k) * h
    traj = pack(run.scenario.trajectory)
    eta_d = np.empty((k, n, 6))
    result = rec.meta_json("fleet.result")
    diverged_at = None
    for s in range(k):  # s: index into the arrays (step s0 + s)
        ref = reference_all(traj, run.offsets, float(t[s]))
        eta_d[s] = ref[:, 0]
        if diverged_at is None and check_divergence(np.hstack([eta[s], nu[s]]), tau[s], ref, DIVERGENCE_LIMIT):
            diverged_at = s
    diverged = bool(result["diverged"]) if "diverged" in result else diverged_at is not None
    reason = result.get("reason") or ("" if diverged_at is None else f"diverged at t = {t[diverged_at]:.3f} s")
    wall = float(result.get("wall_s", 0.0))
    return RecordedRun(run=run, t=t, eta=eta, nu=nu, tau=tau, v_hat=vh, z=z, eta_d=eta_d, diverged=diverged,
                       wall_s=wall, reason=reason)


def metrics_of_recording(rr: RecordedRun) -> dict:
    """The metrics object of `fleet sim --json` (fleet.run.metrics.METRIC_KEYS) of a recorded run."""
    from fleet.run.metrics import compute_metrics

    sc = rr.run.scenario
    return compute_metrics(t=rr.t, eta=rr.eta, eta_d=rr.eta_d, nu=rr.nu, v_hat=rr.v_hat, tau=rr.tau, delta=sc.delta,
                           adjacency=sc.adjacency, b=sc.b, edges=sc.edges, h=rr.run.h, diverged=rr.diverged,
                           wall_s=rr.wall_s)


def _sim_result(rr: RecordedRun) -> Any:
    from fleet.run.engine import SimResult

    nan = np.full_like(rr.eta, np.nan)
    return SimResult(t=rr.t, eta=rr.eta, nu=rr.nu, tau=rr.tau, e=nan, z=rr.z, v_hat=rr.v_hat, vartheta=nan,
                     theta=None, eta_d=rr.eta_d, diverged=rr.diverged, wall_s=rr.wall_s, reason=rr.reason)


def report(path: str | Path, *, out: str | Path, partial: bool = False, figures: bool = True) -> dict:
    """Write DIR/metrics.json (and the paper-style figures) of a recording; returns the report:
    the metrics, plus "recording" (complete, chunks, steps, counts)."""
    rec = read_recording(path, partial=partial)
    rr = assemble(rec)
    m = metrics_of_recording(rr)
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    (o / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    info = {"file": str(rec.path), "complete": rec.complete, "chunks": rec.chunks, "steps": int(rr.t.shape[0]),
            "first_step": int(round(rr.t[0] / rr.run.h)),
            "counts": rec.meta_json("fleet.counts"), "source": rec.run.get("source", "")}
    (o / "recording.json").write_text(json.dumps(info, indent=2) + "\n")
    if figures:
        from fleet.apps.figures import run_figures

        run = rr.run
        run_figures(_sim_result(rr), run, out=o, tag=f"{run.case}_{run.controller}")
    return {**m, "recording": info}


# ----------------------------------------------------------------------------------------------- export


def _flatten(obj: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(obj, list):
        for j, v in enumerate(obj):
            _flatten(v, f"{prefix}[{j}]" if prefix else f"f{j}", out)
    else:
        out[prefix or "value"] = obj


def _csv_name(topic: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", topic.strip("/")) + ".csv"


def export_csv(path: str | Path, *, out: str | Path, partial: bool = False) -> dict[str, int]:
    """One CSV per JSON channel in DIR (a row per message: log_time_ns, then the fields flattened:
    lists as name[j], objects as a.b; /links one row per link). Returns rows written per file."""
    rec = read_recording(path, partial=partial)
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    written: dict[str, int] = {}
    for topic, msgs in sorted(rec.messages.items()):
        if rec.schemas.get(topic, ("", "", b""))[1] != "jsonschema":
            continue  # Foxglove's protobuf channels: the same poses are in /vessel/<i>/truth
        rows = []
        for ns, data in msgs:
            obj = json.loads(data)
            if topic == "/links":
                for lk in obj.get("links", []):
                    row = {"log_time_ns": ns, "step": obj["step"], "t": obj["t"]}
                    _flatten(lk, "", row)
                    rows.append(row)
                continue
            row = {"log_time_ns": ns}
            _flatten(obj, "", row)
            rows.append(row)
        cols: list[str] = []
        for r in rows:
            for c in r:
                if c not in cols:
                    cols.append(c)
        name = _csv_name(topic)
        with open(o / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)
        written[name] = len(rows)
    return written


# ----------------------------------------------------------------------------------------------- commands


def main_report(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fleet report", description="Metrics and figures of a recording.")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--out", required=True, metavar="DIR", help="write metrics.json, recording.json and figures here")
    p.add_argument("--partial", action="store_true",
                   help="read an unfinalised (killed) recording up to its last complete chunk")
    p.add_argument("--no-figures", action="store_true", help="metrics only")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object on the last line")
    args = p.parse_args(argv)
    try:
        r = report(args.file, out=args.out, partial=args.partial, figures=not args.no_figures)
    except RecordingError as exc:
        print(f"fleet report: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"fleet report: {args.out}: cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 1
    info = r.pop("recording")
    print(f"{info['file']}: {info['steps']} steps, {'complete' if info['complete'] else 'PARTIAL'}; "
          f"rms |e| {r['rms_consensus_error']}; written to {args.out}", file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(r))
    return 0


def main_export(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fleet export", description="Tables (CSV) of a recording's JSON channels.")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--csv", required=True, metavar="DIR", help="write one CSV per channel here")
    p.add_argument("--partial", action="store_true",
                   help="read an unfinalised (killed) recording up to its last complete chunk")
    args = p.parse_args(argv)
    try:
        w = export_csv(args.file, out=args.csv, partial=args.partial)
    except RecordingError as exc:
        print(f"fleet export: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"fleet export: {args.csv}: cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"{args.file}: {len(w)} tables, {sum(w.values())} rows written to {args.csv}")
    return 0
