"""The precomputed fuzzy tables against scikit-fuzzy (the reference; used only here).

Tolerance: the tables are sampled (1-D every 0.01, 2-D every 0.05 in normalised
units) and interpolated linearly, so off-grid inputs differ from a fresh
inference by the interpolation error of the piecewise-smooth output surface:
at most 1e-4 for epsilon/kappa (range 0.75; measured 3.5e-5) and 0.01 for the
PD output (range 3; measured 0.0033), checked at off-grid points below.  On table grid points the
inference itself is compared: scikit-fuzzy inserts the points where a clipped
set crosses its clip level into the output universe, we keep the fixed sampled
universe (step 0.005 / 0.01), which differs by < 1e-5.
"""

from __future__ import annotations

import numpy as np
import pytest
import skfuzzy
from skfuzzy import control as ctrl

from daemon.core.control.mamdani import (
    EPSILON_RULES,
    EPSILON_SETS,
    EPSILON_UNIVERSE,
    INPUT_SETS,
    KAPPA_RULES,
    KAPPA_SETS,
    KAPPA_UNIVERSE,
    OUTPUT_SETS,
    OUTPUT_UNIVERSE,
    PD_RULES,
    TriangularSets,
    epsilon_table,
    infer_one_input,
    infer_pd,
    kappa_table,
    pd_table,
)

INPUT_UNIVERSE = np.linspace(-3.0, 3.0, 601)
ON_GRID_TOL = 1e-5
# scikit-fuzzy 0.5 itself calls np.maximum with a positional out argument
pytestmark = pytest.mark.filterwarnings("ignore:Passing more than 2 positional:DeprecationWarning")


def add_terms(var: ctrl.Antecedent | ctrl.Consequent, sets: TriangularSets) -> list[str]:
    names = []
    for i, p in enumerate(sets.peaks):
        name = f"t{i}"
        var[name] = skfuzzy.trimf(var.universe, [p - sets.half_width, p, p + sets.half_width])
        names.append(name)
    return names


def one_input_system(rules: tuple[int, ...], out_sets: TriangularSets,
                     universe: np.ndarray) -> ctrl.ControlSystemSimulation:
    sn = ctrl.Antecedent(INPUT_UNIVERSE, "sn")
    out = ctrl.Consequent(universe, "out")
    inputs = add_terms(sn, INPUT_SETS)
    outputs = add_terms(out, out_sets)
    system = ctrl.ControlSystem([ctrl.Rule(sn[inputs[i]], out[outputs[k]])
                                 for i, k in enumerate(rules)])
    return ctrl.ControlSystemSimulation(system)


def pd_system() -> ctrl.ControlSystemSimulation:
    e = ctrl.Antecedent(INPUT_UNIVERSE, "e")
    de = ctrl.Antecedent(INPUT_UNIVERSE, "de")
    u = ctrl.Consequent(OUTPUT_UNIVERSE, "u")
    te, tde, tu = add_terms(e, INPUT_SETS), add_terms(de, INPUT_SETS), add_terms(u, OUTPUT_SETS)
    rules = [ctrl.Rule(e[te[i]] & de[tde[j]], u[tu[PD_RULES[i][j]]])
             for i in range(7) for j in range(7)]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


def reference(sim: ctrl.ControlSystemSimulation, **inputs: float) -> float:
    for k, v in inputs.items():
        sim.input[k] = v
    sim.compute()
    return float(next(iter(sim.output.values())))


@pytest.mark.parametrize(("rules", "sets", "universe", "table"), [
    (EPSILON_RULES, EPSILON_SETS, EPSILON_UNIVERSE, epsilon_table),
    (KAPPA_RULES, KAPPA_SETS, KAPPA_UNIVERSE, kappa_table),
])
def test_one_input_tables_match_skfuzzy(rules, sets, universe, table) -> None:
    sim = one_input_system(rules, sets, universe)
    on_grid = np.linspace(-3.0, 3.0, 13)
    ours = infer_one_input(on_grid, rules, sets, universe)
    for x, y in zip(on_grid, ours, strict=True):
        assert abs(y - reference(sim, sn=float(x))) < ON_GRID_TOL
    rng = np.random.default_rng(4)
    for x in rng.uniform(-3.0, 3.0, 25):
        assert abs(table()(float(x)) - reference(sim, sn=float(x))) < 1e-4


def test_pd_table_matches_skfuzzy() -> None:
    sim = pd_system()
    grid = np.linspace(-3.0, 3.0, 7)
    e, de = np.meshgrid(grid, grid, indexing="ij")
    ours = infer_pd(e.ravel(), de.ravel())
    for a, b, y in zip(e.ravel(), de.ravel(), ours, strict=True):
        assert abs(y - reference(sim, e=float(a), de=float(b))) < ON_GRID_TOL
    rng = np.random.default_rng(7)
    worst = 0.0
    for a, b in rng.uniform(-3.0, 3.0, (40, 2)):
        worst = max(worst, abs(pd_table()(float(a), float(b)) - reference(sim, e=a, de=b)))
    assert worst < 0.01


def test_tables_clip_out_of_range_inputs() -> None:
    assert epsilon_table()(50.0) == epsilon_table()(3.0)
    assert epsilon_table()(float("nan")) == epsilon_table()(-3.0)
    assert pd_table()(10.0, 10.0) == pd_table()(3.0, 3.0)
