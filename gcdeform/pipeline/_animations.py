"""Outputs that hold many poses in one file: a glTF morph animation (``.glb``), a point cache (``.pc2``,
``.mdd``) or a USD stage with time samples (``.usd``, ``.usda``, ``.usdc``), each written a pose group at a
time as the poses' positions are computed: no (K, N, 3) array of every frame is ever held."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import OptionError
from ._inputs import with_z

#: The point-cache outputs: every pose of the run (or of one input, with ``{stem}``) in one file.
CACHE_OUTPUTS = (".pc2", ".mdd", ".usd", ".usda", ".usdc")
USD_OUTPUTS = (".usd", ".usda", ".usdc")
UP_AXES = ("Y", "Z")


def extension(name):
    return os.path.splitext(os.fspath(name))[1].lower()


def is_animation(output, poses, frames):
    """Whether the poses go into animation files: a point cache (any number of poses; a pattern with
    ``{stem}`` gives one per input file), or several poses (or ``frames``) into one ``.glb`` name
    without a pattern."""
    output = os.fspath(output)
    if extension(output) in CACHE_OUTPUTS:
        if "{index" in output:
            raise OptionError(f"{output}: a point cache holds every frame in one file; name it without {{index}} "
                              "(with {stem}: one file per input), or write a mesh per frame in a mesh format")
        return True
    return extension(output) == ".glb" and "{" not in output and (poses > 1 or frames is not None)


def check_fps(fps):
    if not (np.isfinite(fps) and fps > 0):
        raise OptionError(f"fps must be a positive number, got {fps}")
    return float(fps)


@dataclass
class Span:
    """One animation output and the poses it holds, ``start:stop`` of the run's."""

    name: str
    start: int
    stop: int


def animation_spans(output, stems, sources):
    """The animation outputs of a run, its poses labelled by ``stems`` (the name of the file each came
    from) and ``sources`` (the file's place in the list): one file, or with a ``{stem}`` pattern one per
    input file."""
    output = os.fspath(output)
    if "{" not in output:
        return [Span(output, 0, len(stems))]
    spans = []
    for k, s in enumerate(sources):
        if spans and sources[spans[-1].start] == s:
            spans[-1].stop = k + 1
        else:
            spans.append(Span(output, k, k + 1))
    for sp in spans:
        try:
            sp.name = output.format(stem=stems[sp.start])
        except (KeyError, IndexError, ValueError) as e:
            raise OptionError(f"{output}: bad output pattern ({e}); a point cache takes {{stem}}, one file per "
                              "input") from None
    names = [sp.name for sp in spans]
    if len(set(names)) != len(names):
        raise OptionError(f"{output}: gives the same file name to the frames of several inputs")
    return spans


@dataclass
class CacheOptions:
    """What a USD stage states of its space: the up axis and the length of a unit in metres (None: the
    defaults, Y and 1, or what :meth:`checked` is given from the inputs)."""

    up_axis: str | None = None
    meters_per_unit: float | None = None

    def checked(self, up_axis=None, meters_per_unit=None):
        """The options checked, each unset one taken from ``up_axis``/``meters_per_unit`` (a USD input's) or
        the defaults."""
        up = self.up_axis if self.up_axis is not None else up_axis or "Y"
        m = self.meters_per_unit if self.meters_per_unit is not None else meters_per_unit or 1.0
        axis = str(up).upper()
        if axis not in UP_AXES:
            raise OptionError(f"up axis {up!r}: choose Y or Z")
        if not (np.isfinite(float(m)) and float(m) > 0):
            raise OptionError(f"meters per unit must be a positive number, got {m}")
        return CacheOptions(axis, float(m))


def usd_uv(b, polygons):
    """A bind's UVs for a USD stage: per vertex (N,2), or (values, corner indices) per face corner where the
    mesh had UV seams; None when it has none."""
    e = b.extra
    if "mesh_uv" in e:
        return np.asarray(e["mesh_uv"], dtype=np.float64)
    if "mesh_corner_vt" in e and polygons is not None:  # the OBJ's "vt u v [w]" lines, and each corner's
        lines = e["mesh_vt_text"].tobytes().decode("utf-8").split("\n")
        vt = np.array([[float(x) for x in line.split()[1:3]] for line in lines if line.strip()], dtype=np.float64)
        corner = np.asarray(e["mesh_corner_vt"], dtype=np.int64)
        if vt.shape[1:] == (2,) and len(corner) and corner.min() >= 0 and corner.max() < len(vt):
            return vt, corner
    return None


def as_3d(positions):
    """Positions (..., 3) as every animation format stores them: a 2D point set's get z = 0."""
    positions = np.asarray(positions)
    if positions.shape[-1] == 3:
        return positions
    return np.concatenate([positions, np.zeros(positions.shape[:-1] + (1,))], axis=-1)


def frame_normals(run, b, frames, stack, normals, rows):
    """World normals (g, N, 3) of a group of frames (positions ``frames``, cages ``stack``): the bind's
    per-vertex normals moved by the map (``"jacobian"``) or kept, else recomputed from each frame's
    positions; None where :func:`has_frame_normals` says there are none."""
    from ..io._common import vertex_normals
    from ._posed import fill_undefined_normals, moved_normals

    if normals == "drop":
        return None
    if normals == "keep" and "mesh_normals" in b.extra:
        return np.broadcast_to(b.extra["mesh_normals"], frames.shape)
    if normals == "jacobian" and "mesh_normals" in b.extra:
        moved, _, at = moved_normals(b, stack, rows, run)
        for k in range(len(frames)):
            fill_undefined_normals(run, b, moved[k], at, frames[k])
        return moved
    if not len(b.mesh_faces):
        return None
    return np.stack([vertex_normals(f, b.mesh_faces) for f in frames])


def has_frame_normals(b, normals):
    """Whether :func:`frame_normals` gives normals: not dropped, and moved, kept or made from the faces."""
    if normals == "drop":
        return False
    return len(b.mesh_faces) > 0 or (normals in ("keep", "jacobian") and "mesh_normals" in b.extra)


def rest_scene(run, name, b):
    """The GLB bytes a glTF animation starts from: the bound scene, or the rest mesh written as one."""
    from ..io import write_mesh
    from ..io.atomic import output_batch, scratch_folder
    from ._posed import output_faces

    if "mesh_gltf" in b.extra:
        return b.extra["mesh_gltf"].tobytes()
    if "mesh_corner_vt" in b.extra and "mesh_uv" not in b.extra:
        run.warn(f"{name}: glTF stores one UV per vertex; the per-corner UVs (UV seams) are dropped")
    with scratch_folder(name) as scratch:  # the rest mesh as a .glb, to read back
        tmp = os.path.join(scratch, "rest.glb")
        with output_batch(own=True):
            notes = write_mesh(tmp, with_z(b.mesh_vertices[None], b.mesh_vertices)[0], faces=output_faces(b),
                               uv=b.extra.get("mesh_uv"), colors=b.extra.get("mesh_colors"), normals=True)
        run.warn([n.replace(tmp, name) for n in notes])
        with open(tmp, "rb") as fh:
            return fh.read()


#: The largest GLB: its chunk lengths are uint32.
GLB_MAX_BYTES = 2**32 - 1


def check_memory(spans, points, budget, normals):
    """Refuse, before any work, what an animation file cannot hold: a text USD (``.usda``) whose frames would
    not fit in the budget (usd-core holds a text layer's every time sample until it is written; the other
    formats are streamed), or a glTF animation beyond a GLB's 4 GiB (its weights alone are K x K floats)."""
    for sp in spans or []:
        k = sp.stop - sp.start
        if extension(sp.name) == ".glb":
            size = 4 * k * k + 12 * k * points * (2 if normals != "drop" else 1)
            if size > GLB_MAX_BYTES:
                raise OptionError(f"{sp.name}: {k} frames of {points} vertices as glTF morph targets need "
                                  f"{size / 2**30:.1f} GiB, beyond a GLB's 4 GiB; write a point cache (.pc2, .usdc) "
                                  "or fewer frames")
        if extension(sp.name) == ".usda":
            from ..io.usd import usda_bytes_estimate

            need = usda_bytes_estimate(points, sp.stop - sp.start, normals=points if normals != "drop" else 0)[0]
            if need > budget:
                raise OptionError(f"{sp.name}: a text USD is held in memory until written: {need / 1e9:.2g} GB for "
                                  f"{sp.stop - sp.start} frames of {points} vertices, beyond the budget of "
                                  f"{budget / 1e9:.2g} GB; write .usdc (binary, streamed) or raise the memory budget",
                                  reason="memory")


class _Output:
    """One animation file, open from its first frame to its last: a glTF morph animation
    (:class:`gcdeform.io.gltf.AnimationWriter`), a PC2 or MDD (:class:`gcdeform.io.cache.PointCacheWriter`)
    or a USD stage (:class:`gcdeform.io.usd.UsdCacheWriter`)."""

    def __init__(self, run, name, k, fps, normals, options, rows):
        self.run, self.name, self.k, self.fps, self.normals, self.options = run, name, k, fps, normals, options
        self.rows, self.writer, self.with_normals = rows, None, False

    def open(self, b, n):
        ext = extension(self.name)
        self.with_normals = has_frame_normals(b, self.normals) and ext not in (".pc2", ".mdd")
        if ext == ".glb":
            from ..io.gltf import AnimationWriter

            self.writer = AnimationWriter(self.name, rest_scene(self.run, self.name, b), frames=self.k,
                                          fps=self.fps, normals=self.with_normals)
            self.run.warn(self.writer.notes)
        elif ext in USD_OUTPUTS:
            from ..io.usd import UsdCacheWriter
            from ._posed import output_faces

            faces = output_faces(b)
            self.writer = UsdCacheWriter(self.name, points=n, frames=self.k, fps=self.fps, faces=faces,
                                         uv=usd_uv(b, faces), normals="vertex" if self.with_normals else None,
                                         up_axis=self.options.up_axis, meters_per_unit=self.options.meters_per_unit)
        else:
            from ..io.cache import PointCacheWriter  # positions only: a client makes the normals

            self.writer = PointCacheWriter(self.name, points=n, frames=self.k, fps=self.fps)
        self.writer.__enter__()

    def write(self, b, pos, stack):
        pos = as_3d(with_z(pos, b.mesh_vertices))
        if self.writer is None:
            self.open(b, pos.shape[1])
        if self.with_normals:
            self.writer.write(pos, normals=frame_normals(self.run, b, pos, stack, self.normals, self.rows))
        else:
            self.writer.write(pos)

    def close(self):
        w, self.writer = self.writer, None
        w.__exit__(None, None, None)

    def abort(self):
        w, self.writer = self.writer, None
        if w is not None:
            w.__exit__(RuntimeError, RuntimeError("aborted"), None)


class Animations:
    """The animation outputs of a run: each opened at its first pose, written a pose group at a time
    (:meth:`write`), and complete (staged in the run's output batch) at its last pose. A context manager: an
    exception leaves none of them.

    Parameters
    ----------
    run : Run
    spans : list of Span
        The outputs and the poses each holds (:func:`animation_spans`).
    fps : float
    normals : str
        The normals mode (:func:`gcdeform.pipeline._posed.normals_mode`).
    options : CacheOptions
    rows : int
        Points per chunk of the normals' Jacobians.
    """

    def __init__(self, run, spans, fps, normals, options, rows):
        self.spans, self.outputs = spans, []
        for sp in spans:
            k = sp.stop - sp.start
            self.outputs.append(_Output(run, sp.name, k, fps, normals, options, rows))

    def __enter__(self):
        return self

    def write(self, b, g0, pos, stack):
        """Poses ``g0 : g0 + len(pos)`` of the run: positions (g, N, d), cages (g, V, d); ``b`` the bind record."""
        g1 = g0 + len(pos)
        for sp, out in zip(self.spans, self.outputs, strict=True):
            s, e = max(sp.start, g0), min(sp.stop, g1)
            if s < e:
                out.write(b, pos[s - g0:e - g0], stack[s - g0:e - g0])
                if e == sp.stop:
                    out.close()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            for out in self.outputs:
                out.abort()
        return False
