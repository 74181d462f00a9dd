"""Compiled loops for the few places where numpy's fixed cost per call is the planner's cost.

The decomposition fits boxes to a few hundred hull points and searches cuts on voxel blocks
of a few thousand cells, tens of times per plan: as numpy expressions those steps cost tens
of calls on short arrays each, far more than their arithmetic. :func:`compiled` turns a
plain loop over arrays into machine code with numba, for one explicit signature (so a call
with another layout or type is an error, never a silent recompilation).

A compiled loop may call another by its name (:func:`_calling_kernels`).

Compiled on the first call, not at import: importing the planner does not import numba, and
the service's workers make one plan before they say they are ready. Numba keeps the machine
code next to the module (or in its user cache directory when that is read-only), so later
processes load it in milliseconds instead of compiling for seconds. The arithmetic follows
numpy's error model (no exceptions from a division).
"""

from __future__ import annotations

import functools
import types

#: Every compiled loop, as its compile-or-load function (see :func:`warm`).
KERNELS: list = []


def compiled(signature: str):
    """Decorator: ``function`` compiled for ``signature`` (numba's notation) on first call.
    Its array arguments are taken read-only (no loop writes into its inputs), so a read-only
    array — a box's extents, a body's bytes — needs no writable copy."""

    def wrap(function):
        @functools.cache
        def kernel():
            import numba
            from numba.core.sigutils import normalize_signature

            options = {"nogil": True, "error_model": "numpy"}
            args, result = normalize_signature(signature)
            typed = result(*(a.copy(readonly=True) if isinstance(a, numba.types.Array) else a
                             for a in args))
            target = _calling_kernels(function)
            try:
                return numba.njit(typed, cache=True, **options)(target)
            except RuntimeError:  # no writable cache location: compiled in memory only
                return numba.njit(typed, **options)(target)

        @functools.wraps(function)
        def call(*args):
            return kernel()(*args)

        call.kernel = kernel  # the compiled dispatcher, for warm-up and inspection
        KERNELS.append(kernel)
        return call

    return wrap


def _calling_kernels(function):
    """``function`` as numba is to compile it: where it calls another compiled loop by its
    module-level name, it calls that loop's machine code (numba resolves a function's globals
    when it compiles it, and a compiled loop's name is bound to the Python wrapper)."""
    names = set(function.__code__.co_names)
    called = {name: value.kernel() for name, value in function.__globals__.items()
              if name in names and callable(getattr(value, "kernel", None))}
    if not called:
        return function
    target = types.FunctionType(function.__code__, {**function.__globals__, **called},
                                function.__name__, function.__defaults__, function.__closure__)
    target.__qualname__, target.__module__ = function.__qualname__, function.__module__
    target.__doc__ = function.__doc__
    return target


def warm() -> int:
    """Compile (or load from the cache) every compiled loop now: the planner's (it imports
    every step) and those of any module imported before; returns how many. A service calls
    it before it says it is ready; an image build calls it so that its cache ships with the
    image."""
    import boxgrasp.plan  # noqa: F401  (every step of the method, each with its loops)

    for kernel in KERNELS:
        kernel()
    return len(KERNELS)
