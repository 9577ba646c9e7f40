"""``gcdeform bind``: coordinates of a mesh's vertices w.r.t. a cage, written to a bind file."""

import click

from ._common import (
    Console,
    command,
    coords_option,
    exit_faces_option,
    fix_orientation_option,
    force_option,
    memory_option,
    merge_option,
    parse_exit_faces,
    quads_option,
    quiet_option,
    scheduler_option,
)


@click.command(short_help="Green Coordinates of a mesh in a cage, to a bind file.")
@click.argument("mesh")
@click.argument("cage")
@click.option("-o", "--output", required=True,
              help="The bind file to write: NAME.npz, or NAME.zarr (a Zarr store: a folder, or an fsspec URL "
                   "such as s3://bucket/NAME.zarr).")
@click.option("--float32", is_flag=True, help="Store coordinates as float32 (computed in float64); halves the file.")
@exit_faces_option
@fix_orientation_option
@merge_option
@quads_option
@coords_option
@force_option
@memory_option
@scheduler_option
@quiet_option
@command
def bind(mesh, cage, output, float32, exit_faces, fix_orientation, merge, quads, coords, force, memory, scheduler,
         quiet):
    """Compute the Green Coordinates of every MESH vertex in CAGE.

    CAGE is a closed, manifold triangle (or polygon) cage, outward oriented.
    Vertices outside it are an error unless --exit-faces is given; vertices on
    it get the limit from the inside. MESH may be a point set (.xyz, .npy,
    vertex-only .obj/.ply).

    \b
    Examples:
      gcdeform bind fixtures/arm/arm.obj fixtures/arm/arm_cage.obj -o arm.npz
      gcdeform bind body.ply partial_cage.obj --exit-faces 3,17,18 -o body.npz
      gcdeform bind scan.ply cage.obj --float32 -o scan.zarr
    """
    from ..pipeline import bind_file

    con = Console(quiet)
    if not output.lower().rstrip("/").endswith((".npz", ".zarr")):
        raise click.BadParameter(f"{output}: writes a bind file, NAME.npz or a Zarr store NAME.zarr", param_hint="-o")
    exits = parse_exit_faces(exit_faces)
    r = bind_file(mesh, cage, output, kind=coords, exit_faces=exits, float32=float32,
                  fix_orientation=fix_orientation, merge=merge, quads=quads, force=force, memory=memory,
                  scheduler=scheduler, events=con)
    notes = "".join([f", {r.exterior} outside through exit faces" if r.exterior else "",
                     f", {r.on_surface} on the cage surface" if r.on_surface else ""])
    cells = "edges" if r.dim == 2 else "faces"
    split = f" ({r.cage_faces} triangles, {r.split})" if r.split not in ("none", "bilinear") else ""
    if r.split == "bilinear":
        split = f" ({r.quads} bilinear quads, {r.cage_faces} triangles)"
    con.info(f"bound {r.points} vertices{notes} to a cage of {r.cage_vertices} vertices / {r.cage_polygons} {cells}"
             f"{split} -> {r.output}")
