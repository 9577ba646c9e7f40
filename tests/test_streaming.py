"""Streaming: chunked bind, apply, deform and report agree with the whole computation, whatever the chunks,
the store (.npz, .zarr, memory://) or where the chunks run (here, a Dask cluster); memory stays in the budget."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import gcdeform
from gcdeform import bindfile, budget, pipeline
from gcdeform.analysis import report as rp
from gcdeform.coordinates import bind_points
from gcdeform.errors import BindFileError, OptionError, PointsOutsideCageError
from gcdeform.io import read_mesh, write_mesh

from cages import inside_ball_points, star_cage
from facilities import require_module

N = 257  # a prime: no chunk size divides it


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A star cage, points inside it, on it (cage vertices and face centres) and outside it, and 5 poses."""
    d = tmp_path_factory.mktemp("stream")
    rng = np.random.default_rng(3)
    v, f = star_cage(1, subdivisions=1)
    inside = inside_ball_points(rng, N - 12, 0.3)
    on = np.vstack([v[:4], v[f[:4]].mean(axis=1)])          # on the cage: vertices, face centres
    out = 1.4 * v[f[4:8]].mean(axis=1)                      # outside, beyond four faces
    pts = np.vstack([inside[:100], on[:4], inside[100:], out, on[4:]])
    np.save(d / "points.npy", pts)
    write_mesh(str(d / "cage.obj"), v, faces=f)
    poses = []
    for k in range(5):
        p = v + 0.05 * rng.standard_normal(v.shape) + [0.1 * k, 0, 0]
        write_mesh(str(d / f"pose{k}.obj"), p, faces=f)
        poses.append(str(d / f"pose{k}.obj"))
    return dict(dir=d, pts=pts, v=v, f=f, mesh=str(d / "points.npy"), cage=str(d / "cage.obj"), poses=poses,
                stack=np.stack([read_mesh(p).vertices for p in poses]))


@pytest.fixture
def rows(monkeypatch):
    """Force the chunk size (points per chunk) and the pose group size of every job."""
    def set_rows(r, group=None):
        monkeypatch.setattr(budget, "chunk_rows", lambda *a, **k: r)
        if group is not None:
            monkeypatch.setattr(budget, "pose_group", lambda *a, **k: group)
    return set_rows




def reference(scene):
    """The whole computation, no chunks: coordinates and positions for every pose, by the path a bind of
    the scene takes (gcdeform.plain for a small job), so that chunks are all that differs."""
    from gcdeform.pipeline._inputs import use_plain

    phi, psi, where = bind_points(scene["pts"], scene["v"], scene["f"], exit_faces="auto",
                                  plain=use_plain(len(scene["pts"]), scene["f"]))
    return phi, psi, where, gcdeform.deform(phi, psi, scene["v"], scene["f"], scene["stack"])


def rel(a, b, scene):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.ptp(scene["v"], axis=0).max())


# ----------------------------------------------------------------------------- the budget


def test_memory_sizes_parse_and_bad_ones_are_refused(monkeypatch):
    assert budget.parse_memory("1GB") == 10**9 and budget.parse_memory("2GiB") == 2 * 2**30
    assert budget.parse_memory(" 64 mb ") == 64 * 10**6
    monkeypatch.setenv("GCDEFORM_MEMORY", "300MB")
    assert budget.memory_budget() == 3 * 10**8
    assert budget.memory_budget("2GB") == 2 * 10**9  # the option wins over the environment
    monkeypatch.delenv("GCDEFORM_MEMORY")
    assert budget.memory_budget() == budget.DEFAULT_MEMORY
    for bad in ("lots", "1 parsec", "-1GB", "1kB"):
        with pytest.raises(OptionError):
            budget.parse_memory(bad)


def test_chunks_and_groups_follow_the_budget():
    row = 8 * 2000
    assert budget.chunk_rows(10**12, row) * row <= budget.STREAM_CHUNK_BYTES  # capped
    small = budget.chunk_rows(32 * 2**20, row)
    assert small * row <= 16 * 2**20 < (small + 1) * row
    assert budget.chunk_rows(10**9, 10**12) == 1  # a row bigger than the budget still makes progress
    assert budget.pose_group(10**9, 10**10) == 1 and budget.pose_group(10**12, 1) == budget.POSE_GROUP


# ----------------------------------------------------------------------------- chunk boundaries


@pytest.mark.parametrize("r", [1, 7, N, N + 5])
def test_chunked_bind_equals_the_whole_one(scene, rows, tmp_path, r, path):
    rows(r)
    phi, psi, where, _ = reference(scene)
    res = gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    assert (res.exterior, res.on_surface) == (int(where["exterior"].sum()), int(where["on_surface"].sum()))
    assert res.exterior == 4 and res.on_surface == 8
    b = bindfile.load(tmp_path / "b.npz")  # np.load reads it too
    z = np.load(tmp_path / "b.npz")
    assert np.array_equal(z["phi"], b.phi) and np.array_equal(b.phi, phi) and np.array_equal(b.psi, psi)
    for key in ("exterior", "on_surface", "exit_face"):
        assert np.array_equal(b.extra[key], where[key])


def test_two_buffer_sets_alternate_and_equal_one(scene):
    """With two buffer sets, chunk i and chunk i+1 never share memory (one is written while the next is
    computed); chunk i+2 reuses chunk i's; the coordinates are those of one set."""
    from gcdeform.binders import Binder
    from gcdeform.streaming import bind_chunks

    one = Binder("green", scene["v"], scene["f"], exit_faces="auto")
    two = Binder("green", scene["v"], scene["f"], exit_faces="auto")
    one.reserve(40)
    assert two.reserve(40, sets=2) == 40 and (one.sets, two.sets) == (1, 2)
    seen = []
    for (_s, _e, phi, psi), (_, _, phi1, psi1) in zip(bind_chunks(two, scene["pts"], 40),
                                                    bind_chunks(one, scene["pts"], 40), strict=True):
        assert np.array_equal(phi, phi1) and np.array_equal(psi, psi1)
        seen.append((phi, psi))
    assert len(seen) == 7
    for i in range(len(seen) - 1):
        assert not np.shares_memory(seen[i][0], seen[i + 1][0]) and not np.shares_memory(seen[i][1], seen[i + 1][1])
    for i in range(len(seen) - 2):
        assert np.shares_memory(seen[i][0], seen[i + 2][0])


def test_write_behind_overlaps_one_write_in_order_and_keeps_errors():
    """One write at a time, in order, in another thread, while the caller goes on; a write's error comes
    back at the next call or at the end; the body's own error is not replaced by a write's."""
    import threading

    from gcdeform.streaming import WriteBehind

    release, started, log = threading.Event(), threading.Event(), []

    def slow(i):
        started.set()
        assert release.wait(10)
        log.append((i, threading.current_thread() is threading.main_thread()))

    with WriteBehind() as behind:
        behind(slow, 0)
        assert started.wait(10) and log == []  # the caller runs on while the write waits
        second = threading.Thread(target=behind, args=(log.append, (1, None)))
        second.start()
        second.join(0.3)
        assert second.is_alive() and log == []  # the next write waits for write 0: never two at once
        release.set()
        second.join(10)
        assert not second.is_alive() and log[0] == (0, False)
    assert log == [(0, False), (1, None)]

    def fail(i):
        raise OSError(f"disk full at {i}")

    with pytest.raises(OSError, match="disk full at 0"):
        with WriteBehind() as behind:
            behind(fail, 0)
            behind(log.append, 2)  # raises write 0's error, and 2 is never written
    assert log[-1] == (1, None)
    with pytest.raises(OSError, match="disk full at 0"):
        with WriteBehind() as behind:
            behind(fail, 0)
    with pytest.raises(KeyError):
        with WriteBehind() as behind:
            behind(fail, 0)
            raise KeyError("the body's")


def test_one_point(scene, tmp_path):
    np.save(tmp_path / "one.npy", scene["pts"][:1])
    gcdeform.bind_file(tmp_path / "one.npy", scene["cage"], tmp_path / "one.npz")
    gcdeform.apply_files(tmp_path / "one.npz", scene["poses"][:1], tmp_path / "one_out.npy")
    phi, psi, _ = bind_points(scene["pts"][:1], scene["v"], scene["f"])
    want = gcdeform.deform(phi, psi, scene["v"], scene["f"], scene["stack"][0])
    assert rel(np.load(tmp_path / "one_out.npy"), want, scene) < 1e-12


@pytest.mark.parametrize("r, group", [(1, 5), (7, 2), (N, 1)])
def test_chunked_apply_and_deform_equal_the_whole_product(scene, rows, tmp_path, r, group, path):
    rows(r, group)
    *_, want = reference(scene)
    pattern = str(tmp_path / "{stem}_{kind}.npy")
    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    gcdeform.apply_files(tmp_path / "b.npz", scene["poses"], pattern.replace("{kind}", "apply"))
    res = gcdeform.deform_files(scene["mesh"], scene["cage"], scene["poses"], pattern.replace("{kind}", "fused"),
                                exit_faces="auto")
    assert (res.exterior, res.on_surface, res.points) == (4, 8, N)
    for k in range(5):
        a = np.load(tmp_path / f"pose{k}_apply.npy")
        fused = np.load(tmp_path / f"pose{k}_fused.npy")
        assert rel(a, want[k], scene) < 1e-12 and rel(fused, want[k], scene) < 1e-12


def test_points_outside_in_several_chunks_are_all_named(scene, rows, tmp_path):
    rows(3)
    with pytest.raises(PointsOutsideCageError) as e:
        gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz")
    assert e.value.count == 4 and sorted(e.value.indices.tolist()) == [249, 250, 251, 252]  # pts' "out" rows
    assert not os.listdir(tmp_path)  # nothing written, no temporary left
    with pytest.raises(PointsOutsideCageError) as e:
        gcdeform.deform_files(scene["mesh"], scene["cage"], scene["poses"][:1], tmp_path / "o.npy")
    assert e.value.count == 4 and not os.listdir(tmp_path)


@pytest.mark.parametrize("r, group", [pytest.param(1, 5, marks=pytest.mark.slow), (7, 2), (N, 5)])  # 1 row: slow
def test_chunked_report_equals_the_whole_statistics(scene, rows, tmp_path, r, group):
    rows(r, group)
    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    rep = gcdeform.report_files(tmp_path / "b.npz", scene["poses"], per_vertex=tmp_path / "pv.npz")
    phi, psi, where, _ = reference(scene)
    jac = gcdeform.jacobians(scene["pts"], scene["v"], scene["f"], scene["stack"], exit_face=where["exit_face"],
                             on_surface=where["on_surface"])
    m = gcdeform.distortion(jac)
    for k, c in enumerate(rep.doc["cages"]):
        want = rp.cage_summary(c["cage"], k, {x: m[x][k] for x in rp.METRICS}, None)
        assert c["inverted"] == want["inverted"]
        for x in rp.METRICS:
            for stat in rp.STATS:
                assert c["metrics"][x][stat] == pytest.approx(want["metrics"][x][stat], rel=1e-12)
    pv = np.load(tmp_path / "pv.npz")
    assert pv["jacobian"].shape == (5, N, 3, 3)
    ok = np.isfinite(jac)
    assert np.array_equal(ok, np.isfinite(pv["jacobian"]))
    assert np.abs(pv["jacobian"][ok] - jac[ok]).max() < 1e-12 * np.abs(jac[ok]).max()
    assert list(pv["cages"]) == scene["poses"]


# ----------------------------------------------------------------------------- zarr stores


@pytest.mark.parametrize("where", ["local", "memory"])
def test_zarr_store_equals_the_npz(scene, rows, tmp_path, where):
    rows(50)
    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto", float32=True)
    store = str(tmp_path / "b.zarr") if where == "local" else f"memory://gcdeform-test-{os.getpid()}/b.zarr"
    res = gcdeform.bind_file(scene["mesh"], scene["cage"], store, exit_faces="auto", float32=True)
    assert res.dtype == "float32"
    a, z = bindfile.load(tmp_path / "b.npz"), bindfile.load(store)
    assert np.array_equal(a.phi, z.phi) and np.array_equal(a.psi, z.psi) and a.phi.dtype == np.float32
    assert a.mesh_sha256 == z.mesh_sha256 and a.kind == z.kind and a.extra.keys() == z.extra.keys()
    info = gcdeform.info_file(store).doc
    assert info["points"] == N and info["dtype"] == "float32" and info["format_version"] == 1
    gcdeform.apply_files(store, scene["poses"][:2], str(tmp_path / "z_{stem}.npy"))
    gcdeform.apply_files(tmp_path / "b.npz", scene["poses"][:2], str(tmp_path / "n_{stem}.npy"))
    for k in range(2):
        assert np.array_equal(np.load(tmp_path / f"z_pose{k}.npy"), np.load(tmp_path / f"n_pose{k}.npy"))


def test_a_failed_zarr_bind_leaves_nothing(scene, tmp_path):
    with pytest.raises(PointsOutsideCageError):
        gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.zarr")
    assert not os.listdir(tmp_path)

    class Interrupt(pipeline.Events):
        def progress(self, total, desc, unit):
            def update(done):
                if done > total // 2:
                    raise KeyboardInterrupt
            return update

    big = np.repeat(scene["pts"][:100], 300, axis=0)  # enough points for a progress bar
    np.save(tmp_path / "big.npy", big)
    with pytest.raises(KeyboardInterrupt):
        gcdeform.bind_file(tmp_path / "big.npy", scene["cage"], tmp_path / "b.zarr", events=Interrupt())
    assert os.listdir(tmp_path) == ["big.npy"]


def test_a_corrupt_store_is_a_clear_error(scene, rows, tmp_path):
    rows(64)
    store = tmp_path / "b.zarr"
    gcdeform.bind_file(scene["mesh"], scene["cage"], store, exit_faces="auto")
    chunks = sorted(p for p in (store / "psi").rglob("*") if p.is_file() and p.name != "zarr.json")
    chunks[1].unlink()
    with pytest.raises(BindFileError, match="psi") as e:
        gcdeform.apply_files(store, scene["poses"][:1], tmp_path / "o.npy")
    assert "chunk" in str(e.value) and not (tmp_path / "o.npy").exists()


def test_bind_outputs_are_npz_or_zarr(scene, tmp_path):
    with pytest.raises(OptionError, match=r"\.zarr"):
        gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.bin")
    with pytest.raises(OptionError, match="Zarr"):
        gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", scheduler="local:1")
    (tmp_path / "x.zarr").mkdir()
    with pytest.raises(gcdeform.MeshIOError, match="not a Zarr store"):
        gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "x.zarr", exit_faces="auto")


# ----------------------------------------------------------------------------- a Dask cluster


@pytest.fixture(scope="module")
def client():
    distributed = require_module("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env={"NUMBA_NUM_THREADS": "1"}, scheduler_kwargs={"dashboard": False}) as cluster, \
            distributed.Client(cluster) as c:
        yield c


def test_tasks_span_several_chunks(client):
    from gcdeform.distributed import TASK_CHUNKS, spans

    tasks = spans(client, N, 7)  # 37 chunks of 7 rows, 2 worker threads: 4 chunks a task, about 4 tasks a thread
    assert tasks[0] == (0, 28) and tasks[-1] == (252, N) and len(tasks) == 10
    assert all(e == s2 for (_, e), (s2, _) in zip(tasks, tasks[1:], strict=False))
    assert spans(client, 10**6, 7)[0] == (0, 7 * TASK_CHUNKS)  # capped: a task's output stays small
    assert spans(client, 3, 7) == [(0, 3)] and spans(client, 0, 7) == []


@pytest.mark.slow
def test_a_dask_cluster_gives_the_local_results(scene, rows, tmp_path, client):
    rows(7, 2)  # tasks of 4 chunks (the last one short): exterior and on-cage points inside a task
    *_, want = reference(scene)
    store = tmp_path / "b.zarr"
    gcdeform.bind_file(scene["mesh"], scene["cage"], store, exit_faces="auto", scheduler=client)
    local = gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    a, z = bindfile.load(local.output), bindfile.load(store)
    assert rel(a.phi, z.phi, scene) < 1e-15 and rel(a.psi, z.psi, scene) < 1e-15
    assert np.array_equal(a.extra["exit_face"], z.extra["exit_face"])
    gcdeform.apply_files(store, scene["poses"], str(tmp_path / "a_{stem}.npy"), scheduler=client)
    gcdeform.deform_files(scene["mesh"], scene["cage"], scene["poses"], str(tmp_path / "d_{stem}.npy"),
                          exit_faces="auto", scheduler=client)
    for k in range(5):
        assert rel(np.load(tmp_path / f"a_pose{k}.npy"), want[k], scene) < 1e-12
        assert rel(np.load(tmp_path / f"d_pose{k}.npy"), want[k], scene) < 1e-12
    here = gcdeform.report_files(local.output, scene["poses"]).doc
    there = gcdeform.report_files(store, scene["poses"], scheduler=client).doc
    for c1, c2 in zip(here["cages"], there["cages"], strict=True):
        for x in rp.METRICS:
            for stat in rp.STATS:
                assert c1["metrics"][x][stat] == pytest.approx(c2["metrics"][x][stat], rel=1e-12)
    with pytest.raises(PointsOutsideCageError) as e:
        gcdeform.deform_files(scene["mesh"], scene["cage"], scene["poses"][:1], tmp_path / "x.npy",
                              scheduler=client)
    assert e.value.count == 4 and not (tmp_path / "x.npy").exists()
    assert sorted(e.value.indices) == list(range(N - 8, N - 4))  # the four outside points, by index


# ----------------------------------------------------------------------------- peak memory

_RSS_JOB = textwrap.dedent("""
    import json, resource, sys
    import numpy as np
    import gcdeform
    from gcdeform.io import write_mesh
    n, job, d = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    v, f = gcdeform.unit_cube()
    for _ in range(3):  # a 768-face cage: 394 vertices, 1,162 columns of coordinates
        import trimesh
        m = trimesh.Trimesh(v, f, process=False).subdivide()
        v, f = m.vertices, m.faces
    rng = np.random.default_rng(0)
    np.save(f"{d}/pts.npy", 0.05 + 0.9 * rng.random((n, 3)))
    write_mesh(f"{d}/cage.obj", v, faces=f)
    write_mesh(f"{d}/pose.obj", 1.1 * v + 0.01 * np.sin(7 * v), faces=f)
    budget = "32MB"
    if job == "bind":
        gcdeform.bind_file(f"{d}/pts.npy", f"{d}/cage.obj", f"{d}/b.npz", memory=budget)
    elif job == "zarr":
        gcdeform.bind_file(f"{d}/pts.npy", f"{d}/cage.obj", f"{d}/b.zarr", memory=budget)
        gcdeform.apply_files(f"{d}/b.zarr", [f"{d}/pose.obj"], f"{d}/o.npy", memory=budget)
    elif job == "apply":
        gcdeform.bind_file(f"{d}/pts.npy", f"{d}/cage.obj", f"{d}/b.npz", memory=budget)
        gcdeform.apply_files(f"{d}/b.npz", [f"{d}/pose.obj"] * 3, f"{d}/o{{index}}.npy", memory=budget)
    elif job == "deform":
        gcdeform.deform_files(f"{d}/pts.npy", f"{d}/cage.obj", [f"{d}/pose.obj"] * 3, f"{d}/o{{index}}.npy",
                              memory=budget)
    elif job == "report":
        gcdeform.bind_file(f"{d}/pts.npy", f"{d}/cage.obj", f"{d}/b.npz", memory=budget)
        gcdeform.report_files(f"{d}/b.npz", [f"{d}/pose.obj"] * 4, memory=budget)
    print(json.dumps(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024))
""")


def _peak(tmp_path, n, job):
    d = tmp_path / f"{job}{n}"
    d.mkdir()
    r = subprocess.run([sys.executable, "-c", _RSS_JOB, str(n), job, str(d)], capture_output=True, text=True,
                       env={**os.environ, "NUMBA_NUM_THREADS": "2"}, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("job", ["bind", "zarr", "apply", "deform", "report"])
def test_peak_memory_stays_in_the_budget(tmp_path, job):
    """Coordinates of 320 MB (ten times the 32 MB budget) cost no more memory than those of 1,000 points."""
    big = 320 * 10**6 // (1162 * 8)
    small, large = _peak(tmp_path, 1000, job), _peak(tmp_path, big, job)
    mesh = big * 3 * 8 * 6  # the points, their copies in the unit frame, and the outputs: not in the budget
    assert large - small < 32 * 10**6 + mesh, (small / 1e6, large / 1e6)


# ----------------------------------------------------------------------------- the command line


@pytest.mark.slow
def test_deform_on_the_command_line(tmp_path):
    from test_cli import ARM, ARM_CAGE, ARM_POSE, gcdeform_cmd

    r = gcdeform_cmd("deform", ARM, ARM_CAGE, ARM_POSE, ARM_CAGE, "-o", tmp_path / "{stem}.ply", "--memory", "64MB")
    assert r.returncode == 0, r.stderr
    rest = read_mesh(tmp_path / "arm_cage.ply")
    assert np.abs(rest.vertices - read_mesh(ARM).vertices).max() < 1e-9 * np.ptp(rest.vertices, axis=0).max()
    gcdeform_cmd("bind", ARM, ARM_CAGE, "-o", tmp_path / "arm.zarr", "-q")
    gcdeform_cmd("apply", tmp_path / "arm.zarr", ARM_POSE, "-o", tmp_path / "applied.ply", "-q")
    posed, applied = read_mesh(tmp_path / "arm_cage_pose1.ply"), read_mesh(tmp_path / "applied.ply")
    assert np.abs(posed.vertices - applied.vertices).max() < 1e-12 * np.ptp(posed.vertices, axis=0).max()
    assert np.array_equal(posed.faces, applied.faces)


@pytest.mark.parametrize("args, says", [
    (["--memory", "plenty"], "memory budget"),
    (["--memory", "1kB"], "below"),
    (["--scheduler", "local:0"], "local:N"),
])
def test_bad_scale_options_are_one_line(tmp_path, args, says):
    """A bad size or worker count is a bad option value: a usage error, exit 2, like click's own."""
    from test_cli import ARM, ARM_CAGE, ARM_POSE, gcdeform_cmd

    r = gcdeform_cmd("deform", ARM, ARM_CAGE, ARM_POSE, "-o", tmp_path / "o.ply", *args)
    assert r.returncode == 2 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr and not list(tmp_path.iterdir())


@pytest.mark.slow
def test_bad_stores_are_one_line(tmp_path):
    from test_cli import ARM, ARM_CAGE, gcdeform_cmd

    r = gcdeform_cmd("bind", ARM, ARM_CAGE, "-o", "nosuchproto://x/b.zarr")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    r = gcdeform_cmd("info", tmp_path / "missing.zarr")
    assert r.returncode == 1 and "missing.zarr" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = gcdeform_cmd("bind", ARM, ARM_CAGE, "-o", tmp_path / "b.txt")
    assert r.returncode == 2 and ".zarr" in r.stderr


# ----------------------------------------------------------------------------- non-finite coefficients


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no path warns: the positions' check finds the NaN
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("poses", [1, 4, 7])  # 3 and 12 columns: the row kernel; 21: BLAS
def test_a_nan_or_inf_coefficient_makes_its_positions_non_finite(dtype, poses):
    """What lets apply check K*d positions instead of V+T coefficients per row: in every apply path
    (row kernel, BLAS; float64, float32) one NaN or inf coefficient anywhere makes its row's positions
    non-finite, and only its row's, whatever the (finite) pose, including one whose matrix entry is 0."""
    from gcdeform.deformation import apply_rows, pose_matrix
    from gcdeform.streaming import check_positions

    rng = np.random.default_rng(poses)
    v, f = gcdeform.unit_cube()
    stack = v + 0.1 * rng.standard_normal((poses,) + v.shape)
    stack[0] = v  # the rest pose: many entries of its matrix are 0
    matrix, shift = pose_matrix(v, stack, f, dtype=dtype)
    phi, psi, _ = bind_points(0.8 * rng.random((40, 3)) + 0.1, v, f)
    phi, psi = phi.astype(dtype), psi.astype(dtype)
    for value in (np.nan, np.inf, -np.inf):
        for which in ("phi", "psi"):
            for r, c in ((0, 0), (17, -1), (39, 3)):
                p, s = phi.copy(), psi.copy()
                (p if which == "phi" else s)[r, c] = value
                out = apply_rows(p, s, matrix, shift, np.empty((40, 3 * poses)))
                assert np.flatnonzero(~np.isfinite(out).all(axis=1)).tolist() == [r], (value, which, r, c)
                seen = []

                def explain(start, a, b):
                    seen.append(start)  # noqa: B023 (called within this pass)
                    raise BindFileError("named")

                with pytest.raises(BindFileError, match="named"):
                    check_positions(out, 100, p, s, explain)
                assert seen == [100]
    check_positions(apply_rows(phi, psi, matrix, shift, np.empty((40, 3 * poses))), 0, phi, psi,
                    lambda *a: pytest.fail("finite positions were explained"))


def test_apply_names_nan_rows_of_a_checksummed_file(scene, tmp_path):
    """A bind file with an inf in phi row 200 and checksums that match it: apply refuses it naming the
    rows, and writes nothing. (Apply no longer scans every coefficient: the positions' check finds it.)"""
    from gcdeform.bindfile.checksums import chunk_crc32c, chunk_rot64

    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    with np.load(tmp_path / "b.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["phi"][200, 5] = np.inf
    rows = int(arrays["crc32c_rows"])
    arrays.update(phi_crc32c=chunk_crc32c(arrays["phi"], rows), phi_rot64=chunk_rot64(arrays["phi"], rows))
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(BindFileError, match=r"old\.npz: phi rows \d+\.\.\d+ hold NaN or inf \(first: row 200;"):
        gcdeform.apply_files(tmp_path / "old.npz", scene["poses"][:1], tmp_path / "out.npy")
    assert not (tmp_path / "out.npy").exists()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the pose matrix of such a cage overflows too
def test_positions_beyond_float64_are_a_pose_error(scene):
    """Finite coefficients and a finite pose whose positions overflow float64: one PoseError, not inf or NaN
    positions written."""
    from gcdeform.errors import PoseError
    from gcdeform.streaming import positions

    phi, psi, _ = bind_points(scene["pts"][:50], scene["v"], scene["f"], exit_faces="auto")
    huge = scene["v"] * 1.7e308  # finite, but a sum of phi_i v_i of such vertices is not
    with pytest.raises(PoseError, match="overflows float64"):
        positions([(0, 50, phi, psi)], 50, scene["v"], huge[None], scene["f"])


# ----------------------------------------------------------------------------- apply threads over checksummed chunks


@pytest.fixture
def small_chunks(monkeypatch):
    """Bind files written with 3 rows per checksummed chunk (N = 257: 86 chunks, the last of 2 rows)."""
    from gcdeform import constants
    from gcdeform.bindfile import checksums

    monkeypatch.setattr(checksums, "checksum_rows", lambda *row_bytes, target=0: 3)
    monkeypatch.setattr(constants, "APPLY_SPAN_BYTES", 0)  # spans of one chunk: many of them


@pytest.mark.parametrize("threads", [1, 2, 5])
def test_threads_over_checksummed_chunks_give_the_whole_product(scene, tmp_path, small_chunks, monkeypatch, threads,
                                                                path):
    """Apply's threaded path (each thread a span of whole chunks: read, checked, multiplied) equals the
    whole product, whatever the number of threads and however the spans fall (a short last chunk)."""
    from gcdeform import streaming

    calls = []
    real = streaming.positions_read
    monkeypatch.setattr(streaming, "positions_read",
                        lambda *a, **k: calls.append(a[3]) or real(*a, **{**k, "threads": threads}))
    *_, want = reference(scene)
    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    assert bindfile.load(tmp_path / "b.npz", lazy=True).span_rows == 3
    gcdeform.apply_files(tmp_path / "b.npz", scene["poses"][:4], str(tmp_path / "{stem}.npy"))  # 12 columns
    assert calls == [3]  # spans of whole chunks
    for k in range(4):
        assert rel(np.load(tmp_path / f"pose{k}.npy"), want[k], scene) < 1e-12


def _rewrite(path, to, **change):
    """The bind file at ``path`` with members changed and its chunk checksums recomputed (a file as a bind
    would write it, if its coordinates were those)."""
    from gcdeform.bindfile.checksums import chunk_crc32c, chunk_rot64

    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(change)
    rows = int(arrays["crc32c_rows"])
    for key in ("phi", "psi"):
        arrays[f"{key}_crc32c"] = chunk_crc32c(arrays[key], rows)
        arrays[f"{key}_rot64"] = chunk_rot64(arrays[key], rows)
    np.savez(to, **arrays)


def test_a_bad_chunk_or_nan_stops_the_threads_with_one_error(scene, tmp_path, small_chunks):
    """In the threaded path: a flipped byte in chunk 40 (rows 120..122) names those rows; an inf in psi
    row 200 (checksums valid) names its rows through the positions' check; nothing is written."""
    from gcdeform.bindfile import npz_reader

    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    data = bytearray((tmp_path / "b.npz").read_bytes())
    with npz_reader.open_npz(tmp_path / "b.npz")["phi"] as phi:
        data[phi.offset + 121 * phi.row_bytes + 3] ^= 0x10
    (tmp_path / "flip.npz").write_bytes(bytes(data))
    with pytest.raises(BindFileError, match=r"flip\.npz: member phi\.npy rows 120\.\.122 fail their checksum"):
        gcdeform.apply_files(tmp_path / "flip.npz", scene["poses"][:2], str(tmp_path / "{stem}.npy"))
    with np.load(tmp_path / "b.npz") as z:
        psi = z["psi"].copy()
    psi[200, 7] = np.inf
    _rewrite(tmp_path / "b.npz", tmp_path / "inf.npz", psi=psi)
    assert bindfile.load(tmp_path / "inf.npz", lazy=True).span_rows == 3
    with pytest.raises(BindFileError, match=r"inf\.npz: psi rows \d+\.\.\d+ hold NaN or inf \(first: row 200;"):
        gcdeform.apply_files(tmp_path / "inf.npz", scene["poses"][:1], str(tmp_path / "{stem}.npy"))
    assert not list(tmp_path.glob("*.npy")) and not list(tmp_path.glob(".*tmp*"))


def _crc_only(path, to, **change):
    """:func:`_rewrite` that recomputes the CRC-32Cs only: the file's ROT64s are those of the old rows."""
    from gcdeform.bindfile.checksums import chunk_crc32c

    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(change)
    rows = int(arrays["crc32c_rows"])
    arrays.update(phi_crc32c=chunk_crc32c(arrays["phi"], rows), psi_crc32c=chunk_crc32c(arrays["psi"], rows))
    np.savez(to, **arrays)


def test_apply_checks_rot64s_in_the_product_and_reads_no_crc(scene, tmp_path, small_chunks, monkeypatch, path):
    """A file with ROT64s: apply reads its rows unverified (no CRC-32C pass) and compares every chunk's
    ROT64, summed by the kernel, with the file's, all at once before the positions are used; they equal
    the CRC-checked path's (the same file read with its CRC-32Cs) to rounding."""
    from gcdeform.bindfile import npz_reader

    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    n = bindfile.load(tmp_path / "b.npz", lazy=True).points
    seen, crc = {"phi": [], "psi": []}, []
    real_check = npz_reader.NpzRows.check_rot64
    monkeypatch.setattr(npz_reader.NpzRows, "check_rot64",
                        lambda self, sums, s, e: seen[self.name].append((s, e)) or real_check(self, sums, s, e))
    real_read = npz_reader.NpzRows._read_checked
    monkeypatch.setattr(npz_reader.NpzRows, "_read_checked",
                        lambda self, *a: crc.append(a[:2]) or real_read(self, *a))
    gcdeform.apply_files(tmp_path / "b.npz", scene["poses"][:2], str(tmp_path / "{stem}.npy"))
    assert not crc and seen == {"phi": [(0, n)], "psi": [(0, n)]}  # every chunk, compared once at the end
    got = [np.load(tmp_path / f"pose{k}.npy") for k in range(2)]
    monkeypatch.setattr(npz_reader.NpzRows, "rot64_checked", property(lambda self: False))  # the CRC-checked path
    gcdeform.apply_files(tmp_path / "b.npz", scene["poses"][:2], str(tmp_path / "c{stem}.npy"))
    # the same products but for the order of their sums (the checked pass runs in 512-bit vectors)
    assert crc and all(rel(got[k], np.load(tmp_path / f"cpose{k}.npy"), scene) < 1e-14 for k in range(2))


@pytest.mark.parametrize("change", ["scaled", "rows swapped", "words swapped", "rot64"])
def test_what_only_rot64_sees_fails_every_path(scene, tmp_path, small_chunks, change, path):
    """Rows changed with their CRC-32Cs recomputed (or a changed ROT64 member): only the ROT64s can tell,
    and apply, a lazy read of the rows and a whole load all refuse the file, naming the chunk."""
    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    with np.load(tmp_path / "b.npz") as z:
        phi, rot = z["phi"].copy(), z["phi_rot64"].copy()
    if change == "scaled":
        phi[100] *= 1.0001
    elif change == "rows swapped":
        phi[[99, 100]] = phi[[100, 99]]
    elif change == "words swapped":
        phi[100, [2, 5]] = phi[100, [5, 2]]
    else:
        rot[33] ^= np.uint64(1 << 40)
    assert not np.array_equal(phi, np.load(tmp_path / "b.npz")["phi"]) or change == "rot64"
    _crc_only(tmp_path / "b.npz", tmp_path / "x.npz", phi=phi, phi_rot64=rot)
    bad = r"x\.npz: member phi\.npy rows 99\.\.101 fail their checksum \(file corrupted\?\)"
    with pytest.raises(BindFileError, match=bad):
        gcdeform.apply_files(tmp_path / "x.npz", scene["poses"][:1], str(tmp_path / "{stem}.npy"))
    with pytest.raises(BindFileError, match=bad):
        bindfile.load(tmp_path / "x.npz", lazy=True).rows(90, 110)
    with pytest.raises(BindFileError, match=r"x\.npz: phi rows 99\.\.101 fail their checksum"):
        bindfile.load(tmp_path / "x.npz", lazy=False)
    assert not list(tmp_path.glob("*.npy"))


def test_narrow_rows_take_the_crc_pass(tmp_path, small_chunks, monkeypatch):
    """A cube cage's rows (8 + 12 numbers, 160 bytes) are narrower than ROT64_MIN_ROW_BYTES: apply checks
    them by the CRC-32C pass (cheaper there), still every chunk, and a changed row is still refused."""
    from gcdeform import constants
    from gcdeform.bindfile import npz_reader

    v, f = gcdeform.unit_cube()
    assert (len(v) + len(f)) * 8 < constants.ROT64_MIN_ROW_BYTES
    np.save(tmp_path / "points.npy", 0.2 + 0.6 * np.random.default_rng(5).random((40, 3)))
    write_mesh(str(tmp_path / "cage.obj"), v, faces=f)
    write_mesh(str(tmp_path / "pose.obj"), 2 * v, faces=f)
    gcdeform.bind_file(tmp_path / "points.npy", tmp_path / "cage.obj", tmp_path / "b.npz")
    crc, rot = [], []
    real_read, real_check = npz_reader.NpzRows._read_checked, npz_reader.NpzRows.check_rot64
    monkeypatch.setattr(npz_reader.NpzRows, "_read_checked", lambda self, *a: crc.append(a[:2]) or real_read(self, *a))
    monkeypatch.setattr(npz_reader.NpzRows, "check_rot64", lambda self, *a: rot.append(a[0]) or real_check(self, *a))
    gcdeform.apply_files(tmp_path / "b.npz", [tmp_path / "pose.obj"], tmp_path / "o.npy")
    assert not rot and sorted(crc)[0][0] == 0 and max(e for _, e in crc) == 40
    assert np.allclose(np.load(tmp_path / "o.npy"), 2 * np.load(tmp_path / "points.npy"), rtol=0, atol=1e-14)
    with np.load(tmp_path / "b.npz") as z:
        phi = z["phi"].copy()
    phi[7, 1] *= 1.0001
    _crc_only(tmp_path / "b.npz", tmp_path / "x.npz", phi=phi)  # only the ROT64s tell: the CRC pass checks them
    with pytest.raises(BindFileError, match=r"x\.npz: member phi\.npy rows 6\.\.8 fail their checksum"):
        gcdeform.apply_files(tmp_path / "x.npz", [tmp_path / "pose.obj"], tmp_path / "o2.npy")


def test_a_damaged_chunk_that_makes_nan_is_named_a_damaged_chunk(scene, tmp_path, small_chunks):
    """A NaN written into phi with its CRC-32C recomputed: the span's positions are not finite, and apply
    says the chunk fails its checksum (the ROT64s are compared before the NaN is blamed on the rows)."""
    gcdeform.bind_file(scene["mesh"], scene["cage"], tmp_path / "b.npz", exit_faces="auto")
    with np.load(tmp_path / "b.npz") as z:
        phi = z["phi"].copy()
    phi[100, 3] = np.nan
    _crc_only(tmp_path / "b.npz", tmp_path / "x.npz", phi=phi)
    with pytest.raises(BindFileError, match=r"x\.npz: member phi\.npy rows 99\.\.101 fail their checksum"):
        gcdeform.apply_files(tmp_path / "x.npz", scene["poses"][:1], str(tmp_path / "{stem}.npy"))
