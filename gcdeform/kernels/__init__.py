"""The compiled kernels (numba): each computes coordinates or their gradients for
blocks of points, with no I/O and no knowledge of files.

- ``green3d``: 3D Green Coordinates (the closed form of the spec);
- ``gradients3d``: their analytic gradients and the Jacobians of a few poses;
- ``green2d``: 2D Green Coordinates (polygon cages) and their gradients;
- ``mvc``: mean value coordinates (the affine-invariant baseline) and gradients;
- ``distance``: the distance of points to a cage;
- ``intersect``: exact self-intersection tests of a cage behind a BVH;
- ``simdmath``: vectorizable ``log`` and ``atan2``;
- ``jit``: the compile options, threading layer and worker count they share;
- ``notice``: who is told when a kernel starts compiling (no numba import).

Modules are imported on first use only: loading a kernel from numba's cache
costs time that commands which do not need it should not pay.
"""
