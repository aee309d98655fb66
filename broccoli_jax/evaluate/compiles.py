"""Counting what JAX traces and compiles: the proof that an edited value compiles
nothing, and the compile times ``broccoli-jax bench`` reports."""

from __future__ import annotations

import contextlib
import dataclasses

from jax import monitoring

__all__ = ["CompileCount", "count_compiles"]

_TRACE = "/jax/core/compile/jaxpr_trace_duration"
_COMPILE = "/jax/core/compile/backend_compile_duration"
_ACTIVE: list[CompileCount] = []
_REGISTERED = False


@dataclasses.dataclass
class CompileCount:
    """What ran inside a ``count_compiles`` block: ``traces``, jitted functions traced
    (a cache miss of ``jax.jit``, a persistent-cache hit included); ``compiles``, XLA
    compilations; ``seconds``, time spent tracing and compiling."""

    traces: int = 0
    compiles: int = 0
    seconds: float = 0.0


def _listener(name, duration, **_):
    for c in _ACTIVE:
        if name == _TRACE:
            c.traces += 1
            c.seconds += duration
        elif name == _COMPILE:
            c.compiles += 1
            c.seconds += duration


@contextlib.contextmanager
def count_compiles():
    """``with count_compiles() as c: ...`` counts the traces and compilations inside the
    block (``CompileCount``), from JAX's own monitoring events."""
    global _REGISTERED
    if not _REGISTERED:
        monitoring.register_event_duration_secs_listener(_listener)
        _REGISTERED = True
    c = CompileCount()
    _ACTIVE.append(c)
    try:
        yield c
    finally:
        _ACTIVE.remove(c)
