"""The worker pool that sweeps and test suites share: independent runs on
forked worker processes, in this process (one worker) or on a Dask
scheduler (:func:`run_all`), each worker with one FMU for all its runs
(:func:`worker_plant`) and one BLAS thread (:func:`one_blas_thread`)."""

from __future__ import annotations

_PLANT = None


def worker_plant(fmi_version: int = 3):
    """One FMU per worker process, reset between points."""
    global _PLANT
    if _PLANT is None:
        import atexit
        from multiprocessing import util

        from plant_fmu.fmu import PlantFMU

        _PLANT = PlantFMU(fmi_version=fmi_version)
        # its extracted FMU folder goes with the process: a pool worker ends through multiprocessing's exit
        # function (its finalizers run, atexit's do not), the parent or a Dask worker through atexit
        util.Finalize(None, _PLANT.close, exitpriority=10)
        atexit.register(_PLANT.close)
    return _PLANT


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the parent, which keeps the finished points,
    and die at once on the parent's SIGTERM (not through its handler)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


_BLAS_LIMIT = None


def one_blas_thread() -> None:
    """One BLAS thread in this process. A point's linear algebra (the spectral
    radius) is tiny, and OpenBLAS's idle threads spin on the cores the other
    workers need: with two workers on two cores each point took twice as
    long. threadpoolctl finds and sets the loaded BLAS library's pool."""
    global _BLAS_LIMIT
    if _BLAS_LIMIT is None:
        from threadpoolctl import threadpool_limits

        _BLAS_LIMIT = threadpool_limits(limits=1, user_api="blas")


def run_all(fn, todo: list, take, workers: int = 1, dask_address: str | None = None) -> None:
    """``take(*fn(item))`` for every item, as each finishes: on a Dask
    scheduler, in this process (one worker), or on a pool of forked
    workers that ignore Ctrl-C (the parent keeps what finished; the rest is
    cancelled and the interrupt propagates). What sweeps and ``hil test`` share."""
    if not todo:
        return
    if dask_address:
        from distributed import Client, as_completed

        with Client(dask_address, timeout="10s") as client:
            for fut in as_completed(client.map(fn, todo, pure=False)):
                take(*fut.result())
    elif min(workers, len(todo)) <= 1:
        for item in todo:
            take(*fn(item))
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        # fork: the workers inherit the imports (spawn re-imports numpy, scipy, fmpy: seconds per worker)
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=mp.get_context("fork"),
                                    initializer=_ignore_sigint) as pool:
            futures = [pool.submit(fn, item) for item in todo]
            try:
                for fut in cf.as_completed(futures):
                    take(*fut.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
