"""The compiled kernels (numba): each computes coordinates or their gradients for
blocks of points, with no I/O and no knowledge of files.

- ``green3d``: 3D Green Coordinates (the closed form of the spec);
- ``gradients3d``: their analytic gradients and the Jacobians of a few poses;
- ``green2d``: 2D Green Coordinates (polygon cages) and their gradients;
- ``mvc``: mean value coordinates (the affine-invariant baseline) and gradients;
- ``distance``: the distance of points to a cage;
- ``intersect``: exact self-intersection tests of a cage behind a BVH;
- ``checksum``, ``apply``: ROT64 row checksums, and the apply product that computes them;
- ``svd3``: singular values and distortion metrics of 3x3 and 2x2 Jacobians;
- ``simdmath``: vectorizable ``log`` and ``atan2``;
- ``jit``: the compile options, worker count and worker pool (``run_workers``) they share;
- ``notice``: who is told when a kernel starts compiling (no numba import).

Their entry points live outside this package, free of numba
(:mod:`gcdeform.green3d`, :mod:`gcdeform.mvc`, :mod:`gcdeform.distance`,
:mod:`gcdeform.intersect`, :mod:`gcdeform.bindfile.checksums`, :mod:`gcdeform.jacobian`,
:mod:`gcdeform.metrics`): they choose between a kernel and its plain-numpy
twin (:mod:`gcdeform.plain`) and import a kernel module only when they run it,
so a small job never loads numba. Loading a kernel from numba's cache costs
time that commands which do not need it should not pay.
"""
