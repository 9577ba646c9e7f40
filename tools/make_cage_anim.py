"""Build arm_cage_anim.pc2 beside the arm: SuperCages' cage animation as Blender exports it.

``arm_cageAnim.txt`` keys three poses (0, 1.5 and 3 s) as per-vertex offsets from the rest cage. Sampled
at 24 frames a second with linear interpolation between keys, that is 73 poses (0 to 3 s), which Blender
3.4 (Debian's ``blender``) is given as shape keys on the cage and exports with its own PC2 exporter
(``tests/blender_client.export_cage_animation``: scene frames 1 to 73, "Convert to Y-up" off), so the
file is what a user's Blender writes: a PC2 header with start frame 1, sample rate 1, then 73 x 58 x 3
float32. The script checks that the file holds the poses, rounded to float32.

Run: python tools/make_cage_anim.py   (needs Blender)
"""

import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "gcdeform" / "data" / "arm"
sys.path.insert(0, str(ROOT / "tests"))

import blender_client as bc  # noqa: E402

FPS = 24


def keyframes(path):
    """(times (K,), offsets (K, V, 3)) of a SuperCages ``k TIME`` / ``c KEY dx dy dz`` file."""
    times, offsets = [], {}
    for line in pathlib.Path(path).read_text().splitlines():
        parts = line.split()
        if parts and parts[0] == "k":
            times.append(float(parts[1]))
        elif parts and parts[0] == "c":
            offsets.setdefault(int(parts[1]), []).append([float(x) for x in parts[2:5]])
    return np.array(times), np.stack([np.array(offsets[k]) for k in range(len(times))])


def poses():
    rest = bc.obj_vertices(DATA / "arm_cage.obj")
    times, offsets = keyframes(DATA / "arm_cageAnim.txt")
    t = np.arange(int(round(times[-1] * FPS)) + 1) / FPS
    moved = np.stack([np.stack([np.interp(t, times, offsets[:, v, c]) for c in range(3)], axis=1)
                      for v in range(len(rest))], axis=1)  # (T, V, 3)
    return (rest + moved).astype(np.float32)


def main():
    if bc.blender() is None:
        sys.exit("Blender not installed")
    p = poses()
    out = DATA / "arm_cage_anim.pc2"
    bc.export_cage_animation(DATA / "arm_cage.obj", p, out, frame_start=1, fps=FPS)
    header, frames = bc.read_pc2(out)
    assert header["start"] == 1.0 and np.array_equal(frames, p), np.abs(frames - p).max()
    print(bc.version(), out, header)


if __name__ == "__main__":
    main()
