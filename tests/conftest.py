"""Test configuration.

Hypothesis draws the same examples on every run (``derandomize``): a commit that passes its
tests passes them again on a clean clone, so CI judges the change, not the draw. To look for
cases the fixed draw misses, draw new and more examples:
``pytest --hypothesis-profile explore tests/test_kinematics.py tests/test_se3.py``.

OpenBLAS picks its kernels by the CPU, and an AVX-512 kernel sums in another order than an
AVX2 one: the goldens (``tests/test_golden.py``, 1e-9 relative, through an optimiser that
carries the last bits to 1e-6) were written with the AVX2 (Haswell) kernels, so on an x86
CPU that has them the tests ask OpenBLAS for those (``OPENBLAS_CORETYPE``, read when numpy
and scipy load their OpenBLAS: before any import of them, here, and inherited by the
xdist workers).
"""

import os
import platform
from collections.abc import Iterator
from pathlib import Path


def _pin_openblas_kernels() -> None:
    if platform.machine() not in ("x86_64", "AMD64") or "OPENBLAS_CORETYPE" in os.environ:
        return
    try:
        flags = Path("/proc/cpuinfo").read_text(encoding="utf-8").split()
    except OSError:
        return
    if "avx2" in flags and "fma" in flags:
        os.environ["OPENBLAS_CORETYPE"] = "Haswell"


_pin_openblas_kernels()

import pytest  # noqa: E402 (after the kernels are pinned)
from hypothesis import settings  # noqa: E402

from needlesteer.tissue.cache import CACHE_ENV  # noqa: E402

# no test depends on the machine's speed: no deadline
settings.register_profile("repeatable", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, max_examples=500, deadline=None)
settings.load_profile("repeatable")  # --hypothesis-profile, when given, is loaded after this


@pytest.fixture(autouse=True, scope="session")
def _one_blas_thread_per_worker() -> Iterator[None]:
    """With pytest-xdist's workers on every core, a second BLAS thread per worker only
    oversubscribes the cores (the tissue model's dense algebra is small)."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


@pytest.fixture(autouse=True, scope="session")
def _session_tissue_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The CLI's persistent tissue cache in a folder of the session, not the user's: tests
    never write into the user's cache folder, and the commands of one session share one
    (a run replays a cached block only as far as it was built by the same history, so no
    result depends on what ran before it)."""
    folder = tmp_path_factory.mktemp("tissue-cache")
    mp = pytest.MonkeyPatch()
    mp.setenv(CACHE_ENV, str(folder))
    yield folder
    mp.undo()
