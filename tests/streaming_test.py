"""Streamed statistics (issue 14): a log read in record batches equals the whole log read into memory."""

import numpy as np
import pytest

import ioc
import ioc.statistics.blocks as st
from ioc.data.dataset import Dataset
from ioc.data.model import Trajectory
from ioc.data.scaling import Scaling
from ioc.io import write_csv
from ioc.statistics.moments import choose_rule
from ioc.statistics.noise import estimate_noise
from ioc.statistics.streamed import stream_statistics

FIELDS = ("windows_noise", "windows_quad", "windows_corrected", "windows_renoised", "utility_renoised",
          "utility_noise", "gain_noise", "linear", "linear_noise", "linear_quad", "linear_renoised", "linear_corrected")


def _close(a, b, rtol):
    """The statistics ``a`` and ``b`` agree: every factor to ``rtol`` of its size, the blocks' row counts exactly."""
    for k in FIELDS:
        x, y = getattr(a, k), getattr(b, k)
        assert x.shape == y.shape, k
        if x.size:
            np.testing.assert_allclose(y, x, rtol=0, atol=rtol * np.abs(x).max(), err_msg=k)
    for k in ("windows", "utility", "gain"):
        fa, fb = getattr(a, k), getattr(b, k)
        np.testing.assert_array_equal(fa.rows, fb.rows)
        np.testing.assert_allclose(fb.total, fa.total, rtol=0, atol=rtol * np.abs(fa.total).max(), err_msg=k)
        for p, q in zip(fa.blocks, fb.blocks):
            if p.size:
                np.testing.assert_allclose(q, p, rtol=0, atol=rtol * np.abs(p).max(), err_msg=k)
    assert (a.rule, a.blocks, a.samples, a.exploratory_utility, a.has_probe) == \
        (b.rule, b.blocks, b.samples, b.exploratory_utility, b.has_probe)
    np.testing.assert_array_equal(a.block_trajectory, b.block_trajectory)
    np.testing.assert_array_equal(a.block_first_sample, b.block_first_sample)


@pytest.mark.parametrize("threaded", [False, True])
@pytest.mark.parametrize("name, window", [("f16-nondiagonal", 10), ("f16-nondiagonal", 7),
                                          ("dc-servo-200hz-expert-utility", 1)])
def test_accumulator_fed_in_stretches_equals_the_whole_trajectory(monkeypatch, name, window, threaded):
    """Chunks of 16 windows, stretches of 1-300 samples: the same rows, so the same factors bit for bit.

    ``threaded``: the whole data's fresh-noise half folded on a second thread (as for large data).
    """
    monkeypatch.setattr(st, "CHUNK_WINDOWS", 16)
    monkeypatch.setattr(st, "THREADED_SAMPLES", 0 if threaded else 10**12)
    monkeypatch.setattr(st, "capacity", lambda: 2.0)  # a core idle beside this one, whatever the machine's load
    ds = ioc.get_scenario(name).dataset(noise=0.01)
    whole = st.compute_statistics(ds, window, target_blocks=5)
    noise = estimate_noise(ds)
    acc = st.StatisticsAccumulator(ds.n, ds.m, ds.is_discrete, window, 0)
    counts = np.array([(tr.k - 1) // window for tr in ds])
    rng = np.random.default_rng(1)
    for idx, (tr, edges) in enumerate(zip(ds, st.block_bounds(counts, 5))):
        acc.begin(idx, tr.k, edges, choose_rule(tr, window, "auto", ds.is_discrete), noise.x[idx], noise.u[idx],
                  noise.xi[idx] if tr.xi is not None else 0.0, tr.is_exploratory)
        i = 0
        while i < tr.k:
            j = min(tr.k, i + int(rng.integers(1, 300)))
            acc.feed(tr.t[i:j], tr.X[i:j], tr.U[i:j], None if tr.V is None else tr.V[i:j],
                     None if tr.xi is None else tr.xi[i:j])
            i = j
        acc.end()
    fed = acc.finish(ds.dt, noise, ds.n_samples, ds.has_probe, [tr.name for tr in ds])
    _close(whole, fed, 0.0)



def test_a_busy_machine_folds_both_halves_of_the_accumulation_on_one_thread(monkeypatch):
    """No second thread where no core is idle beside this one (``parallel.capacity``): the same factors to the bit."""
    import threading

    started, real = [], threading.Thread.start

    def start(self):
        started.append(self.name)
        return real(self)

    monkeypatch.setattr(threading.Thread, "start", start)
    monkeypatch.setattr(st, "THREADED_SAMPLES", 0)
    ds = ioc.get_scenario("f16-nondiagonal").dataset(noise=0.01)
    got = {}
    for cores in (1.0, 2.0):
        monkeypatch.setattr(st, "capacity", lambda cores=cores: cores)
        started.clear()
        got[cores] = st.compute_statistics(ds, 10)
        assert ("ioc-fresh-rows" in started) == (cores >= 2), (cores, started)
    _close(got[1.0], got[2.0], 0.0)


def _units(ds, scale):
    """``ds`` with the states in other units (so that the fit's scaling is not the identity)."""
    return Dataset(tuple(Trajectory(tr.t, tr.X * scale, tr.U, tr.V, tr.xi, name=tr.name) for tr in ds), ds.system)


def _files(ds, tmp_path, kind):
    """One file per trajectory (CSV or Parquet) in a directory."""
    out = tmp_path / kind
    out.mkdir()
    for tr in ds:
        path = out / f"{tr.name}.csv"
        write_csv(Dataset((tr,)), path)
        if kind == "parquet":
            import pyarrow.csv as pacsv
            import pyarrow.parquet as pq

            table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(column_types={"trajectory": "string"}))
            pq.write_table(table, out / f"{tr.name}.parquet", row_group_size=700)
            path.unlink()
    return out


@pytest.fixture(scope="module")
def noisy():
    return _units(ioc.get_scenario("f16-nondiagonal").dataset(noise=0.01), 1e3)


@pytest.mark.parametrize("kind, segments", [("csv", False), ("parquet", False), ("parquet", True)])
def test_streamed_statistics_equal_the_in_memory_ones(monkeypatch, tmp_path, noisy, kind, segments):
    """Batches of 500 rows, chunks of 16 windows, three files: the statistics and the fit of the whole data.

    ``segments``: the noise read off ten segments of each trajectory (as beyond 2e5 samples), not all of it.
    """
    import ioc.data.formats.batches as batches
    import ioc.statistics.noise

    monkeypatch.setattr(batches, "BATCH_ROWS", 500)
    monkeypatch.setattr(st, "CHUNK_WINDOWS", 16)
    if segments:
        monkeypatch.setattr(ioc.statistics.noise, "MAX_SAMPLES", 300)
    folder = _files(noisy, tmp_path, kind)
    data = ioc.read_csv(folder)
    scaling = Scaling.decades(data)
    assert not scaling.is_identity
    streamed = stream_statistics(folder, 10, progress=False)
    np.testing.assert_array_equal(streamed.scaling.dx, scaling.dx)
    assert (streamed.scaling.c, list(streamed.scaling.du)) == (scaling.c, list(scaling.du))
    whole = st.compute_statistics(scaling.dataset(data), 10)
    _close(whole, streamed.statistics, 1e-12)
    for a, b in ((whole.noise.x, streamed.statistics.noise.x), (whole.noise.u, streamed.statistics.noise.u),
                 (whole.noise.xi, streamed.statistics.noise.xi)):
        np.testing.assert_allclose(b, a, rtol=1e-9)
    for method in ("oneshot", "hippocampal"):
        _same_fit(data, folder, method)


def _same_fit(data, source, method, **kw):
    """The method on the data in memory and streamed from ``source``: the same answer, or the same refusal."""
    def run(*args, **kwargs):
        try:
            return ioc.fit(*args, **kwargs)
        except ioc.IOCError as exc:
            return type(exc), str(exc)

    mem, res = run(data, method), run(source, method, backend="stream", **kw)
    if isinstance(mem, tuple):
        assert isinstance(res, tuple) and res[0] is mem[0], (mem, res)
        return
    np.testing.assert_allclose(res.S, mem.S, rtol=1e-9, atol=1e-9 * np.abs(mem.S).max())
    np.testing.assert_allclose(res.R, mem.R, rtol=1e-9)
    assert res.converged == mem.converged


def test_streamed_path_refuses_what_it_cannot_do(tmp_path, noisy):
    path = tmp_path / "d.csv"
    write_csv(noisy, path)
    with pytest.raises(ioc.InputError, match="needs the raw samples"):
        ioc.fit(path, "trajectory", noisy.system, backend="stream")
    with pytest.raises(ioc.InputError, match="backend must be"):
        ioc.fit(path, "oneshot", backend="spark")
    lines = path.read_text().splitlines()
    header, body = lines[0], lines[1:]
    # trajectory rows not together: streamed, a log is read once and in order
    mixed = tmp_path / "mixed.csv"
    k = len(body) // 4
    mixed.write_text("\n".join([header] + body[:k] + body[-5:] + body[k:-5]) + "\n")
    with pytest.raises(ioc.InputError, match="are not together"):
        ioc.fit(mixed, "oneshot", backend="stream")
    # a bad cell: the same exact line and column as the whole-file reader names
    bad = tmp_path / "bad.csv"
    body[1234] = body[1234].replace(",", ",1.2.3,", 1).replace(",1.2.3,", ",", 1)
    cells = body[1234].split(",")
    cells[3] = "1.2.3"
    body[1234] = ",".join(cells)
    bad.write_text("\n".join([header] + body) + "\n")
    with pytest.raises(ioc.InputError) as whole:
        ioc.read_csv(bad)
    with pytest.raises(ioc.InputError) as streamed:
        ioc.fit(bad, "oneshot", backend="stream")
    assert str(streamed.value) == str(whole.value) and "line 1236" in str(whole.value)


def test_dask_local_cluster_equals_the_local_stream(tmp_path, noisy):
    """Each file's statistics on a worker, merged by a tree of QR reductions: the local answer to rounding."""
    distributed = pytest.importorskip("dask.distributed")
    folder = _files(noisy, tmp_path, "parquet")
    local = stream_statistics(folder, 10, progress=False)
    with distributed.LocalCluster(n_workers=2, processes=False, threads_per_worker=1,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = stream_statistics(folder, 10, client=client, progress=False)
        res = ioc.fit(str(folder / "*.parquet"), "oneshot", backend="dask", scheduler=client)
    _close(local.statistics, remote.statistics, 1e-12)
    mem = ioc.fit(ioc.read_csv(folder), "oneshot")
    np.testing.assert_allclose(res.S, mem.S, rtol=1e-9, atol=1e-9 * np.abs(mem.S).max())


def test_command_line_backends(tmp_path, noisy, capsys):
    from ioc.apps.cli import main

    path = tmp_path / "d.csv"
    write_csv(noisy, path)
    assert main(["fit", str(path), "--method", "oneshot", "--backend", "stream", "--json", str(tmp_path / "s.json"),
                 "--quiet"]) == 0
    assert main(["fit", str(path), "--method", "oneshot", "--json", str(tmp_path / "m.json"), "--quiet"]) == 0
    import json

    streamed, memory = (json.loads((tmp_path / f).read_text()) for f in ("s.json", "m.json"))
    np.testing.assert_allclose(np.array(streamed["S"]), np.array(memory["S"]), rtol=1e-9, atol=1e-12)
    assert main(["fit", str(path), "--method", "oneshot", "--scheduler", "tcp://127.0.0.1:1", "--quiet"]) == 2
    assert "--scheduler applies to --backend dask only" in capsys.readouterr().err


def test_an_error_in_either_half_of_the_accumulation_is_raised_not_hung(monkeypatch):
    """The fresh-noise rows run on a second thread: a failure there, or on the main thread, ends both."""
    import ioc.statistics.noise

    monkeypatch.setattr(st, "THREADED_SAMPLES", 0)
    monkeypatch.setattr(st, "capacity", lambda: 2.0)  # as on an idle machine
    ds = ioc.get_scenario("f16-nondiagonal").dataset(noise=0.01)

    def broken(*args):
        raise ValueError("noise estimate broke")

    with monkeypatch.context() as mp:
        mp.setattr(st, "differences", broken)  # where the accumulation looks it up
        with pytest.raises(ValueError, match="noise estimate broke"):
            st.compute_statistics(ds, 10)
    calls = []
    real = st.StatisticsAccumulator.data_rows

    def fails_late(self, *args):
        calls.append(1)
        if len(calls) == 3:
            raise ValueError("data rows broke")
        return real(self, *args)

    monkeypatch.setattr(st, "CHUNK_WINDOWS", 16)
    with monkeypatch.context() as mp:
        mp.setattr(st.StatisticsAccumulator, "data_rows", fails_late)
        with pytest.raises(ValueError, match="data rows broke"):
            st.compute_statistics(ds, 10)
    real_fresh = st.StatisticsAccumulator.fresh_rows
    with monkeypatch.context() as mp:
        mp.setattr(st.StatisticsAccumulator, "fresh_rows",
                   lambda self, chunk: (_ for _ in ()).throw(ValueError("fresh rows broke")))
        with pytest.raises(ValueError, match="fresh rows broke"):
            st.compute_statistics(ds, 10)
    assert real_fresh is st.StatisticsAccumulator.fresh_rows
    # and the statistics afterwards are those of a clean run (no state left behind)
    _close(st.compute_statistics(ds, 10), st.compute_statistics(ds, 10), 0.0)


@pytest.mark.parametrize("case", ["comment with the header's cells", "xi of spaces", "both, gzip"])
def test_files_pyarrow_alone_misreads_are_read_whole_and_streamed(tmp_path, case):
    """A comment line with as many cells as the header, an xi cell of only spaces: one streamed reader."""
    import gzip

    from ioc.data.formats import read_batches

    rows = [f"{'a' if i < 7 else 'b'},{0.1 * i!r},{i},{2 * i},{-i},{'' if i % 3 else repr(0.5 * i)}" for i in range(12)]
    if case != "xi of spaces":
        rows.insert(4, "# a, comment, with, as many, cells, as the header")
        rows.insert(9, "  #b,1,2,3,4,5")
    if case != "comment with the header's cells":
        rows = [r + "   " if r.endswith(",") else r for r in rows]
        rows[1] = rows[1].rsplit(",", 1)[0] + ", \t "
    text = ("trajectory,t,x1,x2,u1,xi\n" + "\n".join(rows) + "\n").encode()
    p = tmp_path / ("d.csv.gz" if "gzip" in case else "d.csv")
    p.write_bytes(gzip.compress(text) if "gzip" in case else text)
    t = 0.1 * np.arange(12)
    xi = np.array([np.nan if i % 3 else 0.5 * i for i in range(12)])
    whole = ioc.io.read_csv(p)
    assert [tr.name for tr in whole] == ["a", "b"]
    np.testing.assert_array_equal(np.concatenate([tr.t for tr in whole]), t)
    np.testing.assert_array_equal(np.concatenate([tr.xi for tr in whole]), xi)
    np.testing.assert_array_equal(np.concatenate([tr.X[:, 1] for tr in whole]), 2 * np.arange(12))
    batches = list(read_batches(p, "d.csv", "0"))
    data = np.concatenate([b.data for b in batches])
    np.testing.assert_array_equal(data[:, 0], t)
    np.testing.assert_array_equal(data[:, -1], xi)
    names = np.concatenate([np.array(b.ids)[b.codes] for b in batches])
    assert list(names) == ["a"] * 7 + ["b"] * 5
    bad = text.replace(b",8,16,", b",8,1 6,")  # a bad cell after the comments: still named exactly
    (tmp_path / "bad.csv").write_bytes(bad)
    line = 1 + bad.split(b"\n").index(next(ln for ln in bad.split(b"\n") if b"1 6" in ln))
    for read in (ioc.io.read_csv, lambda q: list(read_batches(q, "bad.csv", "0"))):
        with pytest.raises(ioc.InputError, match=f"line {line}, column 'x2': '1 6' is not a number"):
            read(tmp_path / "bad.csv")


@pytest.mark.parametrize("budget", [None, 0, 60_000])
def test_a_streamed_log_is_parsed_once(monkeypatch, tmp_path, noisy, budget):
    """Each file is parsed once, its rows kept on disk for the later passes (issue 32); with no room for them
    (``budget`` 0, or room for the first file only) the later passes parse the files again. The statistics
    are the same either way."""
    import ioc.data.formats.batches as batches
    import ioc.statistics.streamed as streamed

    monkeypatch.setattr(batches, "BATCH_ROWS", 500)
    folder = _files(noisy, tmp_path, "csv")
    reference = stream_statistics(folder, 10, client=None, progress=False)
    parsed = []
    read = streamed.read_batches

    def counted(path, *args, **kwargs):
        parsed.append(str(path))
        return read(path, *args, **kwargs)

    monkeypatch.setattr(streamed, "read_batches", counted)
    if budget is not None:
        monkeypatch.setattr(streamed, "SPILL_BYTES", budget)
    got = stream_statistics(folder, 10, progress=False)
    files = sorted(str(p) for p in folder.iterdir())
    assert sorted(set(parsed)) == files
    assert len(parsed) == {None: len(files), 0: 3 * len(files), 60_000: len(files) + 2}[budget]
    _close(reference.statistics, got.statistics, 0.0)


def test_streamed_coloured_noise_shares_its_correlation_over_the_files(tmp_path):
    """AR(1) noise, one file per trajectory: the coloured-noise fit's φ, one per channel over the trajectories, is
    chosen once every file is read, so the streamed levels are the in-memory ones."""
    from scipy.signal import lfilter

    clean = ioc.get_scenario("f16-nondiagonal").dataset(noise=0.0)
    rng = np.random.default_rng(3)
    trajectories = []
    for tr in clean:
        e = lfilter([np.sqrt(1 - 0.9 ** 2)], [1.0, -0.9], rng.standard_normal(tr.X.shape), axis=0)
        trajectories.append(Trajectory(tr.t, tr.X + 0.01 * np.std(tr.X, axis=0) * e, tr.U, tr.V, tr.xi, name=tr.name))
    data = Dataset(tuple(trajectories), clean.system)
    streamed = stream_statistics(_files(data, tmp_path, "csv"), 10, progress=False)
    whole = estimate_noise(streamed.scaling.dataset(data))
    assert len(data) > 1
    np.testing.assert_allclose(streamed.statistics.noise.x, whole.x, rtol=1e-9)
    np.testing.assert_allclose(streamed.statistics.noise.u, whole.u, rtol=1e-9)
