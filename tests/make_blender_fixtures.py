"""Make tests/fixtures/blender/: a cage animation exported by Blender's own PC2 and MDD exporters.

    PYTHONPATH=. python tests/make_blender_fixtures.py

Poses (3 frames, the arm cage's 58 vertices): the rest cage (gcdeform/data/arm/arm_cage.obj), the posed
cage (arm_cage_pose1.obj, same vertex order) and their midpoint (rest + pose1) / 2, as float32. They are
written to arm_cage_anim_poses.npy, then tests/blender_client.export_cage_animation has Blender animate the
cage through them (scene frames 1, 2, 3 at 24 fps) and export arm_cage_anim.pc2 and arm_cage_anim.mdd.
The script then checks both files with blender_client's own readers.
"""

import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import blender_client as bc  # noqa: E402

DATA = HERE.parent / "gcdeform" / "data" / "arm"
OUT = HERE / "fixtures" / "blender"
CAGE = DATA / "arm_cage.obj"
FRAME_START, FPS = 1, 24


def poses():
    """The (3, 58, 3) float32 poses: rest, pose1, their midpoint."""
    rest = bc.obj_vertices(CAGE)
    pose1 = bc.obj_vertices(DATA / "arm_cage_pose1.obj")
    assert rest.shape == pose1.shape
    return np.stack([rest, pose1, (rest + pose1) / 2]).astype(np.float32)


def main():
    if bc.blender() is None:
        sys.exit("Blender not installed")
    OUT.mkdir(parents=True, exist_ok=True)
    p = poses()
    np.save(OUT / "arm_cage_anim_poses.npy", p)
    for ext in ("pc2", "mdd"):
        bc.export_cage_animation(CAGE, p, OUT / f"arm_cage_anim.{ext}", frame_start=FRAME_START, fps=FPS)
    header, frames = bc.read_pc2(OUT / "arm_cage_anim.pc2")
    assert np.array_equal(frames, p), np.abs(frames - p).max()
    times, mframes = bc.read_mdd(OUT / "arm_cage_anim.mdd")
    assert np.array_equal(mframes, p), np.abs(mframes - p).max()
    print(bc.version())
    print("pc2", header)
    print("mdd times", times.tolist(), "frames", mframes.shape)


if __name__ == "__main__":
    main()
