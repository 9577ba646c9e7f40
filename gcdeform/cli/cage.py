"""``gcdeform cage``: generate a cage for a mesh or point set."""

import click

from ._common import Console, command, echo_json, fail, out, quiet_option


@click.command()
@click.argument("mesh")
@click.option("-o", "--output", required=True, help="The cage file to write (.obj, .ply, .off, ...).")
@click.option("--faces", "faces", type=int, default=500, show_default=True,
              help="At most this many faces (at least 20).")
@click.option("--offset", type=float, default=None,
              help="Distance of the cage from the mesh, as a fraction of the mesh's bounding-box diagonal "
                   "(default 0.02, then 0.025, 0.015 and 0.03 until one gives a valid cage). Every mesh vertex "
                   "ends inside with a clearance of at least half of it.")
@click.option("--quads", is_flag=True,
              help="A quad-dominant cage: nearly coplanar triangle pairs become quads (write .obj, .ply or .off). "
                   "It is valid as bind splits quads (--quads split4).")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output (schema gcdeform.cage/1).")
@quiet_option
@command
def cage(mesh, output, faces, offset, quads, as_json, quiet):
    """Generate a cage around MESH (any mesh: open, several parts, a triangle soup, or a point set).

    The cage is closed, manifold, outward oriented and free of
    self-intersections, and holds every vertex of MESH strictly inside:
    'gcdeform check CAGE MESH' accepts it, and 'gcdeform bind' can use it.

    \b
    Example:
      gcdeform cage body.obj -o cage.obj && gcdeform bind body.obj cage.obj -o body.npz
    """
    from ..cagegen import MIN_FACES
    from ..pipeline import cage_file

    if faces < MIN_FACES:
        fail(f"--faces must be at least {MIN_FACES}, got {faces}")
    if offset is not None and not 0 < offset < 0.5:
        fail(f"--offset is a fraction of the bounding-box diagonal in (0, 0.5), got {offset:g}")
    if quads and output.lower().endswith((".stl", ".glb", ".gltf")):
        fail(f"{output}: STL and glTF hold triangles only; write a quad cage to .obj, .ply or .off")
    r = cage_file(mesh, output, faces=faces, offset=offset, quads=quads, events=Console(quiet))
    if as_json:
        echo_json(r.as_dict())
    elif not quiet:
        s = r.stats
        kinds = f" ({s['quads']} quads)" if quads else ""
        out(f"{r.output}: {s['faces']} faces{kinds}, {s['vertices']} vertices, genus {s['genus']}, offset "
            f"{s['offset_fraction']:g} of the diagonal; clearance min {s['min_clearance']:.4g} mean "
            f"{s['mean_clearance']:.4g}; fit p95 {s['fit_p95']:.4f} max {s['fit_max']:.4f} of the diagonal; "
            f"{s['seconds']:.1f} s")
