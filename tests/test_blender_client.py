"""Blender as the client (tests/blender_client.py): its Mesh Cache modifier reads the PC2 and MDD files that
a minimal writer makes exactly, frame k at scene frame k; the fixtures its exporters made
(tests/fixtures/blender/) hold the poses they were given. The tests that run Blender skip without it."""

import pathlib

import blender_client as bc
import numpy as np
import pytest

HERE = pathlib.Path(__file__).resolve().parent
DATA = HERE.parent / "gcdeform" / "data" / "arm"
FIXTURES = HERE / "fixtures" / "blender"
MESH, CAGE = DATA / "arm.obj", DATA / "arm_cage.obj"

needs_blender = pytest.mark.needs_blender  # skips without Blender, fails under CI=true (tests/facilities.py)


def arm_frames(count=4, seed=0):
    """(count, 2089, 3) float32 frames of the arm mesh: frame k the rest arm shifted by 10 k along x and
    jittered (unit noise), so each frame is told apart from the others and from the rest mesh."""
    rest = bc.obj_vertices(MESH)
    rng = np.random.default_rng(seed)
    shift = np.array([10.0, 0.0, 0.0])
    return np.stack([rest + k * shift + rng.standard_normal(rest.shape) for k in range(count)]).astype(np.float32)


# --- the committed fixtures, by our own readers (no Blender needed) ---

def test_fixture_pc2_holds_the_poses():
    poses = np.load(FIXTURES / "arm_cage_anim_poses.npy")
    header, frames = bc.read_pc2(FIXTURES / "arm_cage_anim.pc2")
    assert poses.shape == (3, 58, 3) and poses.dtype == np.float32
    assert header == {"version": 1, "points": 58, "start": 1.0, "sampling": 1.0, "frames": 3}
    np.testing.assert_array_equal(frames, poses)


def test_fixture_mdd_holds_the_poses():
    poses = np.load(FIXTURES / "arm_cage_anim_poses.npy")
    times, frames = bc.read_mdd(FIXTURES / "arm_cage_anim.mdd")
    np.testing.assert_array_equal(times, np.float32([0.0, 1 / 24, 2 / 24]))
    np.testing.assert_array_equal(frames, poses)  # no rest frame: use_rest_frame=False


def test_fixture_poses_are_the_cage_poses():
    rest, pose1 = bc.obj_vertices(CAGE), bc.obj_vertices(DATA / "arm_cage_pose1.obj")
    poses = np.load(FIXTURES / "arm_cage_anim_poses.npy")
    np.testing.assert_array_equal(poses, np.stack([rest, pose1, (rest + pose1) / 2]).astype(np.float32))


def test_own_readers_round_trip(tmp_path):
    frames = arm_frames(3)[:, :5]
    bc.write_pc2(tmp_path / "a.pc2", frames, start=2.0, sampling=0.5)
    header, back = bc.read_pc2(tmp_path / "a.pc2")
    assert header == {"version": 1, "points": 5, "start": 2.0, "sampling": 0.5, "frames": 3}
    np.testing.assert_array_equal(back, frames)
    bc.write_mdd(tmp_path / "a.mdd", frames, fps=25.0)
    times, back = bc.read_mdd(tmp_path / "a.mdd")
    np.testing.assert_array_equal(times, np.float32([0, 0.04, 0.08]))
    np.testing.assert_array_equal(back, frames)


# --- Blender ---

@needs_blender
@pytest.mark.parametrize("ext", ["pc2", "mdd"])
def test_mesh_cache_reads_our_file_exactly(tmp_path, ext):
    """The harness: a file written by the minimal writer, read by the Mesh Cache modifier (settings
    bc.EXACT), gives at scene frame k the file's frame k, to the bit. The PC2 header's start and sampling
    and MDD's times are odd on purpose: the modifier ignores them in its default time mode 'FRAME'."""
    frames = arm_frames(4)
    path = tmp_path / f"arm.{ext}"
    if ext == "pc2":
        bc.write_pc2(path, frames, start=5.0, sampling=0.5)
    else:
        bc.write_mdd(path, frames, times=[3.0, 7.0, 7.5, 100.0])
    got = bc.cache_positions(MESH, path, [0, 1, 2, 3, 1.6, -2, 9])
    assert got.shape == (7, 2089, 3) and got.dtype == np.float32
    np.testing.assert_array_equal(got[:4], frames)
    np.testing.assert_array_equal(got[4], frames[2])  # 'NONE' rounds to the nearest frame
    np.testing.assert_array_equal(got[5], frames[0])  # clamped to the first frame
    np.testing.assert_array_equal(got[6], frames[3])  # and to the last


@needs_blender
@pytest.mark.parametrize("ext", ["pc2", "mdd"])
def test_mesh_cache_defaults(tmp_path, ext):
    """With every default (interpolation 'LINEAR'): whole scene frames read one frame exactly, scene frame 1
    reads the file's second frame, and a subframe blends its two neighbours."""
    frames = arm_frames(3, seed=1)
    path = tmp_path / f"arm.{ext}"
    (bc.write_pc2 if ext == "pc2" else bc.write_mdd)(path, frames)
    got = bc.cache_positions(MESH, path, [0, 1, 2, 1.5], settings={})
    np.testing.assert_array_equal(got[:3], frames)
    np.testing.assert_allclose(got[3], (frames[1] + frames[2]) / 2, atol=1e-4)


@needs_blender
@pytest.mark.parametrize("ext", ["pc2", "mdd"])
def test_blender_reads_its_own_fixture(ext):
    """The fixture Blender exported (first pose at scene frame 1) read back by the Mesh Cache modifier onto
    the cage: with frame_start=1, scene frame f shows the pose exported at scene frame f."""
    poses = np.load(FIXTURES / "arm_cage_anim_poses.npy")
    got = bc.cache_positions(CAGE, FIXTURES / f"arm_cage_anim.{ext}", [1, 2, 3],
                             settings={**bc.EXACT, "frame_start": 1.0})
    np.testing.assert_array_equal(got, poses)


@needs_blender
@pytest.mark.parametrize("ext", ["pc2", "mdd"])
def test_export_reproduces_fixture(tmp_path, ext):
    """Blender's exporters, run again as tests/make_blender_fixtures.py ran them, write the fixture's bytes."""
    poses = np.load(FIXTURES / "arm_cage_anim_poses.npy")
    out = tmp_path / f"anim.{ext}"
    bc.export_cage_animation(CAGE, poses, out, frame_start=1, fps=24)
    assert out.read_bytes() == (FIXTURES / f"arm_cage_anim.{ext}").read_bytes()
