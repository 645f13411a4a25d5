"""The decorator of the plant's compiled kernels.

Every substep kernel is ``@kernel``: ``numba.njit`` with

* ``cache=True``: compiled once per machine, loaded from the cache afterwards;
* ``error_model="numpy"``: no zero test (and exception path) on every float
  division; a division by zero gives inf/nan as in numpy. The kernels never divide
  by zero (parameters are range-checked, denominators guarded), and interpreted
  runs (``NUMBA_DISABLE_JIT=1``) still raise if one ever did;
* ``_nrt=False``: compiled without numba's runtime. The kernels never allocate
  (scratch arrays come from the caller), so they need no reference counting; with
  it, every call that passes arrays or the packed parameter NamedTuples made an
  atomic increment and decrement per array, which was about 35 % of a tick.
  Kernels that allocate or copy slices (``np.zeros``, ``a[:] = b``) keep plain
  ``numba.njit(cache=True)``; calling a kernel from them is fine.

No ``fastmath``: results are bit-reproducible and identical to interpreted runs up
to libm.
"""

from __future__ import annotations

import numba

kernel = numba.njit(cache=True, error_model="numpy", _nrt=False)

inlined_kernel = numba.njit(cache=True, error_model="numpy", _nrt=False, inline="always")


def entry_point(dispatcher, *args):
    """The compiled function of ``dispatcher`` for the types of ``args``, called without
    numba's per-call type dispatch.

    Dispatch costs about 5 us per call when an argument is a NamedTuple of arrays (the
    packed parameters): numba computes its type element by element each time, half the
    cost of a whole 20-substep plant tick. The entry point skips that and does no type
    check at all, so only call it with arguments of exactly the types given here (the
    Plant's own state arrays). With the JIT disabled this is the plain function.
    """
    if not isinstance(dispatcher, numba.core.dispatcher.Dispatcher):
        return dispatcher
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    return dispatcher.compile(sig)
