"""Every tolerance and size gcdeform uses, in one place, each with its reason.

Tolerances are relative: lengths are measured in units of the cage's (or the
mesh's) bounding-box diagonal, so nothing depends on the units of the input.
The kernels go further and work in the cage's unit frame
(:func:`gcdeform.arrays.normalize`: the bounding box centred at 0, its diagonal
~1), so the absolute constants inside them (e.g. the clamps at 1e-300) hold
for cages of any size.
"""

import math

# ----------------------------------------------------------------------------- tolerances (relative)

#: A point closer than this to the cage (x cage diagonal) is "on the cage": the
#: coordinates are singular there, so such points get the limit from inside.
#: Far above rounding (1e-16), far below any meaningful modelling distance.
SURFACE_TOL = 1e-12

#: A face whose doubled area is at most this x diagonal^2 (an edge whose length
#: is at most this x diagonal) has no usable normal. 1e-14 is a few hundred
#: ulps of the squared diagonal: only faces collapsed to rounding error fail.
DEGENERATE_TOL = 1e-14

#: Exit faces whose heights (or distances) to a point differ by at most this x
#: cage diagonal, or whose triangle misses its projection by at most this in
#: barycentric coordinates, tie: the lowest face index wins. Ties are common --
#: a point whose nearest cage feature is a vertex or an edge is equally far
#: from every face around it -- and rounding must not decide them (it would
#: depend on the units and the position of the input). Far above rounding
#: (1e-16), far below any meaningful modelling distance.
EXIT_TIE_TOL = 1e-12

#: A mesh bound to a 2D cage must be planar: z may vary by at most this x its
#: largest coordinate (rounding of a plane written in text).
PLANAR_TOL = 1e-12

#: float32 storage of coordinates is refused for cages whose bounding-box
#: diagonal lies outside this range: psi scales with the cage, and float32
#: overflows at 3.4e38 and loses precision below 1.2e-38 (subnormals). 1e30 and
#: 1e-30 leave eight decades for the size of psi relative to the diagonal
#: (small faces, far points) and for the 2D shift log(scale) |e| / 2pi.
FLOAT32_DIAGONALS = (1e-30, 1e30)

#: Padding of the boxes around the arcs of the corner pass of the
#: self-intersection test (``kernels.intersect``), on the unit sphere of
#: directions, so unit-free: it covers the rounding of the unit vectors (1e-16)
#: and of the per-vertex cell offsets (< 1e-12 up to 1e10 vertices) with room to
#: spare, and is far below the angles between the faces of any cage.
ARC_PAD = 1e-9

#: Margin of the triangle-box separation test that prunes the BVH of the
#: self-intersection test, x the L1 norm of the axis, in the cage scaled so
#: that |coordinates| < 1: rounding of the projections is below 1e-14 there.
#: It only decides what is tested exactly, never the answer.
BOX_MARGIN = 1e-12

# ----------------------------------------------------------------------------- sizes

#: Points per kernel call: bounds the time between progress reports and
#: Ctrl-C checks (~0.1 s for a 1,000-face cage) and the scratch memory.
POINT_CHUNK = 16384

#: The largest working chunk of a streaming job (bytes of coordinates, or of
#: Jacobians): beyond a few tens of MB a chunk computes no faster, it holds
#: more memory and reports progress less often (see :mod:`gcdeform.budget`).
STREAM_CHUNK_BYTES = 32 * 2**20

#: The rows one apply thread reads, checks and multiplies at a time from a
#: checksummed .npz (:func:`gcdeform.streaming.positions_read`): whole chunks,
#: about this many bytes. One chunk (~1.5 MB) pays more per-read Python than
#: it saves in cache (timings: bench/NOTES.md, "Apply spans").
APPLY_SPAN_BYTES = 8 * 2**20

#: The narrowest coordinate rows (bytes of V+T numbers) whose ROT64s an apply checks in the
#: product's pass; narrower ones get the CRC-32C pass instead. The kernel's per-row work (four
#: rows' sums reduced and mixed) outweighs a row's words when rows are short (timings:
#: bench/NOTES.md, "ROT64 in the product or a CRC-32C pass").
ROT64_MIN_ROW_BYTES = 512

#: Points per chunk of the Jacobian computation's matrix-product path: the
#: gradient rows of a chunk (3 x (V+T) x chunk doubles) stay in cache for the
#: matrix product. The direct path (up to DIRECT_POSES poses) stores no
#: gradient and takes POINT_CHUNK points per kernel call instead.
JACOBIAN_CHUNK = 1024

#: Up to this many poses, 3D Jacobians are summed inside the gradient kernel;
#: beyond it one matrix product per chunk is faster.
DIRECT_POSES = 6

#: Poses per batched product in ``apply``: bounds memory at POSE_GROUP x N x 3
#: doubles while reading the coordinates once per group.
POSE_GROUP = 64

#: Outside points examined to name the farthest in an error message: the
#: distance of every point of a 10M-point scan is not worth computing for it.
OUTSIDE_SAMPLE = 20000

#: Seconds a job runs before its progress bar appears (on a terminal): a job done
#: sooner shows none, one that lasts (a first run compiling, a big mesh) does.
PROGRESS_DELAY = 0.5

#: Queries (corners, then faces) per call of the self-intersection kernels:
#: bounds the time between progress reports and Ctrl-C checks (a few ms for a
#: well-shaped cage, ~0.1 s for the worst slivers measured).
INTERSECT_CHUNK = 8192

# ----------------------------------------------------------------------------- kernels

#: Boxes per leaf of the self-intersection BVH: fewer nodes to visit against
#: more box tests per leaf; 4 is the fastest leaf size on bench_check's cages.
BVH_LEAF = 4

#: A vertex with at most this many corners tests all pairs of its faces' arcs
#: directly in the self-intersection test; more (a fan's centre) build a BVH of them.
STAR_DIRECT = 16

#: A face whose box is looser than this (its middle extent over the triangle's
#: width) prunes the self-intersection BVH with its triangle, not only its box:
#: a sliver at an angle to the axes has a box far larger than itself (measured:
#: a tight face gains nothing from the dearer test).
TRIANGLE_KEY = 3.0

#: Points per block in the kernels: two 512-bit vectors of float64, so LLVM
#: vectorizes the per-lane loops on AVX-512 and AVX2 alike.
LANES = 16

INV4PI = 1.0 / (4.0 * math.pi)
INV2PI = 1.0 / (2.0 * math.pi)

#: Point-face pairs up to which bind, deform, report and compare compute Green and mean value coordinates
#: (and their gradients) with :mod:`gcdeform.plain` (numpy: a fraction of a second) instead of the
#: compiled kernels, which take seconds to compile and, once cached, a few tenths to import and load
#: (bench/NOTES.md, "The plain paths' limits").
PLAIN_MAX_PAIRS = 10**6

#: Point-face pairs per call of a plain-numpy kernel (:mod:`gcdeform.plain`): each of its (n, T) planes,
#: some 40 live at once, is 128 kB, so they stay in the caches (65,536 pairs' 20 MB do not;
#: bench/NOTES.md).
PLAIN_CHUNK_PAIRS = 16384

#: Words (coordinates) up to which a bind file's row checksums, and an apply's product of them with
#: the poses, are computed in numpy (:mod:`gcdeform.plain.checksum`; BLAS) instead of by kernels,
#: which would take longer to compile than numpy takes to finish (bench/NOTES.md).
PLAIN_MAX_WORDS = 2**20

#: Jacobians up to which the distortion metrics come from ``np.linalg.svd`` instead of the SVD kernel
#: (:mod:`gcdeform.kernels.svd3`, seconds to compile, then much faster): a small report compiles
#: nothing, a big one keeps the kernel's speed (bench/NOTES.md).
PLAIN_MAX_MATRICES = 2**14

#: Pairs of faces whose bounding boxes meet up to which a cage's self-intersections are found by testing
#: each pair in Python (:mod:`gcdeform.plain.intersect`) instead of by the BVH kernel, whose compile
#: takes longer than that many pairs do (bench/NOTES.md).
PLAIN_MAX_BOX_PAIRS = 10**5

#: Pairs the sweep along one axis may form while it looks for those (~40 bytes each): beyond, the kernel.
#: A fanned cap's slivers, whose boxes all overlap on every axis, go to the kernel without any formed.
PLAIN_MAX_SWEEP = 2 * 10**6

#: Mean value coordinates: a face whose plane passes within ``MVC_PLANE_TOL`` x the point's nearest corner
#: distance, the point's projection outside the face, takes the in-plane form (:mod:`gcdeform.mvc`; the
#: direct form's error grows as eps (l / h)^2 there, at most ~1e4 eps at this threshold).
MVC_PLANE_TOL = 1e-2
