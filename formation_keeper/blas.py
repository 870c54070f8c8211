"""
One BLAS thread: faster and reproducible for the supervisor's small matrices.

With the multi-threaded OpenBLAS of numpy and scipy on a 2-core machine, a 6 x 6 matrix
exponential costs about 12 ms, against 0.01 ms on one thread (measured by the node engineer);
and a replay must do its floating point exactly as the node did, so every entry point (nodes and
the ``formation-keeper`` command) runs on one BLAS thread.
"""

from __future__ import annotations

import ctypes

BLAS_THREADS = 1
_BLAS_SETTERS = ('openblas_set_num_threads', 'scipy_openblas_set_num_threads',
                 'scipy_openblas_set_num_threads64_', 'openblas_set_num_threads64_')


def limit_blas_threads(count: int = BLAS_THREADS) -> int:
    """
    Limit every OpenBLAS loaded in this process to ``count`` threads; return how many.

    Works after numpy and scipy are imported (unlike ``OPENBLAS_NUM_THREADS``), by calling the
    setter of each loaded OpenBLAS found in ``/proc/self/maps``. A no-op where there is none.
    """
    paths: set[str] = set()
    try:
        with open('/proc/self/maps') as maps:
            for line in maps:
                fields = line.split()
                if len(fields) >= 6 and 'openblas' in fields[5].lower():
                    paths.add(fields[5])
    except OSError:
        return 0
    done = 0
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _BLAS_SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter(ctypes.c_int(count))
                done += 1
                break
    return done
