"""The toolkit's shipped real records (`sindyc_ev.data`): Cascaded Tanks with its provenance, EMPS from a
user-supplied folder (issue 23, item 7)."""

import hashlib

import numpy as np
import pytest

from sindyc_ev.data import CASCADED_TANKS_SHA256, benchmark_rmse, cascaded_tanks, data_file, emps
from sindyc_ev.errors import DataError, MissingFileError
from sindyc_ev.identification.logs import read_log


def test_cascaded_tanks_is_the_published_file_with_its_licence():
    path = data_file("cascaded_tanks", "dataBenchmark.csv")
    assert (
        hashlib.sha256(path.read_bytes()).hexdigest()
        == "ef2388ed822f3aef4aa80d6b0f2b466dd80b361786b3eafc7a2957c31ea323a7"
        == CASCADED_TANKS_SHA256
    )
    assert "CC BY-SA 4.0" in data_file("cascaded_tanks", "LICENSE").read_text()
    assert "10.4121/12960104" in data_file("cascaded_tanks", "PROVENANCE.md").read_text()


def test_cascaded_tanks_official_split():
    b = cascaded_tanks()
    # the benchmark's description: 1024 samples per record at Ts = 4 s, levels read by a 0..10 V sensor
    assert b.train.y.shape == b.test.y.shape == (1024, 1) and b.dt_s == 4.0 and b.n_init == 5
    assert b.train.time_s[-1] == 4.0 * 1023 and 0.0 <= b.test.y.min() and b.test.y.max() <= 10.0
    assert not np.array_equal(b.train.y, b.test.y)
    y = b.test.y
    assert benchmark_rmse(b, y, y) == 0.0
    shifted = y + 0.25
    shifted[:5] = 100.0  # the initialisation window is not scored
    assert benchmark_rmse(b, y, shifted) == pytest.approx(0.25)
    assert benchmark_rmse(b, y, np.full_like(y, np.nan)) == np.inf


def test_records_are_logs_identify_reads(tmp_path):
    from sindyc_ev import System

    train, test = cascaded_tanks().write_csv(tmp_path)
    tank = System("tank1", states=[("h2_v", "V")], inputs=[("u_v", "V")], rhs=lambda x, u, p: [0.0 * x[0]])
    [tr] = read_log(test, tank)
    assert tr.time_s.size == 1024 and np.array_equal(tr["h2_v"], cascaded_tanks().test.y[:, 0])


def test_emps_is_read_from_a_user_folder_and_says_where_to_get_it(tmp_path):
    with pytest.raises(MissingFileError, match="nonlinearbenchmark.org"):
        emps(tmp_path)


def _write_emps(folder, steps_s):
    from scipy.io import savemat

    for stem, step in zip(("DATA_EMPS", "DATA_EMPS_PULSES"), steps_s):
        n = 50
        savemat(
            folder / f"{stem}.mat",
            {"t": step * np.arange(n)[:, None], "vir": np.ones((n, 1)), "qm": np.linspace(0, 0.1, n)[:, None]},
        )


def test_emps_records_are_on_the_nominal_1_khz_grid(tmp_path):
    _write_emps(tmp_path, (0.999984e-3, 1.00001e-3))  # the two files' t drift apart, as the published ones do
    b = emps(tmp_path)
    assert b.dt_s == 1e-3
    assert np.array_equal(b.train.time_s, 1e-3 * np.arange(50)) and np.array_equal(b.test.time_s, b.train.time_s)
    _write_emps(tmp_path, (1e-3, 2e-3))
    with pytest.raises(DataError, match="not the benchmark's 0.001 s"):
        emps(tmp_path)


def test_the_shipped_system_files_are_data_only_with_the_benchmarks_names():
    from sindyc_ev.data import systems

    assert not systems.tanks.has_model and not systems.emps.has_model
    assert systems.tanks.enforced_bounds["h1_v"] == systems.tanks.enforced_bounds["h2_v"] == (0.0, 10.0)
    assert cascaded_tanks().train.output_names == ("h2_v",) and systems.emps.kinematics == {"qm_m": "v_mps"}
