"""``talus warmup``: compile every cached numba kernel once, so that later processes load
it from numba's disk cache instead of compiling it.

Without the cache a process compiles the kernels it calls when it first calls them: the
warm-up's set takes about 11 s on the 2-core development VM, against 0.6 s to load it
from the cache, and a new ``serve --simulate`` had its worker ready after 14-16 s instead
of 5-6 s. The container image runs this command at build time, so that a new container
starts warm (Dockerfile, README).

numba keeps a kernel's machine code in ``NUMBA_CACHE_DIR`` (else next to its source, else
``~/.cache/numba``) under the contents of its source file, its argument types and the CPU it
was compiled for; the live worker's fused frame steps are first generated as source into
``$TALUS_CACHE_DIR/fused`` (:mod:`server.live.frames.fused`). A kernel is cached only for the
argument types it was called with, so :func:`warm_up` calls each one through the code the
service runs (the worker's own warm-up, the simulator, the exports, ...), on a few samples.
The cache is filed under each source file's path, so it serves the processes that import
the same copy of the package (the image sets ``PYTHONSAFEPATH`` so that ``python -m``
children do not import the copy in their working directory instead).

::

    talus warmup            # compile what is missing; say what came from the cache
    talus warmup --check    # exit 1 if any kernel had to be compiled (a cold cache)
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from dataclasses import dataclass, field

from server.cli.commands import _common

EXAMPLE = "NUMBA_CACHE_DIR=/opt/talus/cache/numba talus warmup && talus warmup --check"

#: The shipped modules that define ``cache=True`` kernels (a test keeps this list complete).
CACHED_MODULES = (
    "estimation._kernels", "estimation.intervals", "estimation.consistency",
    "estimation.conformal", "estimation.identify.excitation", "estimation.sim._kernel",
    "sessions.exports", "server.live.frames.frame_path", "server.live.frames.intervals_adapter",
)


@dataclass
class Report:
    """What a warm-up did: per kernel (``module.name``), compiled or loaded from the cache."""

    compiled: list[str] = field(default_factory=list)
    loaded: list[str] = field(default_factory=list)
    #: kernels with caching off (the fused step compiled in memory: no writable TALUS_CACHE_DIR)
    uncached: list[str] = field(default_factory=list)
    #: directories numba read or wrote the caches in
    cache_dirs: set[str] = field(default_factory=set)
    seconds: float = 0.0


def cached_kernels() -> dict[str, object]:
    """Every ``cache=True`` numba dispatcher of :data:`CACHED_MODULES`, by ``module.name``
    (one compiled function bound to two names counts once)."""
    from numba.core.caching import NullCache
    from numba.core.dispatcher import Dispatcher
    found: dict[str, object] = {}
    seen: set[int] = set()
    for modname in CACHED_MODULES:
        module = importlib.import_module(modname)
        for name, obj in vars(module).items():
            if isinstance(obj, Dispatcher) and not isinstance(obj._cache, NullCache) \
                    and id(obj) not in seen:
                seen.add(id(obj))
                found[f"{modname}.{name}"] = obj
    return found


def fused_kernels() -> dict[str, object]:
    """The fused frame steps this process made (:func:`server.live.frames.fused.step_for`)."""
    from server.live.frames import fused
    return {f"fused {key[0]} {'/'.join(map(str, key[1:]))}": fn
            for key, fn in fused._made.items() if fn is not None}


def _exercise() -> None:
    """Call every cached kernel through the service's own code, on a few samples."""
    import numpy as np

    from estimation.conformal import ConformalRecalibrator
    from estimation.consistency import NisScaler
    from estimation.identify.excitation import simulated_share
    from estimation.model import SAMPLE_TIME_S
    from estimation.profile import Profile
    from server.live import worker
    from server.live.robot.robot_sim import SimSource
    from sessions.exports import CSV_COLUMNS, format_rows

    profile = Profile.from_dict(worker.DEFAULT_PROFILE)
    # every estimator, its per-frame paths (fused included) and the interval tracker
    worker.warm_up("kalman", profile)
    # the simulated robot (talus robot-sim, serve --simulate): its first block
    SimSource("ankle-test3", friction_scale=0.1).prime()
    n = 4
    z = np.zeros(n)
    ConformalRecalibrator(SAMPLE_TIME_S).process(z, z - 1.0, z + 1.0,
                                                        np.zeros(n, bool), z)
    NisScaler("kalman").process(z, z - 1.0, z + 1.0, np.zeros(n, bool), np.ones(n))
    simulated_share(1.0, inertia_kg_m2=0.04, damping_nm_s_per_rad=2.0,
                    stiffness_nm_per_rad=10.0, kv_nm_per_rad=30.0,
                    friction=profile.friction, duration_s=0.01)
    data = {c: np.zeros(n) for c in CSV_COLUMNS}
    data["seq"] = np.arange(n, dtype=np.int64)
    data["phase"] = np.array(["passive"] * n, dtype=object)
    format_rows(data)


def warm_up() -> Report:
    """Compile (or load from the cache) every cached kernel; what happened to each."""
    from numba.core.caching import NullCache
    t0 = time.perf_counter()
    _exercise()
    report = Report(seconds=time.perf_counter() - t0)
    for name, disp in {**cached_kernels(), **fused_kernels()}.items():
        if isinstance(disp._cache, NullCache):
            report.uncached.append(name)
            continue
        stats = disp.stats
        if stats.cache_misses:
            report.compiled.append(name)
        elif stats.cache_hits:
            report.loaded.append(name)
        else:
            continue            # only ever inlined into its callers: nothing of its own
        report.cache_dirs.add(os.path.dirname(stats.cache_path))
    return report


def register(sub) -> None:
    p = _common.add_parser(sub, "warmup", "compile the numba kernels into their disk cache "
                                          "(the container image does it at build time)",
                           EXAMPLE)
    p.add_argument("--check", action="store_true",
                   help="exit 1 if any kernel had to be compiled (its cache was missed)")
    p.set_defaults(func=run)


def run(args) -> int:
    report = warm_up()
    kernels = len(report.compiled) + len(report.loaded)
    where = ", ".join(sorted(report.cache_dirs)) or "nowhere"
    print(f"talus warmup: {kernels} kernels in {report.seconds:.1f} s: "
          f"{len(report.loaded)} from the cache, {len(report.compiled)} compiled "
          f"(cache in {where})")
    for name in report.uncached:
        print(f"talus warmup: {name}: not cached (no writable TALUS_CACHE_DIR)",
              file=sys.stderr)
    if args.check and (report.compiled or report.uncached):
        print("talus warmup: the cache was missed for: "
              + ", ".join(report.compiled + report.uncached), file=sys.stderr)
        return 1
    return 0
