"""What the fit's steps hold beside the data on a long record (issue 32: peak memory at 10⁶ samples).

Measured with ``tracemalloc`` (NumPy reports its buffers to it): byte counts, not timings, so the
same on any machine.
"""

import tracemalloc

import numpy as np
import pytest

import ioc
from ioc.core.parallel import one_blas_thread
from ioc.data.simulate import TrajectorySpec, simulate_dataset
from ioc.statistics.offset import operating_point


def _long_dataset(samples):
    sc = ioc.get_scenario("f16-nondiagonal")
    expert, explore = sc.specs
    long = TrajectorySpec(explore.x0, samples * explore.dt, explore.dt, explore.probe, name=explore.name)
    return simulate_dataset(sc.system, sc.cost, (expert, long), sc.utility)


def _peak(fn):
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_operating_points_memory_grows_slower_than_the_data():
    # its gain regression's per-sample rows [X, 1, U - V] are folded a piece at a time into the jackknife
    # groups' factors; stacked (with the copies taken for their scale) they grew by about the data's size
    grow = {}
    with one_blas_thread():
        for samples in (60_000, 180_000):
            ds = _long_dataset(samples)
            data = sum(a.nbytes for tr in ds for a in (tr.t, tr.X, tr.U, tr.V, tr.xi) if a is not None)
            first = operating_point(ds)  # the input's hold resolved once (it is kept for the dataset)
            grow[samples] = data, _peak(lambda ds=ds: operating_point(ds))
            again = operating_point(ds)
            np.testing.assert_array_equal(again.x, first.x)
    (d0, p0), (d1, p1) = grow.values()
    assert p1 - p0 < 0.6 * (d1 - d0), grow


def test_operating_point_called_directly_runs_on_one_blas_thread(monkeypatch):
    # outside ioc.fit (which limits BLAS for the whole fit) it ran its QRs on every BLAS thread: 7-11 s of CPU
    # instead of about 1 s at 10^6 samples on a 2-core machine
    from threadpoolctl import threadpool_info

    import ioc.statistics.offset as offset

    seen = []
    work = offset._operating_point

    def spy(*args, **kwargs):
        seen.append([p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"])
        return work(*args, **kwargs)

    if not [p for p in threadpool_info() if p["user_api"] == "blas"]:
        pytest.skip("threadpoolctl sees no BLAS library here")
    monkeypatch.setattr(offset, "_operating_point", spy)
    offset.operating_point(ioc.get_scenario("f16-nondiagonal").dataset())
    assert seen and seen[0] and all(n == 1 for n in seen[0])


def test_the_statistics_hold_fresh_noise_for_a_few_chunks_not_the_record(monkeypatch):
    # the fresh-noise draws are made per block of a chunk's samples and were kept for 48 blocks: the whole
    # record's (40 bytes a sample at n = 3, m = 1) up to 2·10⁶ samples; chunks walk forwards, so a block
    # before the current chunk's stencil is never read again
    import ioc.statistics.blocks as blocks
    from ioc.statistics.blocks import compute_statistics
    from ioc.statistics.noise import estimate_noise

    # both halves on this thread (the same statistics to the bit): a second thread's lag would move the peak
    monkeypatch.setattr(blocks, "THREADED_SAMPLES", 10 ** 12)
    grow, stats = {}, {}
    with one_blas_thread():
        for samples in (60_000, 180_000):
            ds = _long_dataset(samples)
            data = sum(a.nbytes for tr in ds for a in (tr.t, tr.X, tr.U, tr.V, tr.xi) if a is not None)
            noise = estimate_noise(ds)  # given: the accumulation's own memory alone is measured
            first = compute_statistics(ds, noise=noise)  # the dataset's cached arrays made (its U - V, its hold)
            grow[samples] = data, _peak(lambda ds=ds, noise=noise, samples=samples: stats.update(
                {samples: compute_statistics(ds, noise=noise)}))
            # the draws are the same however long they are kept
            np.testing.assert_array_equal(stats[samples].windows_noise, first.windows_noise)
            np.testing.assert_array_equal(stats[samples].specification_antithetic, first.specification_antithetic)
    (d0, p0), (d1, p1) = grow.values()
    assert p1 - p0 < 0.3 * (d1 - d0), grow
