"""``gcdeform apply``: the bound mesh deformed by each given cage, one output per cage."""

import click

from ._common import (
    Console,
    command,
    float32_positions_option,
    force_option,
    fps_option,
    frame_range_option,
    frames_option,
    memory_option,
    normals_option,
    poses_output_option,
    quiet_option,
    scheduler_option,
    usd_option,
)


@click.command(short_help="Deform the bound mesh by each deformed cage.")
@click.argument("coords")
@click.argument("cages", nargs=-1, required=True)
@poses_output_option
@frames_option
@fps_option
@frame_range_option
@usd_option
@float32_positions_option
@normals_option
@force_option
@memory_option
@scheduler_option
@quiet_option
@command
def apply(coords, cages, output, frames, fps, frame_range, up_axis, meters_per_unit, float32, normals, force, memory,
          scheduler, quiet):
    """Deform the bound mesh by each deformed cage in CAGES.

    A cage is a mesh file with the rest cage's vertices and faces (in any face
    order, each face's corners in any cyclic rotation), a .npy of shape
    (V,3) or (K,V,3) (K cages), or a cage animation: a point cache (.pc2
    .mdd .usd .usdc .usda) or an animated .glb, one cage per frame. The
    output keeps the mesh's faces and vertex order; its format follows the
    extension (.ply .obj .off .stl .glb .npy .xyz), and a point cache
    (.pc2 .mdd .usd .usdc .usda) holds every pose as a frame. Poses are
    applied in batched products, the coordinates read a chunk of rows at a
    time (never the whole matrix).

    \b
    Examples:
      gcdeform apply arm.npz pose.obj -o posed.ply
      gcdeform apply arm.npz rest.obj pose.obj --frames 24 -o 'frames/f{index:03d}.ply'
      gcdeform apply arm.npz cage_anim.pc2 -o arm_anim.pc2
    """
    from ..pipeline import apply_files
    from ..pipeline._animations import CACHE_OUTPUTS

    con = Console(quiet)
    r = apply_files(coords, cages, output, frames=frames, fps=fps, frame_range=frame_range, up_axis=up_axis,
                    meters_per_unit=meters_per_unit, float32=float32, normals=normals, force=force, memory=memory,
                    scheduler=scheduler, events=con)
    names = r.outputs
    if len(names) < len(r.poses) or names[0].lower().endswith(CACHE_OUTPUTS):
        con.info(f"wrote {len(r.poses)} frames as one animation: {names[0]}" if len(names) == 1 else
                 f"wrote {len(r.poses)} frames as {len(names)} animations: {names[0]} ... {names[-1]}")
    else:
        con.info(f"wrote {len(names)} mesh(es): {names[0]}" + (f" ... {names[-1]}" if len(names) > 1 else ""))
