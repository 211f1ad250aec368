"""services/supervisor/tracefile.py: trace.npz written fast, read back by np.load unchanged."""

import numpy as np

from vicmpc.services.supervisor.tracefile import write_trace


def test_written_trace_reads_back_equal_with_nan_and_shapes_kept(tmp_path):
    rng = np.random.default_rng(0)
    trace = {"t": np.arange(5) * 1e-3, "K_d": rng.normal(size=(5, 6, 6)),
             "v": np.array([[1.0, np.nan], [2.0, 3.0]]), "gain_source": np.arange(5, dtype=int)}
    path = tmp_path / "trace.npz"
    write_trace(path, trace)
    loaded = np.load(path)
    assert sorted(loaded.files) == sorted(trace)
    for name, value in trace.items():
        assert loaded[name].dtype == value.dtype and loaded[name].shape == value.shape
        np.testing.assert_array_equal(loaded[name], value)
    assert not (tmp_path / "trace.npz.partial").exists()


def test_written_trace_is_compressed(tmp_path):
    trace = {"zeros": np.zeros((20000, 36))}
    write_trace(tmp_path / "trace.npz", trace)
    assert (tmp_path / "trace.npz").stat().st_size < trace["zeros"].nbytes / 50
