"""The Burgers data cache key (``experiments.burgers.trajectory_key``) changes exactly when the data do.

A cached trajectory at p depends on every solver setting (``BurgersConfig``: grid, viscosities,
frequencies, forcing amplitude, time step, RK substeps and scheme), on the transient dropped, on
the number of snapshots kept (``n_keep``, from ``n_train_snapshots``, ``n_steps`` and the initial
conditions' offsets) and on p; it does not depend on the ROM, the sensors, the noise or the
tuning.  A key that ignores a field of the first kind would serve stale data; one that depends on
the second kind would simulate again for nothing.
"""

import dataclasses

import pytest

from dualest.experiments.burgers import BurgersStudy, trajectory_key
from dualest.tuning import MKFOptions, ProcessNoise, Tuning, recommended
from dualest.systems.burgers import BurgersConfig
from dualest.systems.timestepping import TABLEAUS

P = 0.3


def _perturbed(value, name):
    """Another valid value of a BurgersConfig field."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 2  # keeps n even
    if isinstance(value, float):
        return value * 1.25 + 0.01
    if isinstance(value, str) and name == "scheme":
        return next(s for s in sorted(TABLEAUS) if s != value)
    raise AssertionError(f"no rule to perturb BurgersConfig.{name} = {value!r}: add one")


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(BurgersConfig)])
def test_every_solver_setting_changes_the_key(field):
    study = BurgersStudy.quick()
    value = getattr(study.solver, field)
    solver = dataclasses.replace(study.solver, **{field: _perturbed(value, field)})
    other = dataclasses.replace(study, solver=solver)
    assert trajectory_key(other, P) != trajectory_key(study, P), f"BurgersConfig.{field} is not in the cache key"


def test_the_solver_fields_tested_are_all_of_them():
    names = {f.name for f in dataclasses.fields(BurgersConfig)}
    assert {"n", "length", "nu1", "nu2", "omega1", "omega2", "amplitude", "dt", "substeps", "scheme"} <= names


# Fields of the study the data depend on, with a change that changes the data (n_keep or the transient).
DATA_CHANGES = {
    "transient_time": 25.0,
    "n_train_snapshots": 601,  # n_keep = max(n_train_snapshots, max offset + n_steps): 500 -> 601
    "n_steps": 450,  # 500 -> 550
    "n_initial_conditions": 3,  # offsets j T / 3: max offset 100 -> 133 snapshots
}
# Fields the data do not depend on, with another valid value.
NON_DATA_CHANGES = {
    "name": "other",
    "rank": 6,
    "recipe": dataclasses.replace(recommended(), tuning=Tuning(process_noise=ProcessNoise(scale=3.0),
                                                               mkf=MKFOptions(param_noise="sensor"))),
    "n_sensors": 7,
    "noise_std": 0.2,
    "seed": 3,
    "noise_draws": 4,
    "p_tol": 0.05,
    "expected_min_error_ratio": 2.0,
    "expected_max_param_error": 0.5,
    "expected_max_known_p_ratio": 1.2,
    "compare_presets": ("paper",),
}
# Parameter lists: the key is per trajectory (its own p); the others matter only through n_keep.
LISTS = {"train_params", "test_params", "solver"}


def test_every_study_field_is_classified():
    names = {f.name for f in dataclasses.fields(BurgersStudy)}
    assert names == set(DATA_CHANGES) | set(NON_DATA_CHANGES) | LISTS, (
        "a new BurgersStudy field: decide whether the data depend on it and add it to this test"
    )


@pytest.mark.parametrize("field", sorted(DATA_CHANGES))
def test_study_fields_the_data_depend_on_change_the_key(field):
    study = BurgersStudy.quick()
    other = dataclasses.replace(study, **{field: DATA_CHANGES[field]})
    if field != "transient_time":
        assert other.n_keep != study.n_keep  # the change does change the data kept
    assert trajectory_key(other, P) != trajectory_key(study, P), f"{field} is not in the cache key"


@pytest.mark.parametrize("field", sorted(NON_DATA_CHANGES))
def test_fields_the_data_do_not_depend_on_leave_the_key(field):
    study = BurgersStudy.quick()
    other = dataclasses.replace(study, **{field: NON_DATA_CHANGES[field]})
    assert getattr(other, field) != getattr(study, field)
    assert trajectory_key(other, P) == trajectory_key(study, P), f"{field} changes the cache key"


def test_the_key_follows_p_and_n_keep_only():
    study = BurgersStudy.quick()
    keys = {p: trajectory_key(study, p) for p in study.all_params}
    assert len(set(keys.values())) == len(keys)  # one key per trajectory
    assert trajectory_key(study, 0.3) == trajectory_key(study, float("0.3"))
    # n_train_snapshots below n_keep does not change what is simulated: same key (the cache is reused)
    same = dataclasses.replace(study, n_train_snapshots=study.n_train_snapshots + 1)
    assert same.n_keep == study.n_keep
    assert trajectory_key(same, P) == trajectory_key(study, P)
    # another test parameter, same n_keep: the trajectory at P is unchanged
    more = dataclasses.replace(study, test_params=study.test_params + (0.9,))
    assert more.n_keep == study.n_keep
    assert trajectory_key(more, P) == trajectory_key(study, P)
