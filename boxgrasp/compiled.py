"""Compiled loops for the few places where numpy's fixed cost per call is the planner's cost.

The decomposition fits boxes to a few hundred hull points and searches cuts on voxel blocks
of a few thousand cells, tens of times per plan: as numpy expressions those steps cost tens
of calls on short arrays each, far more than their arithmetic. :func:`compiled` turns a
plain loop over arrays into machine code with numba, for one explicit signature (so a call
with another layout or type is an error, never a silent recompilation).

Compiled on the first call, not at import: importing the planner does not import numba, and
the service's workers make one plan before they say they are ready. Numba keeps the machine
code next to the module (or in its user cache directory when that is read-only), so later
processes load it in milliseconds instead of compiling for seconds. The arithmetic follows
numpy's error model (no exceptions from a division).
"""

from __future__ import annotations

import functools

#: Every compiled loop, as its compile-or-load function (see :func:`warm`).
KERNELS: list = []


def compiled(signature):
    """Decorator: ``function`` compiled for ``signature`` (numba's notation, or a function of
    the numba module that returns one: for types the notation cannot write, such as a
    read-only array) on first call."""

    def wrap(function):
        @functools.cache
        def kernel():
            import numba

            options = {"nogil": True, "error_model": "numpy"}
            typed = signature(numba) if callable(signature) else signature
            try:
                return numba.njit(typed, cache=True, **options)(function)
            except RuntimeError:  # no writable cache location: compiled in memory only
                return numba.njit(typed, **options)(function)

        @functools.wraps(function)
        def call(*args):
            return kernel()(*args)

        call.kernel = kernel  # the compiled dispatcher, for warm-up and inspection
        KERNELS.append(kernel)
        return call

    return wrap


def warm() -> int:
    """Compile (or load from the cache) every compiled loop of the planner now; returns how
    many. A service calls it before it says it is ready; an image build calls it so that its
    cache ships with the image."""
    import boxgrasp.decompose  # noqa: F401  (every module with compiled loops)
    import boxgrasp.filters  # noqa: F401
    import boxgrasp.mvbb  # noqa: F401
    import boxgrasp.projection  # noqa: F401
    import boxgrasp.segment  # noqa: F401

    for kernel in KERNELS:
        kernel()
    return len(KERNELS)
