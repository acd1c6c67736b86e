"""Call a CasADi function on numpy arrays without the per-argument conversion to ``DM``.

Converting each numpy argument to a ``casadi.DM`` and each result back costs several
microseconds per array, which is most of the time of a small compiled function (docs/planners.md
has the measurement). ``BufferedFunction`` binds one flat float64 buffer per input and output to the
function once (``casadi.Function.buffer``); a call copies the arrays into the input buffers,
evaluates, and returns copies of the outputs.

Layout: CasADi reads a (rows, cols) input column-major, so a time-major numpy array ``X (T, n)``
is passed as the (n, T) input ``X.T`` by writing it row by row into the flat buffer. The function
must have dense inputs and outputs. Not thread-safe (one set of buffers per object).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["BufferedFunction"]


class BufferedFunction:
    """``f(*arrays) -> tuple of arrays`` through bound buffers; see the module docstring.

    Each input is given as an array whose C-order flattening is the column-major nonzeros of the
    CasADi input (a scalar, a vector, or ``M.T`` for a CasADi matrix ``M``); each output is
    returned as a flat copy of its column-major nonzeros.
    """

    def __init__(self, function: ca.Function):
        for i in range(function.n_in()):
            if not function.sparsity_in(i).is_dense():
                raise ValueError(f"{function.name()}: expected dense inputs, input {i} is sparse")
        for i in range(function.n_out()):
            if not function.sparsity_out(i).is_dense():
                raise ValueError(f"{function.name()}: expected dense outputs, output {i} is "
                                 f"sparse")
        self.function = function
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer, self._trigger = function.buffer()
        for i, a in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self, *arrays) -> tuple[np.ndarray, ...]:
        if len(arrays) != len(self._inputs):
            raise TypeError(f"{self.function.name()}: expected {len(self._inputs)} arguments, "
                            f"got {len(arrays)}")
        for buffer, value in zip(self._inputs, arrays, strict=True):
            buffer[:] = np.ravel(value)
        self._trigger()
        return tuple(out.copy() for out in self._outputs)
