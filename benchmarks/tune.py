"""Reproducible gain search for every tracking law: CMA-ES (``cma``, fixed seed) over SIL runs.

Each candidate is scored on the training seeds (101-103, ``benchmarks/controllers.py``)
over short sections of the benchmark's cases, on the G33 plant with drift and RTK noise
(the daemon's real loop, truth metrics):

* straight at 0.5 m/s, 16 m: steady xte RMS, the mean speed there, chattering (1.0 and
  1.5 m/s share the gains through the speed schedule);
* offset start (0.3 m, 10 deg) at 1.0 m/s, 12 m: recovery time and overshoot;
* the U-turn entered 0.3 m / 10 deg off at 1.0 m/s, to 3 m past the turn: the same.

Cost of one run set (means over the seeds, every term dimensionless)::

    J = sum_straights (xte_rms / 1 cm + 0.5 * chatter / 0.3 rad/s^2
                       + 10 * max(0, 0.9 - speed share) / 0.1)
        + sum_recoveries (t_rec / 3 s + overshoot / 2 cm)
        + 20 per run that did not finish (OFF_PATH, timeout); t_rec = 10 s if not recovered

Same budget for every law: the defaults, then ``--generations`` generations of
``--popsize`` candidates (1 + 2*7 = 15 candidates, 9 runs each: 135 SIL runs per law),
searched in log space within [default/8, default*8] and the config's range, step
``--sigma`` (0.5: factor 1.65).  That is what fits this 2-core machine shared with 7
other engineers (at load 10 a worker gets ~1/6 of a core): about 11 CPU minutes for the
five laws, 2 workers, ``nice -n 19``; two generations are a local search round the
defaults, not a converged optimum.  The best candidate
(the defaults included) is printed as config lines; ``benchmarks/controllers.py`` then
reports train and test seeds with them.

    nice -n 19 .venv/bin/python benchmarks/tune.py [--laws fsmc,pid] [--save out/tune.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import resource
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # run as a script, beside it
from controllers import (
    TRAIN_SEEDS,
    Case,
    build,
    options,
    plant_for,
    run_parallel,
    section,
    with_overrides,
)

from daemon.cli.sim import DEFAULT_CONFIG
from daemon.config import Config, load_config
from hil.scenarios import Scenario
from hil.sil import run_sil

# (case, section length m): short pieces of the benchmark's cases
TUNE_CASES = ((Case("straight", 0.5), 16.0), (Case("offset", 1.0), 12.0),
              (Case("uturn-entry", 1.0), None))
TURN_EXIT_M = 3.0  # the U-turn entry ends this far past the turn
# the gains each law is searched over: (config section, key)
SPACES: dict[str, tuple[tuple[str, str], ...]] = {
    "fsmc": (("control", "sliding_k_y"), ("control", "sliding_k"), ("control", "fsmc_lambda"),
             ("control", "fsmc_eta1"), ("control", "fsmc_eta2"),
             ("control", "fsmc_kappa_min")),
    "pid": (("control", "pid_kp"), ("control", "pid_ki"), ("control", "pid_kd"),
            ("control", "pid_preview_m")),
    "fuzzy": (("control", "fuzzy_k_y"), ("control", "fuzzy_lambda"),
              ("control", "fuzzy_lambda_de"), ("control", "fuzzy_gain")),
    "purepursuit": (("guidance", "lookahead_time_s"), ("guidance", "lookahead_min_m"),
                    ("control", "pp_min_radius_m")),
    "stanley": (("control", "stanley_k"), ("control", "stanley_k_soft"),
                ("control", "stanley_k_heading")),
}
SEARCH_FACTOR = 8.0  # each gain searched within [default/8, default*8] (and its range)
NOT_DONE = 20.0
NOT_RECOVERED_S = 10.0
CMA_SEED = 12


def tune_scenario(case: Case, length: float | None, controller: str,
                  cfg: Config) -> tuple[Config, Scenario]:
    run_cfg, scenario = build(case, controller, cfg)
    if length is None:  # the turn entry: to TURN_EXIT_M past the turn
        kinds = [k != "line" for k in scenario.path.kind]
        length = float(scenario.path.s[kinds][-1]) + TURN_EXIT_M
    return run_cfg, section(scenario, 0.0, length)


def run_tune(job: tuple[int, int, int, str, dict[str, dict[str, Any]]]
             ) -> tuple[int, int, int, dict[str, Any]]:
    """One SIL run of candidate ``cand``, case ``k``, seed: its summary."""
    cand, k, seed, controller, overrides = job
    case, length = TUNE_CASES[k]
    cfg, scenario = tune_scenario(case, length, controller,
                                  with_overrides(load_config(DEFAULT_CONFIG), overrides))
    summary = run_sil(cfg, scenario, plant_for(case.plant), options(seed)).summary()
    summary["commanded_mps"] = cfg.control.speed_mps
    return cand, k, seed, summary


def run_cost(case: Case, summary: dict[str, Any]) -> float:
    """One run's share of J (module docstring)."""
    if not summary["completed"]:
        return NOT_DONE
    if case.kind == "straight":
        xte = summary["steady_xte_rms_m"]
        speed = summary["steady_speed_mps"]
        if xte is None or speed is None:
            return NOT_DONE
        share = speed / summary["commanded_mps"]
        return (xte / 0.01 + 0.5 * summary["chattering"] / 0.3
                + 10.0 * max(0.0, 0.9 - share) / 0.1)
    rec = summary["recovery"] or {}
    t_rec = rec.get("time_s") if rec.get("recovered") else None
    return (NOT_RECOVERED_S if t_rec is None else t_rec) / 3.0 \
        + rec.get("overshoot_m", 0.1) / 0.02


@dataclasses.dataclass(frozen=True)
class Gain:
    section: str
    key: str
    default: float
    lo: float
    hi: float

    def value(self, x: float) -> float:
        return float(min(max(self.default * math.exp(x), self.lo), self.hi))


def gains_of(law: str, base: Config) -> list[Gain]:
    out = []
    for sec, key in SPACES[law]:
        meta = {f.name: f.metadata for f in dataclasses.fields(getattr(base, sec))}[key]
        default = float(getattr(getattr(base, sec), key))
        lo = max(default / SEARCH_FACTOR, meta["lo"] if meta["lo"] is not None else 0.0)
        hi = min(default * SEARCH_FACTOR, meta["hi"] if meta["hi"] is not None else math.inf)
        out.append(Gain(sec, key, default, lo, hi))
    return out


def overrides_for(gains: Sequence[Gain], x: Sequence[float]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for g, xi in zip(gains, x, strict=True):
        out.setdefault(g.section, {})[g.key] = round(g.value(xi), 4)
    return out


def evaluate(law: str, candidates: Sequence[dict[str, dict[str, Any]]],
             workers: int) -> list[tuple[float, dict[str, float]]]:
    """J of each candidate over TUNE_CASES x TRAIN_SEEDS, with its parts per case."""
    jobs = [(i, k, seed, law, cand) for i, cand in enumerate(candidates)
            for k in range(len(TUNE_CASES)) for seed in TRAIN_SEEDS]
    parts: list[dict[str, list[float]]] = [{} for _ in candidates]
    for done, (i, k, _seed, summary) in enumerate(run_parallel(run_tune, jobs, workers), 1):
        case = TUNE_CASES[k][0]
        parts[i].setdefault(case.label, []).append(run_cost(case, summary))
        print(f"\r  {law}: {done}/{len(jobs)} runs", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    out = []
    for p in parts:
        means = {label: float(np.mean(v)) for label, v in p.items()}
        out.append((sum(means.values()), means))
    return out


def tune(law: str, base: Config, generations: int, popsize: int, sigma: float,
         workers: int) -> dict[str, Any]:
    import cma  # type: ignore[import-untyped]  # the search's extra dependency (extra "tune")

    gains = gains_of(law, base)
    n = len(gains)
    lower = [math.log(g.lo / g.default) for g in gains]
    upper = [math.log(g.hi / g.default) for g in gains]
    es = cma.CMAEvolutionStrategy([0.0] * n, sigma, {
        "seed": CMA_SEED, "popsize": popsize, "bounds": [lower, upper], "verbose": -9})
    (j0, parts0), = evaluate(law, [overrides_for(gains, [0.0] * n)], workers)
    best_cost, best_parts, best_x = j0, parts0, [0.0] * n
    history = [j0]
    for _ in range(generations):
        xs = es.ask()
        scored = evaluate(law, [overrides_for(gains, x) for x in xs], workers)
        es.tell(xs, [j for j, _ in scored])
        for x, (j, parts) in zip(xs, scored, strict=True):
            history.append(j)
            if j < best_cost:
                best_cost, best_parts, best_x = j, parts, [float(v) for v in x]
    return {"law": law, "candidates": len(history), "default_cost": j0,
            "default_parts": parts0, "best_cost": best_cost, "best_parts": best_parts,
            "gains": {f"{g.section}.{g.key}": {"default": g.default,
                                               "tuned": round(g.value(x), 4)}
                      for g, x in zip(gains, best_x, strict=True)},
            "history": history}


def cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laws", default=",".join(SPACES))
    ap.add_argument("--generations", type=int, default=2)
    ap.add_argument("--popsize", type=int, default=7)
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--workers", type=int, default=2, choices=(1, 2))
    ap.add_argument("--save", type=Path, metavar="JSON")
    args = ap.parse_args(argv)
    laws = [law for law in args.laws.split(",") if law]
    if unknown := set(laws) - set(SPACES):
        ap.error(f"--laws: unknown {', '.join(sorted(unknown))}")
    base = load_config(DEFAULT_CONFIG)
    runs = (1 + args.generations * args.popsize) * len(TUNE_CASES) * len(TRAIN_SEEDS)
    print(f"CMA-ES (cma, seed {CMA_SEED}): 1 + {args.generations} x {args.popsize} candidates "
          f"per law, {len(TUNE_CASES)} cases x seeds {TRAIN_SEEDS[0]}-{TRAIN_SEEDS[-1]}: "
          f"{runs} SIL runs per law; cases: "
          + ", ".join(f"{c.label}" for c, _ in TUNE_CASES))
    results = []
    for law in laws:
        c0, w0 = cpu_s(), time.monotonic()
        res = tune(law, base, args.generations, args.popsize, args.sigma, args.workers)
        res["cpu_s"], res["wall_s"] = cpu_s() - c0, time.monotonic() - w0
        results.append(res)
        print(f"\n== {law}: J {res['default_cost']:.2f} (defaults) -> {res['best_cost']:.2f} "
              f"(x{res['best_cost'] / res['default_cost']:.2f}) after {res['candidates']} "
              f"candidates, {res['cpu_s'] / 60:.1f} CPU min, {res['wall_s'] / 60:.1f} min")
        for label in res["default_parts"]:
            print(f"   {label:22s} {res['default_parts'][label]:7.2f} -> "
                  f"{res['best_parts'][label]:7.2f}")
        for key, g in res["gains"].items():
            print(f"   {key:32s} {g['default']:8.4g} -> {g['tuned']:8.4g}")
        if args.save is not None:
            args.save.parent.mkdir(parents=True, exist_ok=True)
            args.save.write_text(json.dumps(results, indent=1))
    print(f"\ntotal {sum(r['cpu_s'] for r in results) / 60:.1f} CPU min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
