"""``gcdeform apply``: the bound mesh deformed by each given cage, one output per cage."""

import click

from ._common import (
    Console,
    command,
    float32_positions_option,
    force_option,
    fps_option,
    frames_option,
    memory_option,
    normals_option,
    poses_output_option,
    quiet_option,
    scheduler_option,
)


@click.command(short_help="Deform the bound mesh by each deformed cage.")
@click.argument("coords")
@click.argument("cages", nargs=-1, required=True)
@poses_output_option
@frames_option
@fps_option
@float32_positions_option
@normals_option
@force_option
@memory_option
@scheduler_option
@quiet_option
@command
def apply(coords, cages, output, frames, fps, float32, normals, force, memory, scheduler, quiet):
    """Deform the bound mesh by each deformed cage in CAGES.

    A cage is a mesh file with the rest cage's vertices and faces (in any face
    order, each face's corners in any cyclic rotation), or a .npy of shape
    (V,3) or (K,V,3) (K cages). The output keeps the mesh's faces and vertex
    order; its format follows the extension (.ply .obj .off .stl .glb .npy
    .xyz). Poses are applied in batched products, the coordinates read a
    chunk of rows at a time (never the whole matrix).

    \b
    Examples:
      gcdeform apply arm.npz pose.obj -o posed.ply
      gcdeform apply arm.npz rest.obj pose.obj --frames 24 -o 'frames/f{index:03d}.ply'
    """
    from ..pipeline import apply_files

    con = Console(quiet)
    r = apply_files(coords, cages, output, frames=frames, fps=fps, float32=float32, normals=normals, force=force,
                    memory=memory, scheduler=scheduler, events=con)
    names = r.outputs
    if len(names) == 1 and len(r.poses) > 1:
        con.info(f"wrote {len(r.poses)} frames as one animation: {names[0]}")
    else:
        con.info(f"wrote {len(names)} mesh(es): {names[0]}" + (f" ... {names[-1]}" if len(names) > 1 else ""))
