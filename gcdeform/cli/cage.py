"""``gcdeform cage``: generate a cage for a mesh or point set."""

import click

from ._common import Console, command, echo_json, fail, force_option, out, quiet_option


@click.command(short_help="Generate (or repair) a cage around a mesh.")
@click.argument("mesh")
@click.option("-o", "--output", required=True, help="The cage file to write (.obj, .ply, .off, ...).")
@click.option("--faces", "faces", type=int, default=None,
              help="At most this many faces (at least 20; default 500).")
@click.option("--offset", type=float, default=None,
              help="Distance of the cage from the mesh, as a fraction of the mesh's bounding-box diagonal "
                   "(default 0.02, then 0.025, 0.015 and 0.03 until one gives a valid cage). Every mesh vertex "
                   "ends inside with a clearance of at least half of it.")
@click.option("--quads", is_flag=True,
              help="A quad-dominant cage: nearly coplanar triangle pairs become quads (write .obj, .ply or .off). "
                   "It is valid as bind splits quads (--quads split4).")
@click.option("--repair", is_flag=True,
              help="MESH is a cage to repair, not a mesh to enclose: remove duplicate faces, unreferenced vertices "
                   "and line elements, close small holes, orient the faces outward. Vertices keep their order.")
@click.option("--json", "as_json", is_flag=True,
              help="Machine-readable output (schema gcdeform.cage/1; with --repair gcdeform.repair/1).")
@force_option
@quiet_option
@command
def cage(mesh, output, faces, offset, quads, repair, as_json, force, quiet):
    """Generate a cage around MESH (any mesh: open, several parts, a triangle soup, or a point set).

    The cage is closed, manifold, outward oriented and free of
    self-intersections, and holds every vertex of MESH strictly inside:
    'gcdeform check CAGE MESH' accepts it, and 'gcdeform bind' can use it.

    With --repair, MESH is an existing cage that check refuses (a missing
    triangle, duplicated faces, a stray line element, faces turned the wrong
    way): each change is listed with the faces it touched, and what cannot be
    fixed without changing the shape is refused with the reason.

    \b
    Examples:
      gcdeform cage body.obj -o cage.obj && gcdeform bind body.obj cage.obj -o body.npz
      gcdeform cage --repair their_cage.obj -o fixed_cage.obj
    """
    from ..cagegen import MIN_FACES
    from ..pipeline import cage_file, repair_file

    if repair:
        given = [name for name, x in (("--faces", faces), ("--offset", offset), ("--quads", quads or None))
                 if x is not None]
        if given:
            fail(f"{', '.join(given)}: options of cage generation; --repair keeps the cage's faces")
        r = repair_file(mesh, output, force=force, events=Console(quiet))
        if as_json:
            echo_json(r.as_dict())
        elif not quiet:
            for c in r.changes:
                shown = " ".join(map(str, c.faces[:20])) + (" ..." if len(c.faces) > 20 else "")
                out(f"{c.kind:<22} {c.message}" + (f" (faces {shown})" if c.faces else ""))
            out(f"{r.output}: {r.faces} faces, {r.vertices} vertices" + ("" if r.changes else "; nothing to repair"))
        return
    faces = 500 if faces is None else faces
    if faces < MIN_FACES:
        fail(f"--faces must be at least {MIN_FACES}, got {faces}")
    if offset is not None and not 0 < offset < 0.5:
        fail(f"--offset is a fraction of the bounding-box diagonal in (0, 0.5), got {offset:g}")
    if quads and output.lower().endswith((".stl", ".glb", ".gltf")):
        fail(f"{output}: STL and glTF hold triangles only; write a quad cage to .obj, .ply or .off")
    r = cage_file(mesh, output, faces=faces, offset=offset, quad_dominant=quads, force=force, events=Console(quiet))
    if as_json:
        echo_json(r.as_dict())
    elif not quiet:
        s = r.stats
        kinds = f" ({s['quads']} quads)" if quads else ""
        out(f"{r.output}: {s['faces']} faces{kinds}, {s['vertices']} vertices, genus {s['genus']}, offset "
            f"{s['offset_fraction']:g} of the diagonal; clearance min {s['min_clearance']:.4g} mean "
            f"{s['mean_clearance']:.4g}; fit p95 {s['fit_p95']:.4f} max {s['fit_max']:.4f} of the diagonal; "
            f"{s['seconds']:.1f} s")
