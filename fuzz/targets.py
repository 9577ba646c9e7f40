"""The fuzz targets: one per reader (and the bind-file loader), each with its seeds, edits and entry points.

A :class:`Target` names the seed families it mutates (:func:`fuzz.seeds.build`), the edits that fit its
format (:mod:`fuzz.mutate`), its in-process entry points (every library function that reads such a
file: the reader, and the pipeline functions built on it) and the commands that read such a file
(the out-of-process check). Each entry point gets the mutated file's path and an :class:`Env` of
well-formed companion files (a cage, a pose, points); what counts as a defect is in :mod:`fuzz.check`.
"""

import os
from dataclasses import dataclass, field

from . import mutate


@dataclass
class Env:
    """Well-formed companions of a mutated input, and the output folder (seeds: :func:`fuzz.seeds.build`)."""

    seeds: object
    out: str

    def __getattr__(self, name):
        return os.path.join(self.seeds, {"cage": "arm_cage.obj", "pose": "arm_pose.obj", "points": "bind_points.npy",
                                         "square": "square.txt", "points2d": "points2d.npy",
                                         "bind": "points.npz", "bind2d": "square2d.npz"}[name])


@dataclass
class Entry:
    """An in-process entry point: ``fn(path, env)``; ``names`` -- its errors must name the input file;
    ``outputs`` -- glob patterns of what it may leave in ``env.out``."""

    label: str
    fn: object
    names: bool = True
    outputs: tuple = ()


@dataclass
class Target:
    """A reader under fuzz. ``kinds``: seed families; ``ops``: edits; ``entries``: in-process calls;
    ``commands``: argv templates for the CLI check (``{in}``, and :class:`Env` names in braces) with the
    output patterns a success may leave; ``tree``: the input is a folder (a Zarr store)."""

    name: str
    kinds: tuple
    ops: list
    entries: list
    commands: list = field(default_factory=list)
    tree: bool = False


def _mesh(p, env):
    from gcdeform.io import read_mesh

    read_mesh(p)


def _mesh_merge(p, env):
    from gcdeform.io import read_mesh

    read_mesh(p, merge=True)


def _cage(p, env):
    from gcdeform.io import read_cage

    read_cage(p)


def _cage_split4(p, env):
    from gcdeform.io import read_cage

    read_cage(p, split="split4")


def _cage_stack(p, env):
    from gcdeform.io import read_cage_stack

    read_cage_stack(p)


def _polygon(p, env):
    from gcdeform.io import is_polygon_cage_file, read_polygon_cage

    is_polygon_cage_file(p)
    read_polygon_cage(p)


def _check_cage(p, env):
    from gcdeform import pipeline

    pipeline.check_files(p)


def _check_mesh(p, env):
    from gcdeform import pipeline

    pipeline.check_files(env.cage, mesh=p)


def _info_cage(p, env):
    from gcdeform import pipeline

    pipeline.info_file(p)


def _load(p, env):
    from gcdeform import bindfile

    bindfile.load(p)


def _load_lazy(p, env):
    from gcdeform import bindfile

    b = bindfile.load(p, lazy=True)
    b.rows(0, len(b.mesh_vertices))


def _info_bind(p, env):
    from gcdeform import pipeline

    pipeline.info_file(p, faces=True)


def _apply(p, env):
    from gcdeform import pipeline

    pose = env.square if "square2d" in os.path.basename(p) else env.pose
    pipeline.apply_files(p, [pose], os.path.join(env.out, "posed.ply"))


def _report(p, env):
    from gcdeform import pipeline

    pose = env.square if "square2d" in os.path.basename(p) else env.pose
    pipeline.report_files(p, [pose])


def _apply_stack(p, env):
    from gcdeform import pipeline

    pipeline.apply_files(env.bind, [p], os.path.join(env.out, "f{index}.ply"))


MESH = [Entry("read_mesh", _mesh), Entry("read_mesh(merge)", _mesh_merge), Entry("read_cage", _cage),
        Entry("read_cage(split4)", _cage_split4)]
CAGE = [Entry("check_files(cage)", _check_cage), Entry("check_files(mesh)", _check_mesh, names=False),
        Entry("info_file(cage)", _info_cage)]
MESH_COMMANDS = [(["check", "{in}"], ()), (["bind", "{in}", "{cage}", "-o", "b.npz"], ("b.npz",)),
                 (["bind", "{points}", "{in}", "-o", "b.npz"], ("b.npz",)), (["info", "{in}"], ())]
BIND = [Entry("load", _load), Entry("load(lazy)+rows", _load_lazy), Entry("info_file", _info_bind),
        Entry("apply_files", _apply, names=False, outputs=("posed.ply",)),
        Entry("report_files", _report, names=False)]
BIND_COMMANDS = [(["info", "{in}"], ()), (["apply", "{in}", "{pose}", "-o", "posed.ply"], ("posed.ply",)),
                 (["report", "{in}", "{pose}"], ())]

TARGETS = {t.name: t for t in [
    Target("obj", ("obj",), mutate.TEXT, MESH + CAGE + [Entry("read_polygon_cage", _polygon)], MESH_COMMANDS),
    Target("off", ("off",), mutate.TEXT, MESH + CAGE, MESH_COMMANDS),
    Target("ply_ascii", ("ply_ascii",), mutate.TEXT, MESH + CAGE, MESH_COMMANDS),
    Target("ply_binary", ("ply_binary",), mutate.PLY_BINARY, MESH + CAGE, MESH_COMMANDS),
    Target("stl_ascii", ("stl_ascii",), mutate.TEXT, MESH + CAGE, MESH_COMMANDS),
    Target("stl_binary", ("stl_binary",), mutate.BINARY, MESH + CAGE, MESH_COMMANDS),
    Target("glb", ("glb",), mutate.GLB, MESH + CAGE, MESH_COMMANDS),
    Target("gltf", ("gltf",), mutate.GLTF, MESH + CAGE, MESH_COMMANDS),
    Target("npy", ("npy",), mutate.NPY,
           [Entry("read_mesh", _mesh), Entry("read_cage_stack", _cage_stack), Entry("read_polygon_cage", _polygon),
            Entry("apply_files(stack)", _apply_stack, names=False, outputs=("f*.ply",))],
           [(["bind", "{in}", "{cage}", "-o", "b.npz"], ("b.npz",)),
            (["apply", "{bind}", "{in}", "-o", "f{index}.ply"], ("f*.ply",))]),
    Target("xyz", ("xyz",), mutate.TEXT, [Entry("read_mesh", _mesh), Entry("check_files(mesh)", _check_mesh)],
           [(["bind", "{in}", "{cage}", "-o", "b.npz"], ("b.npz",))]),
    Target("polygon2d", ("polygon2d",), mutate.TEXT + mutate.NPY[-2:],
           [Entry("read_polygon_cage", _polygon), Entry("check_files(cage)", _check_cage)],
           [(["check", "{in}"], ()), (["bind", "{points2d}", "{in}", "-o", "b.npz"], ("b.npz",))]),
    Target("bind_npz", ("bind_npz",), mutate.NPZ, BIND, BIND_COMMANDS),
    Target("bind_zarr", ("bind_zarr",), [], BIND, BIND_COMMANDS, tree=True),
]}
