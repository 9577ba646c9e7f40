"""2D cage files: polygon text/CSV, (V,2) .npy and OBJ polylines."""

import os

import numpy as np

from ..errors import MeshIOError
from ._common import check_finite, ext_of, read_bytes, require_regular_file
from .points import npy_header, read_npy_array

POLYGON_FORMATS = (".txt", ".xy", ".csv")


def is_polygon_cage_file(path):
    """Whether ``path`` holds a 2D cage: a polygon text/CSV file, a (V,2) or (K,V,2)
    ``.npy``, or an OBJ with ``l`` polylines and no faces."""
    p = os.fspath(path)
    ext = ext_of(p)
    if ext in POLYGON_FORMATS:
        return True
    if ext == ".npy" and _is_regular(p):
        try:
            return npy_header(p)[0][-1] == 2
        except Exception:
            return False
    if ext == ".obj" and _is_regular(p):
        kinds = set()
        with open(p, "rb") as fh:
            for line in fh:
                kinds.add(line[:2])
        return b"l " in kinds and b"f " not in kinds
    return False


def _is_regular(path):
    """Whether a regular file is there (a FIFO, device or folder is not: the reader then names what it is)."""
    try:
        require_regular_file(path)
        return True
    except MeshIOError:
        return False


def read_polygon_cage(path):
    """Read a 2D cage: ``(vertices (V,2) float64, edges (E,2) int64)``.

    Formats:

    - ``.txt`` / ``.xy``: ``x y`` per line (further columns ignored, ``#``
      comments), a blank line between loops;
    - ``.csv``: ``x,y`` per line, a header line allowed, a blank line between loops;
    - ``.npy`` (V,2): one polygon;
    - ``.obj`` with ``v`` lines (a z column must be constant) and ``l`` polylines;
      a polyline that ends where it starts, or has 3+ vertices, is a closed loop;
      two-vertex ``l`` lines are single edges.

    Loops are given without repeating the first vertex (a repeated closing vertex
    is dropped). Edge j of a loop runs from its vertex j to j+1. Orientation is
    not changed: the outer boundary must be counter-clockwise, holes clockwise.
    """
    p = os.fspath(path)
    ext = ext_of(p)
    if ext == ".npy":
        arr = read_npy_array(p)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise MeshIOError(f"{p}: a 2D cage .npy must have shape (V,2), got {arr.shape}")
        check_finite(p, arr)
        return _loops_to_edges(p, [arr])
    if ext == ".obj":
        return _read_obj_polylines(p)
    if ext not in POLYGON_FORMATS:
        raise MeshIOError(f"{p}: unknown 2D cage format (use .txt, .xy, .csv, .npy or .obj with 'l' lines)")
    sep = "," if ext == ".csv" else None
    loops, current = [], []
    for n, raw in enumerate(read_bytes(p).decode("utf-8", "replace").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            if current:
                loops.append(current)
                current = []
            continue
        parts = [t for t in line.split(sep) if t.strip()] if sep else line.split()
        try:
            current.append([float(parts[0]), float(parts[1])])
        except (ValueError, IndexError):
            if ext == ".csv" and n == 1:
                continue  # a header
            raise MeshIOError(f"{p}: line {n}: expected two numbers 'x y', got {raw.strip()[:40]!r}") from None
    if current:
        loops.append(current)
    return _loops_to_edges(p, [np.array(lp) for lp in loops])


def _loops_to_edges(path, loops):
    verts, edges, start = [], [], 0
    for lp in loops:
        if len(lp) > 1 and np.array_equal(lp[0], lp[-1]):
            lp = lp[:-1]
        if len(lp) < 3:
            raise MeshIOError(f"{path}: a cage loop needs at least 3 vertices, got {len(lp)}")
        k = np.arange(len(lp))
        verts.append(lp)
        edges.append(np.stack([start + k, start + (k + 1) % len(lp)], axis=1))
        start += len(lp)
    if not verts:
        raise MeshIOError(f"{path}: no cage vertices")
    v = np.concatenate(verts).astype(np.float64)
    check_finite(path, v)
    return v, np.concatenate(edges).astype(np.int64)


def _read_obj_polylines(path):
    verts, edges, lines = [], [], []  # lines: (line number, its indices), to name one out of range
    for n, raw in enumerate(read_bytes(path).decode("utf-8", "replace").splitlines(), 1):
        parts = raw.split("#", 1)[0].split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                verts.append([float(t) for t in parts[1:4]])
            elif parts[0] == "l":
                ids = [int(t.split("/")[0]) for t in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in ids]
                if len(idx) == 2:
                    edges.append(idx)
                else:
                    if idx[0] == idx[-1]:
                        idx = idx[:-1]
                    edges += [[idx[k], idx[(k + 1) % len(idx)]] for k in range(len(idx))]
                lines.append((n, ids, idx))
        except (ValueError, IndexError):
            raise MeshIOError(f"{path}: line {n}: cannot read {raw.strip()[:40]!r}") from None
    if not verts or not edges:
        raise MeshIOError(f"{path}: an OBJ 2D cage needs 'v' lines and 'l' polylines")
    v = np.array([(x + [0.0] * 3)[:3] for x in verts], dtype=np.float64)
    check_finite(path, v)
    if v[:, 2].min() != v[:, 2].max():  # (np.ptp would overflow for z = +-1e308)
        raise MeshIOError(f"{path}: a 2D cage must lie in a plane z = constant")
    for n, raw, idx in lines:  # before the int64 cast, which a 10**30 would overflow
        bad = next((r for r, i in zip(raw, idx, strict=False) if not 0 <= i < len(v)), None)
        if bad is not None:
            raise MeshIOError(f"{path}: line {n}: 'l' index {bad} is outside the {len(v)} vertices")
    return v[:, :2].copy(), np.array(edges, dtype=np.int64)
