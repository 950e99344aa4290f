"""Full-order sweeps on a dask.distributed LocalCluster (``dualest.sweep``), a worker killed mid-case.

The sweep of the Burgers trajectories of a small study runs as tasks on two worker processes; one worker is
killed (SIGKILL) while it holds a case.  Afterwards every case is complete and valid (each cache file verifies
its checksum) and the data equal those of the serial run, to the bit: the scheduler reran the killed case
elsewhere and no half-written file was read.
"""

import os
import threading
from dataclasses import replace

import numpy as np
import pytest

from _shared import kill_a_busy_worker

from dualest.data import load_trajectories
from dualest.errors import ConfigError
from dualest.experiments.burgers import BurgersStudy, load_or_generate
from dualest.sweep import close_client, make_client, run_cases


def _square(x):
    return x * x


def _plus(x, earlier=0):
    return x + earlier


def test_a_sweep_survives_a_killed_worker(tmp_path):
    study = replace(BurgersStudy.quick(), train_params=(0.0, 0.5, 1.0), test_params=(0.3,), n_steps=50,
                    n_train_snapshots=60)  # two cases (batches of two trajectories)
    serial, _ = load_or_generate(study, tmp_path / "serial", log=lambda s: None)
    client, owned = make_client(workers=2)
    try:
        assert run_cases(_square, [1, 2, 3], client=client) == [1, 4, 9]
        # a case that waits for an earlier one gets its result: 1, 2 + 1, 3 + 1, 4 + 3
        assert run_cases(_plus, [1, 2, 3, 4], after=[None, 0, 0, 1], client=client) == [1, 3, 4, 7]
        pids = client.run(os.getpid)  # worker address -> process id
        result, logs = {}, []
        worker = threading.Thread(target=lambda: result.update(
            data=load_or_generate(study, tmp_path / "sweep", log=logs.append, batch=2, client=client)))
        worker.start()
        killed = kill_a_busy_worker(client, pids)
        worker.join(timeout=300)
        assert killed is not None, "no worker was ever seen holding a case"
        assert not worker.is_alive()
        data, cached = result["data"]
    finally:
        close_client(client)
    assert not cached
    np.testing.assert_array_equal(data.snapshots, serial.snapshots)
    np.testing.assert_array_equal(data.params, serial.params)
    files = sorted((tmp_path / "sweep" / "burgers").glob("*.nc"))
    assert len(files) == len(study.all_params)
    for f in files:
        load_trajectories(f)  # the checksum of every entry verifies


def test_client_options_are_checked():
    with pytest.raises(ConfigError, match="not both"):
        make_client(workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ConfigError, match="positive integer"):
        make_client(workers=0)
    assert run_cases(_square, [], workers=1) == []
    # the same submission on threads of this process
    assert run_cases(_plus, [1, 2, 3, 4], after=[None, 0, 0, 1], threads=2) == [1, 3, 4, 7]
    with pytest.raises(ConfigError, match="earlier one"):
        run_cases(_plus, [1, 2], after=[1, None], threads=2)
    with pytest.raises(ConfigError, match="2 entries for 3 cases"):
        run_cases(_plus, [1, 2, 3], after=[None, 0], threads=1)
    with pytest.raises(ConfigError, match="not both"):
        run_cases(_plus, [1], threads=1, workers=2)
    with pytest.raises(ConfigError, match="threads must be"):
        run_cases(_plus, [1], threads=0)
