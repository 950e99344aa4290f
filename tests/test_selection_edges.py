"""Settings chosen on the training data: a choice at the edge of its grid, or weakly determined, is said so
(dualest.choice.assess); a ridge at an edge extends its grid geometrically until the choice is interior
(dualest.choice.extend_geometric), and warns when it cannot be; the notes are kept in the model file."""

import dataclasses
import json
import warnings

import numpy as np
import pytest

import dualest  # noqa: F401  (float64)
from dualest import pipeline, selection
from dualest.choice import (
    FLAT_TOLERANCE,
    MAX_EXTENSIONS,
    WEAK_TOLERANCE,
    LeaveOneOut,
    assess,
    search_geometric,
)
from dualest.data import TrajectorySet
from dualest.errors import SelectionWarning
from dualest.model import fit, load
from dualest.rom import RIDGE_GRID, LinearInterpWeights, fit_joint_operators, fit_lift, fit_models
from dualest.sensors import PointSensors
from dualest.tuning import Recipe, RomChoice, StatePrior, Tuning, recommended

P = np.array([1.0, 2.0, 3.0, 4.0, 5.0])


def _reduced(r=4, T=40, noise=0.05, b1=0.1, seed=0):
    """Reduced trajectories of ``x+ = (B0 + c(p) B1) x + noise`` at P, c linear in p over [-1, 1]: with ``b1``
    large the p-dependence is real, with ``b1`` small it is lost in the process noise."""
    rng = np.random.default_rng(seed)
    M, _ = np.linalg.qr(rng.standard_normal((r, r)))
    rot = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    B0 = 0.99 * M @ np.kron(np.eye(r // 2), rot) @ M.T
    B1 = b1 * M @ rng.standard_normal((r, r)) @ M.T
    xs = []
    for p in P:
        A = B0 + (p - 3.0) / 2.0 * B1
        x = [rng.standard_normal(r)]
        for _ in range(T - 1):
            x.append(A @ x[-1] + noise * rng.standard_normal(r))
        xs.append(np.array(x))
    return xs


def _train(n=20, **kw):
    xs = _reduced(**kw)
    basis, _ = np.linalg.qr(np.random.default_rng(1).standard_normal((n, xs[0].shape[1])))
    return TrajectorySet(np.stack([x @ basis.T for x in xs]), P, 1.0)


# --- the mechanism on handmade scores ------------------------------------------------------------------


def test_assess_names_the_edge_and_weak_determination():
    low = assess("s", {1.0: 0.5, 2.0: 0.9, 3.0: 0.7})
    assert low.chosen == 1.0 and low.at_edge == "low" and low.spread == pytest.approx(0.8)
    assert low.warn and not low.weak and "low edge" in low.note and "1 .. 3 (3 values)" in low.note
    high = assess("s", {1.0: 1.0, 2.0: 0.9, 3.0: 0.7})
    assert high.at_edge == "high" and high.warn and "high edge" in high.note
    inner = assess("s", {1.0: 1.0, 2.0: 0.5, 3.0: 0.7})
    assert inner.at_edge is None and inner.note is None and not inner.warn
    assert assess("s", {3.0: 0.5, 1.0: 1.0, 2.0: 0.9}).at_edge == "high"  # the order is the values', not the grid's
    # weak: every candidate within the tolerance of the best; a note, never a warning, even at an edge
    weak = assess("power", {1.0: 0.70, 0.0: 0.71, -1.0: 0.72})
    assert weak.weak and weak.at_edge == "high" and not weak.warn
    assert weak.spread == pytest.approx(0.02 / 0.70) and "weakly determined" in weak.note and "power" in weak.note
    mid = assess("s", {1.0: 0.72, 2.0: 0.70, 3.0: 0.71})
    assert mid.at_edge is None and mid.weak and not mid.warn and "weakly determined" in mid.note
    # the runner-up alone close is not weak (a smooth minimum); one candidate beyond the tolerance decides
    near = assess("s", {1.0: 0.9, 2.0: 0.70, 3.0: 0.70 * (1 + WEAK_TOLERANCE / 2)})
    assert not near.weak and near.note is None
    # unordered (categorical) grids have no edge; a diverged candidate makes the spread infinite
    cat = assess("quadratic", {False: 0.70, True: 0.705}, ordered=False)
    assert cat.at_edge is None and cat.weak and not cat.warn
    assert assess("s", {1.0: 0.5, 2.0: np.inf, 3.0: 0.7}).spread == np.inf


def test_search_geometric_extends_an_edge_until_the_best_is_interior():
    calls = []

    def score(v):  # minimum at 1e-12, steep
        calls.append(v)
        return 1.0 + abs(np.log10(v) + 12.0)

    scores, a = search_geometric("ridge", (1e-8, 1e-6, 1e-4), score)
    assert min(scores, key=scores.get) == pytest.approx(1e-12) and a.at_edge is None and not a.warn
    assert list(scores)[:3] == [1e-8, 1e-6, 1e-4] and len(scores) == 3 + 3  # 1e-10, 1e-12, then 1e-14 is worse
    assert "extended below its edge by 3 geometric steps" in a.note and "interior" in a.note
    assert "the default grid" in a.note
    # a still-falling criterion: at most MAX_EXTENSIONS more values, then a warning naming the edge
    scores, a = search_geometric("ridge", (1e-2, 1e-1, 1.0), lambda v: 1.0 / v, explicit=True)
    assert len(scores) == 3 + MAX_EXTENSIONS and a.at_edge == "high" and a.warn
    assert "the grid given was extended above" in a.note and "still falling" in a.note
    # a levelled-off criterion at the low edge: not extended, a note only (the ridge is not needed)
    scores, a = search_geometric("ridge", (1e-10, 1e-8, 1e-6), lambda v: 1.0 + FLAT_TOLERANCE * v)
    assert len(scores) == 3 and a.at_edge == "low" and not a.warn and "levelled off" in a.note
    # a diverged candidate beyond the edge stops the extension: the edge value is then interior
    scores, a = search_geometric("ridge", (1e-6, 1e-4), lambda v: np.inf if v < 1e-6 else v)
    assert len(scores) == 3 and a.chosen == 1e-6 and a.at_edge is None and not a.warn
    # an edge at 0 cannot be extended and is no warning
    scores, a = search_geometric("ridge", (0.0, 1e-8), lambda v: v)
    assert len(scores) == 2 and a.at_edge == "low" and not a.warn and "nothing lies below" in a.note


# --- the ridge, both criteria --------------------------------------------------------------------------


def test_one_step_ridge_grid_too_high_is_extended_down_to_an_interior_choice():
    xs = _reduced(r=6, T=15, noise=0.05, b1=0.1)
    _, full = fit_joint_operators(xs, P, 3, LeaveOneOut())  # the default grid: interior, nothing to say
    assert min(RIDGE_GRID) < full["ridge"] < max(RIDGE_GRID) and full["selection_notes"] == []
    assert set(full["loo_one_step_error"]) == set(RIDGE_GRID)
    grid = tuple(v for v in RIDGE_GRID if v > 3 * full["ridge"])  # starts a half-decade above the optimum
    with warnings.catch_warnings():
        warnings.simplefilter("error", SelectionWarning)
        _, info = fit_joint_operators(xs, P, 3, LeaveOneOut(grid))
    scores = info["loo_one_step_error"]
    assert info["ridge"] == pytest.approx(full["ridge"]) and min(scores) < info["ridge"] < min(grid)
    assert set(grid) < set(scores) and len(scores) == len(grid) + 2  # the optimum, then one beyond it (worse)
    assert len(info["selection_notes"]) == 1 and "the grid given was extended below" in info["selection_notes"][0]


def test_ridge_still_at_the_edge_warns_naming_the_setting_and_the_grid():
    xs = _reduced(r=6, T=12, noise=0.1, b1=0.01)  # p-dependence lost in the noise: the ridge removes it
    grid = (1e-4, 1e-3, 1e-2)
    with pytest.warns(SelectionWarning, match=r"ridge \(leave-one-out one-step error\): 100 is at the high edge "
                                              r"of the grid tried, 0\.0001 \.\. 100 \(7 values\)") as rec:
        _, info = fit_joint_operators(xs, P, 2, LeaveOneOut(grid))
    assert info["ridge"] == pytest.approx(100.0) and len(info["loo_one_step_error"]) == len(grid) + MAX_EXTENSIONS
    assert info["selection_notes"] == [str(w.message) for w in rec if w.category is SelectionWarning]
    assert "the grid given was extended above" in info["selection_notes"][0]


def _filter_setup(rank=6, degree=3, **kw):
    train = _train(**kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SelectionWarning)
        models = fit_models(train, rank, weights=LinearInterpWeights(), local_fit="joint", degree=degree,
                            ridge=LeaveOneOut())
    sensors = PointSensors((1, 5, 9, 13, 17), train.n_space)
    fp = pipeline.filter_params(models, train, sensors, 0.01, Tuning(state_prior=StatePrior("training-mean")))
    return train, models, sensors, fp


def test_filter_ridge_grid_too_high_is_extended_down_to_an_interior_choice():
    # the one-step test's data (degree 3 on five nodes over-fits without a ridge); the known-p KF's held-out
    # error has its minimum at 10^-2.5 on the default grid (measured: 0.0047 there, 0.0146 and 0.0054 beside)
    train, models, sensors, fp = _filter_setup(r=6, T=15, noise=0.05, b1=0.1)
    grid = (1e-2, 10**-1.5, 1e-1)
    choice = RomChoice(LinearInterpWeights(), "joint", degree=3, ridge=LeaveOneOut(grid, "filter"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", SelectionWarning)
        info = selection.refit_by_filter(models, train, sensors, fp, 0.01, choice, seed=5).polytopic.fit_info
    scores = info["loo_filter_error"]
    assert info["ridge"] == pytest.approx(10**-2.5) and min(scores) < info["ridge"] < min(grid)  # interior
    assert set(grid) < set(scores) and len(scores) == len(grid) + 2 and info["ridge"] == min(scores, key=scores.get)
    notes = info["selection_notes"]
    assert len(notes) == 1 and notes[0].startswith("ridge (leave-one-out filter error)")
    assert "the grid given was extended below its edge by 2 geometric steps" in notes[0] and "interior" in notes[0]
    # with the coordinate chosen too, the ridge grid is extended for every power alike, and the power's
    # choice is assessed on the best score of each
    both = RomChoice(LinearInterpWeights(), "joint", degree=3, ridge=LeaveOneOut(grid, "filter"),
                     coordinate=LeaveOneOut((1.0, -1.0), "filter"))
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", SelectionWarning)
        info2 = selection.refit_by_filter(models, train, sensors, fp, 0.01, both, seed=5).polytopic.fit_info
    assert set(info2["loo_filter_error"]) == set(scores)
    by_power = info2["loo_filter_error_by_power"]
    power_notes = [n for n in info2["selection_notes"] if n.startswith("parameter coordinate power")]
    assert len(power_notes) == 1 and f"{info2['power']:g} is at the" in power_notes[0]  # both powers are edges
    weak = abs(by_power["1"] - by_power["-1"]) <= WEAK_TOLERANCE * min(by_power.values())
    assert ("weakly determined" in power_notes[0]) == weak
    assert rec == []  # the power's edge is a note, never a warning (named coordinates, not a range)


# --- the lift's degree and features: notes, never extended -------------------------------------------


def test_lift_notes_an_edge_degree_and_weak_features_without_warning():
    """The lift's grids are categorical: noted, not extended, no warning.  Data of rank 4 with noise, lifted
    from 3 (2) modes: the quadratic features change the held-out error by 1% (0.08%), the degree by more."""
    train = _train(T=40)
    Z = train.snapshots + 1e-2 * np.random.default_rng(3).standard_normal(train.snapshots.shape)
    modes = np.linalg.svd(Z.reshape(-1, train.n_space).T, full_matrices=False)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", SelectionWarning)
        lift = fit_lift(Z, P, modes[:, :3], LeaveOneOut((1, 2, 3)), quadratic=LeaveOneOut(), label="my lift")
        inner = fit_lift(Z, P, modes[:, :2], LeaveOneOut((1, 2, 3)), quadratic=LeaveOneOut(), label="my lift")
    assert (lift.degree, lift.quadratic) == (1, False) and len(lift.notes) == 2
    deg, quad = lift.notes
    assert deg.startswith("my lift degree in p") and "1 is at the low edge of the grid tried, 1 .. 3" in deg
    assert "weakly determined" not in deg  # degree 2 and 3 reconstruct 12% and 150% worse
    assert quad.startswith("my lift quadratic features") and "False is weakly determined" in quad and "edge" not in quad
    assert inner.degree == 2 and len(inner.notes) == 1 and "quadratic features" in inner.notes[0]  # degree interior
    fixed = fit_lift(Z, P, modes[:, :3], 2)  # nothing chosen, nothing to say
    assert fixed.notes == ()


# --- the notes in the model file -----------------------------------------------------------------------


def test_notes_survive_a_save_load_round_trip_and_old_files_load(tmp_path):
    import h5py

    train = _train(r=6, T=15, noise=0.05, b1=0.1)  # the filter test's data: its ridge grid is extended
    sensors = PointSensors((1, 5, 9, 13, 17), train.n_space)
    rom = RomChoice(LinearInterpWeights(), "joint", degree=3, ridge=LeaveOneOut((1e-2, 10**-1.5, 1e-1), "filter"),
                    coordinate=LeaveOneOut((1.0, 0.0), "filter"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", SelectionWarning)  # notes only (the power's scores are within 0.6%)
        model = fit(train, 6, sensors, 0.01, Recipe(rom, recommended().tuning))
    notes = model.models.polytopic.fit_info["selection_notes"]
    assert len(notes) == 2 and notes[0].startswith("ridge") and "extended below" in notes[0]
    assert notes[1].startswith("parameter coordinate power") and "weakly determined" in notes[1]
    # the lifts' notes (here about errors at rounding level: rank 6 holds the data), replaced by known ones
    lift = dataclasses.replace(model.lifts["jkf"], notes=("a note on the degree", "one on the features"))
    model = dataclasses.replace(model, lifts={**model.lifts, "jkf": lift, "mkf": lift, "known-p-kf": lift})
    info = model.info()
    assert info["polytopic_fit"]["selection_notes"] == notes
    assert {k: v["selection_notes"] for k, v in info["lifts"].items()} == {k: list(v.notes) for k, v in model.lifts.items()}
    path = model.save(tmp_path / "m.h5")
    back = load(path)
    assert back.models.polytopic.fit_info["selection_notes"] == notes
    assert {k: v.notes for k, v in back.lifts.items()} == {k: v.notes for k, v in model.lifts.items()}
    assert back.lifts["mkf"].notes == ("a note on the degree", "one on the features")
    assert back.info()["lifts"] == info["lifts"]
    # a file written before the notes existed: no notes, still loads
    with h5py.File(path, "r+") as f:
        fi = json.loads(f["polytopic"].attrs["fit_info"])
        del fi["selection_notes"]
        f["polytopic"].attrs["fit_info"] = json.dumps(fi)
        for g in f["lifts"].values():
            if "notes" in g.attrs:
                del g.attrs["notes"]
    old = load(path)
    assert "selection_notes" not in old.models.polytopic.fit_info
    assert all(v.notes == () for v in old.lifts.values()) and old.info()["lifts"]["jkf"]["selection_notes"] == []
