"""Ablations: every study's named variants (what each changes), `run_ablation`'s table, `dualest ablate`."""

import math
import os
import subprocess
import sys
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from _shared import cli

from dualest.choice import LeaveOneOut
from dualest.data import TrajectorySet
from dualest.errors import ConfigError, OutputExistsError
from dualest.estimators.spec import LABELS
from dualest.experiments import REGISTRY, burgers, cylinder
from dualest.experiments.ablations import ablation_markdown, resolve, run_ablation
from dualest.experiments.variants import ABSENT, BASELINE, Variant, config_diff, select
from dualest.rom import RIDGE_GRID
from dualest.tuning import paper

HISTORY_WORDS = ("previous", "default", "session", "founding", "used to", "formerly")

# What each variant changes, as config_diff paths -> new values (ABSENT: a field its new part lacks).
BURGERS_CHANGES = {
    "leave-one-out-q": {"recipe.tuning.process_noise.source": "leave-one-out"},
    "linear-weights": {"recipe.rom.weights.type": "LinearInterpWeights", "recipe.rom.weights.eps": ABSENT},
    "linear-weights-leave-one-out-q": {"recipe.rom.weights.type": "LinearInterpWeights",
                                       "recipe.rom.weights.eps": ABSENT,
                                       "recipe.tuning.process_noise.source": "leave-one-out"},
    "recurrent-mkf": {"recipe.tuning.mkf.sensitivity": "recurrent"},
}

_LINEAR_RE = {"recipe.rom.coordinate": None}  # the recommended recipe's weights are at power 1 until chosen
_POD = {"recipe.tuning.reconstruction.kind": "pod", "recipe.tuning.reconstruction.degree": None,
        "recipe.tuning.reconstruction.quadratic": None}
_LATE = {"train_start": 10}
CYLINDER_CHANGES = {
    "linear-re": _LINEAR_RE,
    "linear-re-softmax": _LINEAR_RE | {"recipe.rom.weights.type": "SoftmaxWeights", "recipe.rom.weights.eps": 0.01},
    "linear-re-paper-mkf": _LINEAR_RE | {"recipe.tuning.mkf.sensitivity": "none"},
    "linear-re-zero-prior-pod": _LINEAR_RE | _POD | {"recipe.tuning.state_prior.start": "zero"},
    "linear-re-pod": _LINEAR_RE | _POD,
    "linear-re-zero-prior": _LINEAR_RE | {"recipe.tuning.state_prior.start": "zero"},
    "inverse-re": _LINEAR_RE | {"recipe.rom.weights.power": -1.0},
    "linear-lift": {"recipe.tuning.reconstruction.quadratic": False},
    "denoised-quadratic": {"recipe.tuning.reconstruction.kind": "denoised",
                           "recipe.tuning.reconstruction.quadratic": True},
    "lift-degree-2": {"recipe.tuning.reconstruction.degree": 2},
    "leave-one-out-q": {"recipe.tuning.process_noise.source": "leave-one-out"},
    "hand-picked-sensors": {"sensor_points": ((2.0, 0.6), (4.0, -0.6), (6.0, 0.0))},
    "near-sensors": {"sensor_points": ((1.5, 0.5), (3.0, -0.5), (4.5, 0.5))},
    "far-sensors": {"sensor_points": ((3.0, 0.8), (6.0, -0.8), (9.0, 0.8))},
    "late-windows": _LATE,
    "later-windows": {"train_start": 20},
    "late-windows-log-re-one-step-ridge": _LATE | _LINEAR_RE | {"recipe.rom.weights.power": 0.0,
                                                                "recipe.rom.ridge.criterion": "one-step",
                                                                "recipe.tuning.process_noise.scale": 1.0},
    "late-windows-linear-re": _LATE | _LINEAR_RE,
}
CYLINDER_PRESET = {"paper", "paper-leave-one-out-q"}  # the paper's recipe: checked against the preset


def _new_values(before, after) -> dict:
    return {k: new for k, (_, new) in config_diff(before, after).items()}


# ------------------------------------------------------------------ the variants themselves


def test_every_study_registers_its_variants_and_data_loader():
    none = {"burgers-drift", "cylinder-drift", "burgers-2p", "cylinder-2p"}  # no ablations: a p that changes; a vector p
    for name, entry in REGISTRY.items():
        if name in none:
            assert not entry.variants and entry.ablation_data is None, name
            with pytest.raises(ConfigError, match="has no ablation variants"):
                resolve(name)
            continue
        assert entry.variants and entry.ablation_data is not None, name
        assert all(k == v.name and isinstance(v, Variant) for k, v in entry.variants.items())
    assert REGISTRY["burgers"].variants is burgers.VARIANTS and REGISTRY["cylinder"].variants is cylinder.VARIANTS
    assert REGISTRY["cylinder"].param_label == "Re"


@pytest.mark.parametrize("study", sorted(REGISTRY))
def test_descriptions_are_one_plain_line_without_history(study):
    for v in REGISTRY[study].variants.values():
        assert "\n" not in v.description and len(v.description) < 200, v.name
        assert not any(w in v.description.lower() for w in HISTORY_WORDS), (v.name, v.description)


@pytest.mark.parametrize("size", ["quick", "full"])
def test_burgers_variants_change_exactly_what_they_say(size):
    base = getattr(REGISTRY["burgers"], size)()
    assert set(burgers.VARIANTS) == set(BURGERS_CHANGES)
    for name, v in burgers.VARIANTS.items():
        after = v.apply(base)
        assert _new_values(base, after) == BURGERS_CHANGES[name], name
        assert after.name == base.name and after.data_config() == base.data_config()  # same size, same data


@pytest.mark.parametrize("size", ["quick", "full"])
def test_cylinder_variants_change_exactly_what_they_say(size):
    base = getattr(REGISTRY["cylinder"], size)()
    assert set(cylinder.VARIANTS) == set(CYLINDER_CHANGES) | set(CYLINDER_PRESET)
    for name, v in cylinder.VARIANTS.items():
        after = v.apply(base)
        assert (after.name, after.fom, after.all_params, after.rank) == (base.name, base.fom, base.all_params, base.rank)
        if name in CYLINDER_PRESET:
            assert not {k for k in config_diff(base, after) if not k.startswith("recipe.")}, name
            continue
        assert _new_values(base, after) == CYLINDER_CHANGES[name], name
    assert cylinder.VARIANTS["paper"].apply(base).recipe == paper()
    p_loo = cylinder.VARIANTS["paper-leave-one-out-q"].apply(base).recipe
    assert _new_values(paper(), p_loo) == {"tuning.process_noise.source": "leave-one-out"}
    late = cylinder.VARIANTS["late-windows-log-re-one-step-ridge"].apply(base)
    assert late.recipe.rom.ridge == LeaveOneOut(RIDGE_GRID, "one-step") and late.recipe.rom.weights.power == 0.0


def test_unknown_variant_or_study_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown variant 'nope'; choose from leave-one-out-q"):
        select(burgers.VARIANTS, ["nope"])
    with pytest.raises(ConfigError, match="unknown variants 'a', 'b'"):
        run_ablation("burgers", quick=True, variants=["a", "b"], log=lambda m: None)  # refused before any data
    with pytest.raises(ConfigError, match="unknown study 'heat'"):
        run_ablation("heat", quick=True)
    with pytest.raises(ConfigError, match="named twice"):
        select(burgers.VARIANTS, ["recurrent-mkf", "recurrent-mkf"])
    with pytest.raises(ConfigError, match="variant name"):
        Variant(BASELINE, "the study itself", lambda c: c)
    with pytest.raises(ConfigError, match="one-line description"):
        Variant("two-lines", "a\nb", lambda c: c)


# ------------------------------------------------------------------ the cylinder's training windows


def test_cylinder_train_start_is_validated():
    q = cylinder.CylinderStudy.quick()
    assert q.train_start == 0 and q.to_dict()["train_start"] == 0
    for bad in (-1, 1.5, True, q.fom.n_snapshots - 1):
        with pytest.raises(ConfigError, match="train_start"):
            replace(q, train_start=bad)
    with pytest.raises(ConfigError, match="rank"):  # too few snapshots left for the rank
        replace(q, train_start=q.fom.n_snapshots - q.rank)


def test_cylinder_split_starts_the_training_windows_at_train_start_and_keeps_the_reference_runs():
    """No OpenFOAM: synthetic snapshots and shedding periods stand in for the cases."""
    q = cylinder.CylinderStudy.quick()
    late = cylinder.VARIANTS["late-windows"].apply(q)
    rng = np.random.default_rng(0)
    n_time = q.fom.n_snapshots
    data = TrajectorySet(rng.normal(size=(len(q.all_params), n_time, 6)), np.array(q.all_params), 0.25)
    runs = [SimpleNamespace(Re=p, strouhal=0.15 + 0.001 * p) for p in q.all_params]
    train0, refs0 = cylinder.split(q, data, runs)
    train, refs = cylinder.split(late, data, runs)
    idx = [q.all_params.index(p) for p in q.train_params]
    assert train0.n_time == n_time and train.n_time == n_time - 10
    np.testing.assert_array_equal(train.snapshots, data.snapshots[idx, 10:])
    np.testing.assert_array_equal(train.params, q.train_params)
    assert refs.n_steps == refs0.n_steps
    np.testing.assert_array_equal(refs.start, refs0.start)
    np.testing.assert_array_equal(refs.run_traj, refs0.run_traj)


def test_cylinder_ablation_needs_a_cache_folder():
    with pytest.raises(ConfigError, match="cache folder"):
        cylinder.ablation_data(cylinder.CylinderStudy.quick(), None)


def test_the_table_shows_the_noise_draw_columns_and_the_study_label():
    """The table builder alone, on synthetic rows (the cylinder's have several noise draws)."""
    base = cylinder.CylinderStudy.quick()
    tp = [float(p) for p in base.test_params]
    rows = []
    for i, est in enumerate(LABELS):
        for p in tp:
            row = {"estimator": est, "p": p, "rel_mse_mean_second_half": 1e-4 / (i + 1)}
            if est in ("jkf", "mkf"):
                row |= {"p_final_abs_error_max": 0.5, "p_convergence_time_max": math.inf if est == "mkf" else 3.0}
            rows.append(row)
    pooled = [{"estimator": e, "p": p, "ratio_pooled": 4.0} | ({"p_final_abs_error_max": 0.7} if e != "known-p-kf" else {})
              for e in ("jkf", "mkf", "known-p-kf") for p in tp]
    run = {"variant": "study", "description": "the study's own config", "changes": {}, "rows": rows,
           "noise_draws": {"n_draws": 2, "rows": pooled}, "sensors": [0, 1], "seconds": 1.0}
    text = ablation_markdown(base, [run], label="Re", command="dualest ablate cylinder --quick", engine="numba",
                             total_s=1.0, sensor_text=lambda idx: "[(1.0, 0.0)]")
    table = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(table) == len(LABELS)
    assert "pooled ratio, 2 draws" in text and "max abs Re error" in text and "Sensors at [(1.0, 0.0)]" in text
    jkf = next(line for line in table if "apROM-jKF" in line).split(" | ")
    assert jkf[3] == "2.0, 2.0" and jkf[6] == "4.0, 4.0" and jkf[7].startswith("0.7, 0.7")
    assert "never" in next(line for line in table if "apROM-mKF" in line)


@pytest.mark.slow
def test_cylinder_quick_ablation_runs_on_openfoam(tmp_path, cylinder_quick_cache):
    from _shared import require_openfoam

    require_openfoam()
    res = run_ablation("cylinder", quick=True, cache_dir=cylinder_quick_cache, out_file=tmp_path / "ablation.md",
                       variants=["hand-picked-sensors", "late-windows"], log=lambda m: None)
    assert [r["variant"] for r in res["runs"]] == [BASELINE, "hand-picked-sensors", "late-windows"]
    assert "Re" in (tmp_path / "ablation.md").read_text()


# ------------------------------------------------------------------ Burgers, run at quick size


@pytest.fixture(scope="module")
def cache(burgers_quick_reproduction):
    """The quick Burgers study's data cache: the session's ``reproduce burgers --quick`` (conftest.py) fills it,
    the ablations read the same data (they run the quick study's data config) instead of simulating it again."""
    return burgers_quick_reproduction[2]


@pytest.fixture(scope="module")
def burgers_ablation(tmp_path_factory, cache):
    out = tmp_path_factory.mktemp("ablation") / "burgers-ablation.md"
    return out, run_ablation("burgers", quick=True, cache_dir=cache, out_file=out, log=lambda m: None)


def _table(text: str) -> list[list[str]]:
    return [line.strip("| ").split(" | ") for line in text.splitlines() if line.startswith("| `")]


def _floats(cell: str) -> list[float]:
    return [float(v) for v in cell.split(", ")]


def test_every_burgers_variant_runs_and_the_table_has_one_finite_row_per_variant_and_estimator(burgers_ablation):
    out, res = burgers_ablation
    text = out.read_text()
    assert text == res["markdown"] and "`dualest ablate burgers --quick`" in text and "engine numba" in text
    names = [BASELINE, *burgers.VARIANTS]
    assert [r["variant"] for r in res["runs"]] == names
    table = _table(text)
    keys = [(row[0].strip("`"), row[1]) for row in table]
    assert sorted(keys) == sorted((n, label) for n in names for label in LABELS.values())
    n_test = len(burgers.BurgersStudy.quick().test_params)
    for row in table:
        mse = _floats(row[2])
        assert len(mse) == n_test and all(math.isfinite(v) and v > 0 for v in mse), row
        if row[1] != LABELS["rrom-kf"]:
            assert all(math.isfinite(v) and v > 0 for v in _floats(row[3])), row
        if row[1] in (LABELS["jkf"], LABELS["mkf"]):
            assert all(math.isfinite(v) and v >= 0 for v in _floats(row[4])), row
    for name in names:  # every variant's description and changes are listed under the table
        assert f"- `{name}`: " in text


def test_variants_share_the_data_and_noise(burgers_ablation):
    """A variant that changes only the mKF leaves every other estimator's numbers as they were."""
    _, res = burgers_ablation
    by = {r["variant"]: {(row["estimator"], row["p"]): row for row in r["rows"]} for r in res["runs"]}
    for key, row in by[BASELINE].items():
        if key[0] in ("rrom-kf", "jkf", "known-p-kf"):
            assert by["recurrent-mkf"][key]["rel_mse_mean_second_half"] == row["rel_mse_mean_second_half"]
    rob = {k: r["rel_mse_mean_second_half"] for k, r in by[BASELINE].items() if k[0] == "rrom-kf"}
    for v in burgers.VARIANTS:  # rROM-KF does not depend on any of the Burgers variants
        assert {k: r["rel_mse_mean_second_half"] for k, r in by[v].items() if k[0] == "rrom-kf"} == rob


def test_run_ablation_refuses_an_existing_file_unless_told(burgers_ablation, cache):
    out, _ = burgers_ablation
    before = out.read_text()
    with pytest.raises(OutputExistsError, match="already exists"):
        run_ablation("burgers", quick=True, cache_dir=cache, out_file=out, variants=[], log=lambda m: None)
    assert out.read_text() == before
    res = run_ablation("burgers", quick=True, cache_dir=cache, out_file=out, variants=[], overwrite=True,
                       log=lambda m: None)
    assert [r["variant"] for r in res["runs"]] == [BASELINE] and out.read_text() == res["markdown"]


def dualest(*args):
    return subprocess.run([sys.executable, "-m", "dualest", *args], capture_output=True, text=True, timeout=900,
                          env={**os.environ})


def test_cli_ablate_writes_the_file_and_refuses_to_overwrite_it(tmp_path, cache, burgers_ablation):
    out = tmp_path / "sub" / "ablation.md"
    args = ("ablate", "burgers", "--quick", "--variants", "linear-weights,recurrent-mkf", "--out", str(out),
            "--cache-dir", str(cache))
    res = dualest(*args)
    assert res.returncode == 0, res.stderr[-3000:]
    text = out.read_text()
    assert "`dualest ablate burgers --quick --variants linear-weights,recurrent-mkf`" in text
    assert {row[0].strip("`") for row in _table(text)} == {BASELINE, "linear-weights", "recurrent-mkf"}
    again = cli(*args)
    assert again.returncode == 2 and "already exists" in again.stderr and "Traceback" not in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1 and out.read_text() == text
    bad = cli("ablate", "burgers", "--quick", "--variants", "nope", "--out", str(tmp_path / "x.md"))
    assert bad.returncode == 2 and "unknown variant 'nope'" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.md").exists()
    bad = cli("ablate", "heat")
    assert bad.returncode == 2 and "unknown study 'heat'" in bad.stderr
