"""The kernels in plain numpy: the path of small jobs, and the readable reference of the compiled ones.

A job whose arithmetic costs less than compiling its kernel (the arm fixture:
2,089 points x 112 faces, 234k point-face pairs) runs these instead of the
numba kernels of :mod:`gcdeform.kernels`: nothing is compiled, and numba is not
imported. They are written from the closed forms of the spec (each stage one
array expression over points x cage elements) rather than from the kernels'
optimised forms, so that the tests compare two independent computations of
the same integrals (to an error bound, ``tests/bounds.py``).

:data:`gcdeform.constants.PLAIN_MAX_PAIRS` is where the compiled kernels take
over (measured in ``bench/``).
"""
