"""One source, interpreted or compiled: numba builds of plain functions, and a cache that knows its sources.

The vehicle's equations (:mod:`plant_sim.equations`), the gust filter (:mod:`plant_sim.turbulence`)
and the law's step (:mod:`flight_controller.law`, :mod:`flight_controller.supervisor`,
:mod:`interfaces.schedule`) are written once as plain Python functions of scalars and arrays.
Called directly they run in the interpreter (the readable reference; the flight controller
never imports numba); :func:`compile_functions` builds numba versions of the *same code
objects* for the compiled runners (the plant's integrator, the batched RK4, the complex-step
linearisation, the campaign kernel). A compiled function sees the compiled versions of the
functions it calls because each is compiled in a namespace (a copy of its module's globals)
where those names are bound to their compiled versions; the module itself is left untouched.

Float and complex: :func:`exp`, :func:`sin`, :func:`cos` and :func:`sqrt` are ``math``'s
functions for real arguments and ``cmath``'s for complex ones, both interpreted (by type) and
compiled (numba overloads chosen by type at compile time), so one source serves float64 (the
real runners, libm's bits in both) and complex128 (complex-step differentiation).

The disk cache: numba keys a cached function on its own source file only, so a kernel that
inlines a function of another file would fly stale code after that file changed. Every
function compiled here is cached under a source stamp that also holds the SHA-256 of every
file in :data:`JIT_SOURCES` (the files whose functions any kernel here inlines, and this one):
an edit to any of them recompiles every kernel on its next use. (This registers a locator
with numba's cache machinery, ``numba.core.caching.CacheImpl._locator_classes``: numba has no
public hook for a function's dependencies.)
"""

from __future__ import annotations

import cmath
import functools
import hashlib
import importlib.util
import math
import types
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["JIT_SOURCES", "compile_functions", "cos", "exp", "sin", "sources_digest", "sqrt"]

JIT_SOURCES: tuple[str, ...] = (
    "plant_sim.jit",
    "plant_sim.equations",
    "plant_sim.compiled",
    "plant_sim.turbulence",
    "interfaces.schedule",
    "flight_controller.law",
    "flight_controller.supervisor",
    "hsv.campaign.kernel",
)
"""Modules whose source is part of every compiled function's cache stamp."""


def exp(x: Any) -> Any:
    """e^x: ``math.exp`` for a real argument, ``cmath.exp`` for a complex one."""
    return cmath.exp(x) if isinstance(x, complex) else math.exp(x)


def sin(x: Any) -> Any:
    """sin x: ``math.sin`` for a real argument, ``cmath.sin`` for a complex one."""
    return cmath.sin(x) if isinstance(x, complex) else math.sin(x)


def cos(x: Any) -> Any:
    """cos x: ``math.cos`` for a real argument, ``cmath.cos`` for a complex one."""
    return cmath.cos(x) if isinstance(x, complex) else math.cos(x)


def sqrt(x: Any) -> Any:
    """sqrt x: ``math.sqrt`` for a real argument, ``cmath.sqrt`` (principal branch) for a complex one."""
    return cmath.sqrt(x) if isinstance(x, complex) else math.sqrt(x)


@functools.cache
def sources_digest() -> str:
    """SHA-256 over the sources of :data:`JIT_SOURCES` (module name and bytes, in order); read once per process."""
    h = hashlib.sha256()
    for name in JIT_SOURCES:
        spec = importlib.util.find_spec(name)
        origin = spec.origin if spec is not None else None
        h.update(name.encode() + b"\0")
        if origin is not None:
            with open(origin, "rb") as f:
                h.update(f.read())
        h.update(b"\0")
    return h.hexdigest()


_MARK = "_hsv_jit_dependencies"
"""Attribute set on the function copies compiled here (the locator caches only those)."""


@functools.cache
def _numba() -> Any:
    """Import numba, register the overloads of :func:`exp`, :func:`sin`, :func:`cos`, :func:`sqrt` and the locator."""
    import numba
    from numba.core import caching
    from numba.core import types as nbtypes
    from numba.extending import overload

    def by_type(real: Callable[[Any], Any], cplx: Callable[[Any], Any]) -> Callable[[Any], Any]:
        # the implementations' signatures must equal the typer's, annotations included
        def on_complex(x: Any) -> Any:
            return cplx(x)

        def on_real(x: Any) -> Any:
            return real(x)

        def typer(x: Any) -> Any:
            if isinstance(x, nbtypes.Complex):
                return on_complex
            if isinstance(x, (nbtypes.Float, nbtypes.Integer)):
                return on_real
            return None
        return typer

    overload(exp, inline="always")(by_type(math.exp, cmath.exp))
    overload(sin, inline="always")(by_type(math.sin, cmath.sin))
    overload(cos, inline="always")(by_type(math.cos, cmath.cos))
    overload(sqrt, inline="always")(by_type(math.sqrt, cmath.sqrt))

    # numba >= 0.67 calls it CacheImpl, earlier versions _CacheImpl
    impl: list[Any] = (getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl"))._locator_classes  # noqa: B009

    class DependencyLocator(caching._CacheLocator):
        """numba's usual locator for the file, with :func:`sources_digest` in the source stamp."""

        def __init__(self, inner: Any) -> None:
            self._inner = inner

        def ensure_cache_path(self) -> None:
            self._inner.ensure_cache_path()

        def get_cache_path(self) -> str:
            return str(self._inner.get_cache_path())

        def get_source_stamp(self) -> Any:
            return (self._inner.get_source_stamp(), sources_digest())

        def get_disambiguator(self) -> str:
            return str(self._inner.get_disambiguator())

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            if not getattr(py_func, _MARK, False):
                return None
            for other in impl:
                if other is cls:
                    continue
                inner = other.from_function(py_func, py_file)
                if inner is not None:
                    return cls(inner)
            return None

    impl.insert(0, DependencyLocator)
    return numba


def compile_functions(module: types.ModuleType, names: Sequence[str], *, inline: Sequence[str] = (),
                      uses: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """numba builds of the functions ``names`` of ``module`` (module docstring), compiled on first call.

    Parameters
    ----------
    module : module
        Where the functions are written.
    names : sequence of str
        The functions to build, callees before their callers.
    inline : sequence of str
        Those of ``names`` to inline into their callers (numba ``inline="always"``).
    uses : mapping, optional
        Compiled functions of other modules, by the name under which ``module`` calls them.

    Returns
    -------
    dict
        Name to numba dispatcher (cached on disk under :func:`sources_digest`).
    """
    numba = _numba()
    namespace: dict[str, Any] = dict(vars(module))
    namespace.update(uses or {})
    out: dict[str, Any] = {}
    for name in names:
        fn = getattr(module, name)
        copy = types.FunctionType(fn.__code__, namespace, fn.__name__, fn.__defaults__, fn.__closure__)
        copy.__qualname__ = fn.__qualname__
        copy.__module__ = fn.__module__
        copy.__doc__ = fn.__doc__
        setattr(copy, _MARK, True)
        built = numba.njit(cache=True, inline="always" if name in inline else "never")(copy)
        namespace[name] = built
        out[name] = built
    return out
