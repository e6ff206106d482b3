"""The one place where Taichi is initialised (``ti.init`` is called here and nowhere else).

Everything that needs Taichi calls :func:`init` first; it is idempotent, so the
CLI, the API and the test suite can all call it.  The first call fixes the
architecture and thread count for the rest of the process.
"""

from __future__ import annotations

import os

from .config import PRECISIONS  # engine.precision

_STATE: dict = {}
_STARTS = [0]   # Taichi starts in this process (restart() makes every field before invalid)

ARCHES = ("cpu", "cuda")


class BackendError(RuntimeError):
    """Taichi could not be started as asked."""


def init(arch: str = "cpu", threads: int | None = None, debug: bool = False,
         precision: str = "float64"):
    """Initialise Taichi once per process and return the ``taichi`` module.

    arch: ``"cpu"`` (default, always available) or ``"cuda"``.
    threads: CPU threads (default: all cores; ``ACTIVEGRAN_THREADS`` overrides).
    precision: ``"float64"`` (default) or ``"float32"``, Taichi's default float type: that of
    every literal and of the grains' physics fields (:func:`real`); positions and boxes are
    float64 whatever it is.
    """
    if arch not in ARCHES:
        raise BackendError(f"unknown arch {arch!r}: choose one of {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise BackendError(f"unknown precision {precision!r}: choose one of "
                           f"{', '.join(PRECISIONS)}")
    if threads is None and os.environ.get("ACTIVEGRAN_THREADS"):
        threads = int(os.environ["ACTIVEGRAN_THREADS"])
    if _STATE:
        if _STATE["arch"] != arch:
            raise BackendError(
                f"Taichi already runs on {_STATE['arch']} in this process; "
                f"start a new process to use {arch}"
            )
        if _STATE["precision"] != precision:
            raise BackendError(
                f"Taichi already runs in {_STATE['precision']} in this process; "
                f"start a new process to use engine.precision = {precision}"
            )
        return _STATE["ti"]
    os.environ.setdefault("TI_LOG_LEVEL", "warn")
    try:
        import taichi as ti
    except ImportError as exc:  # pragma: no cover - taichi is a hard dependency
        raise BackendError("taichi is not installed: pip install 'taichi==1.7.4'") from exc
    # The offline cache of compiled kernels is shared by every process of the user.  Its
    # size-based cleaning deletes entries that another running process may be loading
    # (seen here as segfaults inside Taichi when sweeps, tests and runs overlap), so it is
    # never cleaned automatically; ACTIVEGRAN_CACHE_DIR gives a process a cache of its own
    # and ACTIVEGRAN_OFFLINE_CACHE=0 turns it off.
    fp = ti.f32 if precision == "float32" else ti.f64
    # IEEE arithmetic (no fast math): an expression gives the same bits wherever it is
    # compiled.  With fast math the compiler fused and reordered operations differently in
    # different kernels, and the two forms of the pair loop (each pair once, or from both
    # sides: activegran.forces) then differed in the last bits although they evaluate the
    # same expressions on the same numbers.
    kwargs = dict(default_fp=fp, default_ip=ti.i32, debug=debug, fast_math=False,
                  offline_cache=os.environ.get("ACTIVEGRAN_OFFLINE_CACHE", "1") != "0",
                  offline_cache_cleaning_policy="never",
                  kernel_profiler=bool(os.environ.get("ACTIVEGRAN_PROFILE")))
    if os.environ.get("ACTIVEGRAN_CACHE_DIR"):
        kwargs["offline_cache_file_path"] = os.environ["ACTIVEGRAN_CACHE_DIR"]
    # ACTIVEGRAN_QUICK_COMPILE=1 skips Taichi's own IR optimisation passes (LLVM still
    # optimises): kernels compile faster and run a little slower, with the same numbers
    # (IEEE arithmetic either way; docs/performance.md, "Compilation").  The test suite sets
    # it (tests/conftest.py: compilation is most of its time); runs, sweeps and benchmarks
    # leave it off.
    if os.environ.get("ACTIVEGRAN_QUICK_COMPILE", "0") not in ("", "0"):
        kwargs["advanced_optimization"] = False
    if arch == "cpu":
        if threads:
            kwargs["cpu_max_num_threads"] = int(threads)
        # Taichi splits every CPU loop into one chunk a thread, of at least 512 iterations,
        # and sizes a loop's tasks itself: both off, so that a loop over a few systems can
        # give each thread whole systems (Engine "systems" mode); the grain loops set their
        # chunks themselves (Engine.chunk_grains), other loops get tasks of 32 iterations
        kwargs.update(make_cpu_multithreading_loop=False, cpu_block_dim_adaptive=False)
        ti.init(arch=ti.cpu, **kwargs)
    else:
        ti.init(arch=ti.cuda, **kwargs)
        if ti.lang.impl.current_cfg().arch != ti.cuda:
            raise BackendError("CUDA was asked for but Taichi found no CUDA device: use --arch cpu")
    _STARTS[0] += 1
    _STATE.update(arch=arch, threads=threads, precision=precision, ti=ti)
    return ti


def ensure():
    """Taichi, started with the defaults (CPU, all cores) unless it runs already (on whatever
    arch and threads it was started with): what an Engine calls on first use."""
    return _STATE["ti"] if _STATE else init()


def restart(threads: int | None = None):
    """Stop Taichi and start it again on the same arch with ``threads`` CPU threads (for
    ``activegran bench``, which compares thread counts in one process).  Every field and
    Engine made before is invalid afterwards."""
    if not _STATE:
        return init(threads=threads)
    arch, precision = _STATE["arch"], _STATE["precision"]
    _STATE["ti"].reset()
    _STATE.clear()
    return init(arch=arch, threads=threads, precision=precision)


def cpu_threads() -> int:
    """The CPU threads Taichi runs loops on (1 before :func:`init` and on CUDA)."""
    if _STATE.get("arch") != "cpu":
        return 1
    return int(_STATE["ti"].lang.impl.current_cfg().cpu_max_num_threads)


def session() -> int:
    """Which start of Taichi in this process runs now (0: none yet): fields and kernels of an
    earlier one are invalid."""
    return _STARTS[0] if _STATE else 0


def current_arch() -> str | None:
    """The architecture Taichi was started on, or None before :func:`init`."""
    return _STATE.get("arch")


def current_precision() -> str:
    """The precision Taichi was started with (``"float64"`` before :func:`init`)."""
    return _STATE.get("precision", "float64")


def real():
    """The Taichi type of the grains' physics: ``ti.f64`` or ``ti.f32`` (``engine.precision``);
    positions, boxes, clocks and sums are ``ti.f64`` in both."""
    ti = ensure()
    return ti.f32 if current_precision() == "float32" else ti.f64
