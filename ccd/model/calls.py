"""Calls of CasADi Functions through flat numpy buffers, for the hot paths.

Converting numpy arguments at a CasADi call costs tens of microseconds whatever their size:
:class:`FlatCall` binds preallocated numpy arrays to a Function's zero-copy buffers, and
:class:`Packed` calls a Function of many inputs and outputs through one flat input and one flat
output (:func:`flat_slices` cuts the flat vectors into pieces). Importable from
``ccd.model.plant`` too.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["MappedCall", "flat_slices", "flat_function", "FlatCall", "Packed"]


def flat_slices(sizes) -> list[slice]:
    """Consecutive slices of a flat vector holding pieces of the given sizes."""
    ends = np.cumsum(sizes, dtype=int)
    return [slice(int(a), int(b)) for a, b in zip([0, *ends[:-1]], ends, strict=True)]


class FlatCall:
    """Call a one-input, one-output CasADi Function through its zero-copy buffers.

    Converting numpy arguments at a CasADi call costs 20 to 60 microseconds whatever their
    size; ``Function.buffer()`` binds preallocated numpy arrays instead (under a microsecond
    per call, measured in bench/run.py). ``FlatCall(fn)(z)`` writes z into the input buffer,
    evaluates and returns a copy of the output's nonzeros. Callers that assemble the input
    piece by piece write into ``input`` and call :meth:`run`. ``stats()`` reports the last
    call (an embedded solver's success and status).
    """

    def __init__(self, fn: ca.Function) -> None:
        if fn.n_in() != 1 or fn.n_out() != 1:
            raise ValueError(f"{fn.name()}: expected one input and one output")
        self.fn = fn
        self.input = np.zeros(fn.nnz_in(0))
        self._out = np.zeros(fn.nnz_out(0))
        self._buf, self._trigger = self.fn.buffer()
        self._buf.set_arg(0, memoryview(self.input))
        self._buf.set_res(0, memoryview(self._out))

    def run(self) -> np.ndarray:
        """Evaluate on the current ``input``; a copy of the output."""
        self._trigger()
        return self._out.copy()

    @property
    def output(self) -> np.ndarray:
        """The output buffer itself (overwritten by the next call; bind it, do not keep it)."""
        return self._out

    def trigger(self) -> None:
        """Evaluate on the current ``input`` into :attr:`output`."""
        self._trigger()

    def __call__(self, z) -> np.ndarray:
        """Evaluate on z (written into ``input``); a copy of the output."""
        self.input[:] = z
        return self.run()

    def stats(self) -> dict:
        """Statistics of the last call."""
        return self._buf.stats()


def flat_function(fn: ca.Function, name: str, compile: bool = False,
                  expand: bool = False) -> ca.Function:
    """``fn`` with its inputs as one flat vector and its outputs as one.

    Inputs and outputs are concatenated column-major in ``fn``'s order. ``expand`` turns an
    MX function into SX (cheap per instruction); ``compile`` compiles it to C
    (``ccd.compile``). An SX function's common subexpressions are merged either way
    (``ccd.compile.merged``: the same bits, fewer instructions).
    """
    sym = ca.SX if fn.is_a("SXFunction") else ca.MX
    z = sym.sym("z", sum(fn.numel_in(i) for i in range(fn.n_in())))
    pieces, offset = [], 0
    for i in range(fn.n_in()):
        r, c = fn.size_in(i)
        pieces.append(ca.reshape(z[offset:offset + r * c], r, c))
        offset += r * c
    outs = fn(*pieces)
    outs = [outs] if not isinstance(outs, list | tuple) else outs
    flat = ca.Function(name, [z], [ca.vertcat(*(ca.vec(ca.densify(o)) for o in outs))])
    if expand and not flat.is_a("SXFunction"):
        flat = flat.expand()
    from ccd.compile import compiled, merged
    return compiled(flat) if compile else merged(flat)


class Packed:
    """A CasADi Function called with one flat input and one flat output.

    Every numpy <-> CasADi conversion costs tens of microseconds whatever its size, so the hot
    path (one call per mission step per function) packs all inputs into one vector and reads
    all outputs from one vector, through zero-copy buffers (:class:`FlatCall`).
    ``Packed(fn)(a, b, ...)`` returns the outputs as numpy arrays of fn's shapes
    (column-major, like CasADi). ``compile=True`` compiles the flat function to C
    (``ccd.compile``).
    """

    def __init__(self, fn: ca.Function, compile: bool = False) -> None:
        self.in_shapes = [fn.size_in(i) for i in range(fn.n_in())]
        self.out_shapes = [fn.size_out(i) for i in range(fn.n_out())]
        self.fn = flat_function(fn, f"{fn.name()}_packed", compile)
        self.compiled = compile
        self._call = FlatCall(self.fn)
        self._in_slices = flat_slices([r * c for r, c in self.in_shapes])
        self._out_slices = flat_slices([r * c for r, c in self.out_shapes])
        self.source = fn

    def __call__(self, *args) -> list[np.ndarray]:
        """Evaluate with numpy arguments in fn's input order; outputs in fn's shapes."""
        z = self._call.input
        for a, sl in zip(args, self._in_slices, strict=True):
            z[sl] = np.ravel(a, order="F")
        flat = self._call.run()
        return [flat[sl].reshape(shape, order="F") for sl, shape in
                zip(self._out_slices, self.out_shapes, strict=True)]

    def flat(self, *args) -> np.ndarray:
        """Evaluate with 1-D (or scalar) arguments; all outputs as one flat copy.

        The hot path of a one-step map: no reshapes (the outputs concatenated column-major).
        """
        z = self._call.input
        for a, sl in zip(args, self._in_slices, strict=True):
            z[sl] = a
        return self._call.run()

    def stats(self) -> dict:
        """Statistics of the last call (for an embedded solver: its success and status)."""
        return self._call.stats()



class MappedCall:
    """A function mapped over n columns, called on (n, rows) numpy arrays through buffers.

    A CasADi matrix (rows, n) is stored column by column, which is numpy's (n, rows) in C
    order: the arguments and results are bound as such arrays once, so a call copies the
    inputs into them and converts nothing (a conversion of a 5 x 10^4 array costs about 4 ms,
    the dual tank's RK4 step on it 20 ms). Inputs given as None keep what the buffer holds
    (a parameter that does not change from call to call).
    """

    def __init__(self, fm: ca.Function) -> None:
        self.fn = fm
        self._buf, self._trigger = fm.buffer()
        self.inputs = [np.zeros((fm.size2_in(i), fm.size1_in(i))) for i in range(fm.n_in())]
        self.outputs = [np.zeros((fm.size2_out(i), fm.size1_out(i)))
                        for i in range(fm.n_out())]
        for i, a in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buf.set_res(i, memoryview(a))

    def __call__(self, *args) -> list[np.ndarray]:
        """Evaluate on arrays (n, rows_i) (None: unchanged); views of the result buffers."""
        for buf, a in zip(self.inputs, args, strict=True):
            if a is not None:
                np.copyto(buf, a)
        self._trigger()
        return self.outputs
