"""The rooms of the package and what each may import, read from the source (every import, at module level
or inside functions): the math core knows no files and no command line, files know no jobs, jobs know no
command line, and only the command line knows click."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "gcdeform"

#: the math core: arrays in, arrays out (numba kernels and their numpy twins have rules of their own)
CORE = ("arrays", "binders", "budget", "cagegen", "cagerepair", "constants", "coordinates",
        "deformation", "distance", "errors", "exterior", "fitting", "green2d", "green3d", "intersect", "jacobian",
        "metrics", "mvc", "normals", "polygons", "poses", "splats", "streaming", "_typing", "_optional", "analysis")

#: room -> what it may not import (gcdeform's rooms by their first name, and other packages)
RULES = {
    "kernels": ("io", "bindfile", "pipeline", "cli", "binding", "binders", "coordinates", "green3d", "green2d", "mvc",
                "deformation", "jacobian", "metrics", "exterior", "distance", "intersect", "polygons", "streaming",
                "distributed", "plain", "click"),
    "plain": ("io", "pipeline", "cli", "binding", "kernels", "distributed", "numba", "click"),
    **{room: ("io", "bindfile", "pipeline", "cli", "binding", "distributed", "click") for room in CORE},
    "io": ("pipeline", "cli", "binding", "bindfile", "click"),
    "bindfile": ("pipeline", "cli", "binding", "click"),
    "pipeline": ("cli", "click"),
    "binding": ("cli", "click"),
    "distributed": ("pipeline", "cli", "binding", "click"),
}


def imports(path, root=ROOT):
    """(first name of each gcdeform room imported, top-level names of other packages) of one module."""
    package = path.relative_to(root.parent).with_suffix("").parts[:-1]  # gcdeform, gcdeform.io, ...
    rooms, others = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(package[:len(package) - (node.level - 1)])
                target = base + (node.module.split(".") if node.module else [])
                if len(target) == 1:  # from .. import x, y: the rooms x and y
                    rooms.update(a.name for a in node.names)
                else:
                    rooms.add(target[1])
            elif node.module.split(".")[0] == "gcdeform":
                if "." in node.module:
                    rooms.add(node.module.split(".")[1])
                else:  # from gcdeform import arrays, pipeline: each name a room
                    rooms.update(a.name for a in node.names)
            else:
                others.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                (rooms.add(parts[1]) if parts[0] == "gcdeform" and len(parts) > 1 else others.add(parts[0]))
    return rooms, others


def modules():
    return sorted(p for p in ROOT.rglob("*.py"))


def room_of(path):
    return path.relative_to(ROOT).with_suffix("").parts[0]


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_each_room_imports_only_what_it_may(path):
    room = room_of(path)
    rooms, others = imports(path)
    forbidden = set(RULES.get(room, ("click",) if room != "cli" else ()))
    bad = sorted((rooms - {room}) & forbidden | others & forbidden)
    assert not bad, f"{path.relative_to(ROOT)} ({room}) imports {bad}"


def test_the_rules_name_real_rooms_and_catch_a_violation(tmp_path):
    names = {room_of(p) for p in modules()}
    for room, forbidden in RULES.items():
        assert room in names, room
        assert all(f in names or f in ("click", "numba") for f in forbidden), (room, forbidden)
    # the reader sees a relative import of a forbidden room, inside a function too
    fake = ROOT / "kernels" / "green3d.py"
    rooms, _ = imports(fake)
    assert "constants" in rooms or "arrays" in rooms
    probe = tmp_path / "gcdeform" / "arrays.py"
    probe.parent.mkdir()
    probe.write_text("def f():\n    from .io import read_mesh\n    from . import pipeline\n    import click\n"
                     "    from gcdeform import binding, cli\n")
    assert imports(probe, root=tmp_path / "gcdeform") == ({"io", "pipeline", "binding", "cli"}, {"click"})
