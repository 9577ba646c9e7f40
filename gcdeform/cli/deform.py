"""``gcdeform deform``: bind and apply in one pass; the coordinates are never stored."""

import click

from ._common import (
    Console,
    command,
    coords_option,
    exit_faces_option,
    fix_orientation_option,
    float32_positions_option,
    force_option,
    fps_option,
    frame_range_option,
    frames_option,
    memory_option,
    merge_option,
    normals_option,
    parse_exit_faces,
    poses_output_option,
    quads_option,
    quiet_option,
    scheduler_option,
    usd_option,
)


@click.command(short_help="Bind and apply in one pass, nothing stored.")
@click.argument("mesh")
@click.argument("cage")
@click.argument("cages", nargs=-1, required=True)
@poses_output_option
@frames_option
@fps_option
@frame_range_option
@usd_option
@float32_positions_option
@normals_option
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
def deform(mesh, cage, cages, output, frames, fps, frame_range, up_axis, meters_per_unit, float32, normals, exit_faces,
           fix_orientation, merge, quads, coords, force, memory, scheduler, quiet):
    """Deform MESH, bound to the rest CAGE, by each deformed cage in CAGES.

    The same result as bind then apply, in one pass: each chunk of vertices
    gets its coordinates, every pose is applied to them, and they are
    dropped. Nothing is stored, so memory stays within --memory whatever the
    mesh size. The choice for one-off jobs; bind once and apply for many
    separate runs of poses.

    \b
    Examples:
      gcdeform deform arm.obj arm_cage.obj pose.obj -o arm_posed.ply
      gcdeform deform scan.ply cage.obj poses/*.obj -o 'out/{stem}.ply' --memory 2GB
      gcdeform deform body.obj cage.obj cage_walk.pc2 -o body_walk.pc2
    """
    from ..pipeline import deform_files

    con = Console(quiet)
    r = deform_files(mesh, cage, cages, output, kind=coords, exit_faces=parse_exit_faces(exit_faces),
                     frames=frames, fps=fps, frame_range=frame_range, up_axis=up_axis,
                     meters_per_unit=meters_per_unit, float32=float32, normals=normals, fix_orientation=fix_orientation,
                     merge=merge, quads=quads, force=force, memory=memory, scheduler=scheduler, events=con)
    names = r.outputs
    con.info(f"deformed {r.points} vertices by {len(r.poses)} pose(s): {names[0]}"
             + (f" ... {names[-1]}" if len(names) > 1 else ""))
