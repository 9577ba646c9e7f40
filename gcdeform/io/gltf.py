"""glTF 2.0 scenes (.glb, .gltf) through pygltflib: every mesh primitive bound in world space, and
written back into a copy of the file with only the POSITION, NORMAL and TANGENT data changed.

Reading walks the default scene depth first (children in order, primitives in
order) and takes each triangle or point primitive's POSITION (and NORMAL,
TANGENT, TEXCOORD_0) with the node's world transform applied: the bound points
are those world positions, concatenated. Writing reverses it: the deformed
world positions go back into each node's local space (``M^-1 y``), normals by
``M^T n`` and tangents by ``M^-1 t`` (normalised, w kept), and are written over
the accessors' own bytes (their strides kept), with POSITION's min/max
updated. Everything else (materials, textures, UVs, node hierarchy,
animations, extras, extensions) is the input's, byte for byte in the binary
chunk.

Refused, each with its reason: skins and morph targets (their pose does not
come from the positions alone), a mesh drawn by several nodes or an accessor
shared by several primitives (one accessor cannot take two deformations),
quantized or sparse positions, compressed meshes (Draco, meshopt), strips and
fans, and, in a .gltf, buffers or images outside the file's folder or remote.
Node animations are kept: they move the deformed meshes as they moved the rest.

Animations: :func:`write_animation` (all frames at once) and :class:`AnimationWriter` (frames in
blocks, the same file) write one .glb with a morph target per frame and a STEP weights animation;
:func:`read_gltf_animation` reads a file's animation (morph targets and node TRS) back as poses.
"""

import base64
import dataclasses
import json
import os
import struct
import urllib.parse
import warnings

import numpy as np

from ..errors import MeshIOError
from ._common import AttrNote, Mesh, as_float64, check_file, require_regular_file
from .atomic import Committing

_FLOAT, _TYPES = 5126, {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_INDEX = {5121: "<u1", 5123: "<u2", 5125: "<u4"}
_TRIANGLES, _POINTS = 4, 0


def read_gltf(path):
    """A glTF scene as a :class:`Mesh` of its world-space primitives; ``Mesh.gltf`` holds the file as GLB bytes."""
    glb = load_glb(path)
    gltf = _parse(path, glb)
    parts = instances(path, gltf)
    blob = gltf.binary_blob() or b""
    vs, fs, ns, uvs, cols, offset, notes = [], [], [], [], [], 0, []
    for part in parts:
        world = part["world"]
        v = _accessor(path, gltf, blob, part["POSITION"], 3) @ world[:3, :3].T + world[:3, 3]
        vs.append(v)
        if part["indices"] is not None:  # a mirroring node turns the winding: reversed, so normals point out
            tri = part["indices"].reshape(-1, 3)
            fs.append((tri[:, ::-1] if np.linalg.det(world[:3, :3]) < 0 else tri) + offset)
        offset += len(v)
        ns.append(None if part["NORMAL"] is None else _unit(_accessor(path, gltf, blob, part["NORMAL"], 3)
                                                            @ np.linalg.inv(world[:3, :3])))
        uvs.append(None if part["TEXCOORD_0"] is None else _accessor(path, gltf, blob, part["TEXCOORD_0"], 2))
        cols.append(None if part["COLOR_0"] is None else _colors(path, gltf, blob, part["COLOR_0"]))
    if not vs:
        raise MeshIOError(f"{path}: the scene has no triangle or point primitive")
    if len(vs) > 1:
        names = [gltf.nodes[p["node"]].name or f"node {p['node']}" for p in parts]
        notes.append(f"{path}: concatenated {len(vs)} primitives in scene order (depth first): "
                     + ", ".join(names[:8]) + (" ..." if len(names) > 8 else ""))
    normals = np.concatenate(ns) if all(n is not None for n in ns) else None
    if normals is None and any(n is not None for n in ns):
        notes.append(AttrNote(f"{path}: some primitives have no NORMAL: normals are recomputed for all"))
    uv = np.concatenate(uvs) if all(u is not None for u in uvs) else None
    if uv is not None:  # glTF's v runs down the image, OBJ's and PLY's up: the convention of Mesh.uv
        uv[:, 1] = 1.0 - uv[:, 1]
    faces = np.concatenate(fs) if fs else np.zeros((0, 3), np.int64)
    colors = None
    if all(c is not None for c in cols) and len({c.shape[1] for c in cols}) == 1:
        colors = np.concatenate(cols)
    elif any(c is not None for c in cols):
        notes.append(AttrNote(f"{path}: vertex colours dropped (only some primitives have them)"))
    return Mesh(np.concatenate(vs), faces, uv=uv, colors=colors, normals=normals, gltf=glb, warnings=notes)


def _colors(path, gltf, blob, index):
    """COLOR_0 as floats in [0, 1], (n,3) or (n,4): float, or normalized unsigned bytes / shorts."""
    acc = _item(path, gltf.accessors, index, "accessor")
    width = _TYPES.get(acc.type)
    if width not in (3, 4):
        return None
    if acc.componentType == _FLOAT:
        return np.clip(_accessor(path, gltf, blob, index, width), 0.0, 1.0)
    kind = {5121: "<u1", 5123: "<u2"}.get(acc.componentType)
    if kind is None or acc.bufferView is None or acc.sparse is not None:
        return None
    bv = gltf.bufferViews[acc.bufferView]
    size = np.dtype(kind).itemsize
    start, stride = (bv.byteOffset or 0) + (acc.byteOffset or 0), bv.byteStride or size * width
    if acc.count and start + stride * (acc.count - 1) + size * width > len(blob):
        raise MeshIOError(f"{path}: accessor {index} runs past its buffer")
    if not acc.count:
        return np.zeros((0, width))
    raw = np.ndarray((acc.count, width), dtype=kind, buffer=blob, offset=start, strides=(stride, size))
    return raw.astype(np.float64) / np.iinfo(kind).max


def load_glb(path):
    """The file as GLB bytes: a .glb as it is; a .gltf with its buffers and images (inside its folder only) embedded."""
    from pygltflib import GLTF2

    path = os.fspath(path)
    check_file(path)
    try:
        if path.lower().endswith(".glb"):
            with open(path, "rb") as fh:
                data = fh.read()
            if data[:4] != b"glTF":
                raise MeshIOError(f"{path}: not a GLB file (no glTF magic)")
            return data
        with open(path, "rb") as fh:
            doc = json.loads(fh.read().decode("utf-8"))
    except FileNotFoundError:
        raise MeshIOError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MeshIOError(f"{path}: cannot read glTF ({type(e).__name__})") from None
    folder = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    for kind in ("buffers", "images"):
        for item in doc.get(kind, []) or []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if uri is not None:
                _check_uri(path, folder, kind[:-1], uri)
    try:
        with warnings.catch_warnings():  # dataclasses_json's noise about optional fields
            warnings.simplefilter("ignore")
            gltf = GLTF2.from_dict(doc)
    except Exception as e:  # pygltflib raises whatever its parser meets
        raise MeshIOError(f"{path}: corrupt glTF ({type(e).__name__})") from None
    _embed(path, folder, gltf)
    return b"".join(gltf.save_to_bytes())


def _resource(path, folder, uri):
    """The bytes a (checked) buffer or image URI names: a data: URI decoded, or a file beside the .gltf."""
    if uri.startswith("data:"):
        head, _, data = uri.partition(",")
        try:
            return base64.b64decode(data) if head.endswith(";base64") else urllib.parse.unquote_to_bytes(data)
        except ValueError:
            raise MeshIOError(f"{path}: a data: URI is not valid base64") from None
    full = os.path.join(folder, urllib.parse.unquote(urllib.parse.urlparse(uri).path))
    try:
        require_regular_file(full)
    except MeshIOError as e:
        raise MeshIOError(f"{path}: cannot read {uri!r} ({str(e).removeprefix(full + ': ')})") from None
    try:
        with open(full, "rb") as fh:
            return fh.read()
    except OSError as e:
        raise MeshIOError(f"{path}: cannot read {uri!r} ({e.strerror or e})") from None


def _embed(path, folder, gltf):
    """A .gltf made self-contained as a GLB: its buffers joined into the binary chunk (4-byte aligned, the
    buffer views moved), images that are files embedded as data: URIs."""
    from pygltflib import Buffer

    blob, base = bytearray(), []
    for b in gltf.buffers or []:
        base.append(len(blob))
        if b.uri is None:
            raise MeshIOError(f"{path}: a buffer without URI in a .gltf")
        data = _resource(path, folder, b.uri)
        if len(data) < (b.byteLength or 0):
            raise MeshIOError(f"{path}: buffer {b.uri[:40]!r} is shorter than its byteLength")
        blob += data[:b.byteLength]
        blob += b"\0" * (-len(blob) % 4)
    for bv in gltf.bufferViews or []:
        bv.byteOffset, bv.buffer = (bv.byteOffset or 0) + base[bv.buffer], 0
    gltf.buffers = [Buffer(byteLength=len(blob))] if blob else []
    for img in gltf.images or []:
        if img.uri is not None and not img.uri.startswith("data:"):
            mime = img.mimeType or ("image/png" if img.uri.lower().endswith(".png") else "image/jpeg")
            img.uri = f"data:{mime};base64," + base64.b64encode(_resource(path, folder, img.uri)).decode("ascii")
    gltf.set_binary_blob(bytes(blob))


def _check_uri(path, folder, what, uri):
    """A .gltf's buffer or image URI: data: URIs, or relative paths that stay inside the file's folder."""
    if uri.startswith("data:"):
        return
    parsed = urllib.parse.urlparse(uri)
    target = urllib.parse.unquote(parsed.path)
    if parsed.scheme or parsed.netloc or os.path.isabs(target):
        raise MeshIOError(f"{path}: {what} URI {uri!r} is remote or absolute; only files beside the .gltf are read")
    full = os.path.realpath(os.path.join(folder, target))
    if os.path.commonpath([full, folder]) != folder:
        raise MeshIOError(f"{path}: {what} URI {uri!r} points outside the file's folder; refused")


def _parse(path, glb):
    from pygltflib import GLTF2

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gltf = GLTF2.load_from_bytes(glb)
    except Exception as e:  # pygltflib raises whatever its parser meets
        raise MeshIOError(f"{path}: corrupt glTF ({type(e).__name__})") from None
    required = set(gltf.extensionsRequired or [])
    if required & {"KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_mesh_quantization"}:
        raise MeshIOError(f"{path}: compressed or quantized meshes ({', '.join(sorted(required))}) are not read; "
                          "export it without compression")
    return gltf


def _local(node):
    """A node's local 4x4 transform: its matrix (column-major), or T R S."""
    if node.matrix is not None and len(node.matrix) == 16:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    x, y, z, w = node.rotation if node.rotation is not None else (0.0, 0.0, 0.0, 1.0)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    s = np.asarray(node.scale if node.scale is not None else (1.0, 1.0, 1.0), dtype=np.float64)
    m[:3, :3] = r * s
    m[:3, 3] = node.translation if node.translation is not None else (0.0, 0.0, 0.0)
    return m


def instances(path, gltf, morph=False):
    """The scene's primitives in order: dicts of node, mesh, primitive, world matrix, accessor indices and
    (F*3,) indices. Morph targets are refused unless ``morph`` (an animation being read)."""
    scene = _item(path, gltf.scenes, gltf.scene or 0, "scene") if gltf.scenes else None
    roots = list(scene.nodes or []) if scene is not None else []
    parts, drawn, used, seen = [], {}, {}, set()
    stack = [(n, np.eye(4)) for n in reversed(roots)]
    blob = gltf.binary_blob() or b""
    while stack:
        ni, parent = stack.pop()
        node = _item(path, gltf.nodes, ni, "node")
        if ni in seen:
            raise MeshIOError(f"{path}: node {ni} is reached twice (a node may have one parent, and no cycles)")
        seen.add(ni)
        world = parent @ _local(node)
        stack.extend((c, world) for c in reversed(node.children or []))
        if node.mesh is None:
            continue
        _item(path, gltf.meshes, node.mesh, "mesh")
        if node.skin is not None:
            raise MeshIOError(f"{path}: node {ni} is skinned: its pose comes from its joints, not its positions; "
                              "apply the skin (or export the rest pose) first")
        if node.mesh in drawn:
            raise MeshIOError(f"{path}: mesh {node.mesh} is drawn by nodes {drawn[node.mesh]} and {ni}; one set of "
                              "vertices cannot take two deformations: make the instances separate meshes")
        drawn[node.mesh] = ni
        if abs(np.linalg.det(world[:3, :3])) < 1e-300:
            raise MeshIOError(f"{path}: node {ni} has a singular transform")
        for pi, prim in enumerate(gltf.meshes[node.mesh].primitives):
            mode = _TRIANGLES if prim.mode is None else prim.mode
            attrs = prim.attributes
            if prim.targets and not morph:
                raise MeshIOError(f"{path}: mesh {node.mesh} has morph targets, which would move the deformed "
                                  "vertices by the rest pose's offsets; bake them first")
            if mode not in (_TRIANGLES, _POINTS):
                raise MeshIOError(f"{path}: mesh {node.mesh} primitive {pi} has mode {mode}; only triangles and "
                                  "points are read")
            if attrs.POSITION is None:
                continue
            for name in ("POSITION", "NORMAL", "TANGENT"):
                acc = getattr(attrs, name)
                if acc is not None:
                    if acc in used:
                        raise MeshIOError(f"{path}: accessor {acc} ({name}) is shared by primitives {used[acc]} and "
                                          f"{(node.mesh, pi)}; one accessor cannot take two deformations")
                    used[acc] = (node.mesh, pi)
            # POSITION's count checked against its bytes before anything is sized by it (np.arange below)
            n = _view(path, gltf, blob, attrs.POSITION, 3)[2]
            if mode == _TRIANGLES:
                idx = np.arange(n) if prim.indices is None else _indices(path, gltf, blob, prim.indices)
                if len(idx) % 3 or (idx.size and idx.max() >= n):
                    raise MeshIOError(f"{path}: mesh {node.mesh} primitive {pi} has bad triangle indices")
            else:
                idx = None
            parts.append(dict(node=ni, mesh=node.mesh, primitive=pi, world=world, POSITION=attrs.POSITION,
                              NORMAL=attrs.NORMAL, TANGENT=attrs.TANGENT, TEXCOORD_0=attrs.TEXCOORD_0,
                              COLOR_0=attrs.COLOR_0, indices=idx))
    return parts


def _item(path, items, index, what):
    """``items[index]``, or the file's error naming what refers past the end; an accessor's count is checked
    to be a whole number (how far past its buffer it reaches is checked where it is read)."""
    if not isinstance(index, int) or not 0 <= index < len(items or []):
        raise MeshIOError(f"{path}: refers to {what} {index}, but the file has {len(items or [])}")
    count = getattr(items[index], "count", 0) if what == "accessor" else 0
    if not isinstance(count, int) or isinstance(count, bool) or count < 0:
        raise MeshIOError(f"{path}: accessor {index} has count {count!r}; a count is a whole number")
    return items[index]


def _view(path, gltf, blob, index, width, kind="f"):
    """(count, width) strided view of accessor ``index`` in the binary blob, and its byte layout."""
    acc = _item(path, gltf.accessors, index, "accessor")
    if acc.bufferView is not None:
        _item(path, gltf.bufferViews, acc.bufferView, "bufferView")
    if acc.sparse is not None:
        raise MeshIOError(f"{path}: accessor {index} is sparse; not read")
    if acc.bufferView is None:
        raise MeshIOError(f"{path}: accessor {index} has no data")
    if _TYPES.get(acc.type) != width or (kind == "f" and acc.componentType != _FLOAT):
        raise MeshIOError(f"{path}: accessor {index} is not float {acc.type}; quantized data is not read")
    bv = gltf.bufferViews[acc.bufferView]
    if bv.buffer != 0:
        raise MeshIOError(f"{path}: accessor {index} is outside the binary chunk")
    start = (bv.byteOffset or 0) + (acc.byteOffset or 0)
    stride = bv.byteStride or 4 * width
    end = start + stride * (acc.count - 1) + 4 * width
    if acc.count and (end > (bv.byteOffset or 0) + bv.byteLength or end > len(blob)):
        raise MeshIOError(f"{path}: accessor {index} runs past its buffer")
    return start, stride, acc.count


def _strided(blob, start, stride, count, width):
    """(count, width) float32 view of ``blob`` (bytes, or a bytearray to write through) at a byte stride."""
    if not count:
        return np.zeros((0, width), np.float32)
    return np.ndarray((count, width), dtype="<f4", buffer=blob, offset=start, strides=(stride, 4))


def _accessor(path, gltf, blob, index, width):
    start, stride, count = _view(path, gltf, blob, index, width)
    out = as_float64(_strided(blob, start, stride, count, width))
    if not np.all(np.isfinite(out)):
        raise MeshIOError(f"{path}: accessor {index} holds NaN or inf")
    return out


def _indices(path, gltf, blob, index):
    acc = _item(path, gltf.accessors, index, "accessor")
    if acc.bufferView is not None:
        _item(path, gltf.bufferViews, acc.bufferView, "bufferView")
    if acc.componentType not in _INDEX or acc.type != "SCALAR" or acc.bufferView is None or acc.sparse is not None:
        raise MeshIOError(f"{path}: accessor {index} is not a list of vertex indices")
    bv = gltf.bufferViews[acc.bufferView]
    start = (bv.byteOffset or 0) + (acc.byteOffset or 0)
    size = np.dtype(_INDEX[acc.componentType]).itemsize
    if start + size * acc.count > len(blob):
        raise MeshIOError(f"{path}: accessor {index} runs past its buffer")
    return np.frombuffer(blob, dtype=_INDEX[acc.componentType], count=acc.count, offset=start).astype(np.int64)


def _unit(x):
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return np.divide(x, n, out=np.zeros_like(x), where=n > 0)


def write_scene(path, glb, positions, normals=None, jacobians=None):
    """Write the bound scene ``glb`` (bytes) with new world ``positions`` (N,3), world ``normals`` (N,3) and
    tangents moved by ``jacobians`` (N,3,3) (or recomputed-free: kept when None), as a .glb at ``path``.

    Returns the notes (one line each) about what was kept as it was.
    """
    from .atomic import atomic_write

    gltf = _parse(path, glb)
    blob = bytearray(gltf.binary_blob() or b"")
    notes, offset = [], 0
    for part in instances(path, gltf):
        world = part["world"]
        n = gltf.accessors[part["POSITION"]].count
        inv = np.linalg.inv(world)
        local = positions[offset:offset + n] @ inv[:3, :3].T + inv[:3, 3]
        gltf.accessors[part["POSITION"]].min = gltf.accessors[part["POSITION"]].min or []  # required for POSITION
        _put(path, gltf, blob, part["POSITION"], local)
        if part["NORMAL"] is not None and normals is not None:
            _put(path, gltf, blob, part["NORMAL"], _unit(normals[offset:offset + n] @ world[:3, :3]))
        if part["TANGENT"] is not None:
            if jacobians is None:
                notes.append(f"{path}: TANGENT kept as in the input (no Jacobians)")
            else:
                t = _accessor(path, gltf, blob, part["TANGENT"], 4)
                from ..normals import transform_tangents

                tw = t[:, :3] @ world[:3, :3].T
                moved = transform_tangents(jacobians[offset:offset + n], tw)
                moved = np.where(np.isfinite(moved), moved, tw)
                t[:, :3] = _unit(moved @ inv[:3, :3].T)
                _put(path, gltf, blob, part["TANGENT"], t)
        offset += n
    gltf.set_binary_blob(bytes(blob))
    with atomic_write(path, "wb") as fh:
        fh.write(b"".join(gltf.save_to_bytes()))
    return notes


def _put(path, gltf, blob, index, values):
    """Write (count, width) float32 values over accessor ``index``'s bytes, stride kept."""
    width = values.shape[1]
    start, stride, count = _view(path, gltf, blob, index, width)
    view = _strided(blob, start, stride, count, width)
    view[:] = values
    acc = gltf.accessors[index]
    if count and (acc.min is not None or acc.max is not None):  # the declared bounds, of the stored float32s
        acc.min, acc.max = view.min(axis=0).astype(float).tolist(), view.max(axis=0).astype(float).tolist()


def has_tangents(glb):
    """Whether any primitive of the scene (GLB bytes) has a TANGENT attribute."""
    gltf = _parse("", glb)
    return any(p.attributes.TANGENT is not None for m in gltf.meshes or [] for p in m.primitives)


def write_animation(path, glb, frames, fps=24.0, normals=None):
    """One .glb holding a whole animation: the scene ``glb`` (bytes: a bound scene, or a mesh written as
    one) at rest, one morph target per frame (POSITION deltas, in each node's local space) and an
    animation whose weights channel steps through the frames at ``fps``.

    frames : (K, N, 3) world positions of the scene's primitives (the order of :func:`instances`),
             frame k shown from time k / fps; the rest positions are the scene's own.
    normals : (K, N, 3) world normals of the frames, or None: primitives with a NORMAL get
             NORMAL deltas in their targets (back in local space by ``M^T n``, normalised).
    Returns notes (one line each). All frames at once: :class:`AnimationWriter` takes them in blocks.
    """
    with AnimationWriter(path, glb, len(frames), fps, normals=normals is not None) as w:
        w.write(frames, normals=normals)
    return w.notes


_PIECE = 1 << 22  # bytes copied at a time from the scratch file into the .glb


class AnimationWriter(Committing):
    """:func:`write_animation` with the frames given in blocks, in order: the same file, byte for byte.

    ::

        with AnimationWriter(path, glb, frames=K, fps=24.0, normals=True) as w:
            for block, nblock in blocks:  # (g, N, 3) world positions and world normals, frames in order
                w.write(block, normals=nblock)
        notes = w.notes

    Each frame's morph targets (float32 POSITION deltas in each node's local space, and NORMAL deltas
    when ``normals``) go to a scratch file next to ``path`` as they come, their POSITION min/max kept;
    :meth:`close` (a normal exit of the ``with``) writes the GLB through
    :func:`gcdeform.io.atomic.atomic_write`: the JSON (whose sizes are then known) and the binary
    chunk, the scene's buffer views and the scratch copied in pieces in the order pygltflib's
    ``save_to_bytes`` writes them (each view on its own, padded). No (K, N, 3) array is ever held:
    the memory is one block's and the scene's. An exit by exception writes nothing; the scratch file
    is removed either way.
    """

    def __init__(self, path, glb, frames, fps=24.0, normals=False):
        self.path, self.frames, self.fps, self.normals = os.fspath(path), int(frames), float(fps), bool(normals)
        if self.frames < 1:
            raise ValueError(f"an animation needs at least one frame, got {frames}")
        self.gltf = gltf = _parse(path, glb)
        blob = gltf.binary_blob() or b""
        self._parts, notes, offset = [], [], 0
        for part in instances(path, gltf):
            n = gltf.accessors[part["POSITION"]].count
            mesh = gltf.meshes[gltf.nodes[part["node"]].mesh]
            prim = [p for p in mesh.primitives if p.attributes.POSITION == part["POSITION"]][-1]
            rest_n = None
            if part["NORMAL"] is not None and self.normals:
                rest_n = _accessor(path, gltf, blob, part["NORMAL"], 3)
            self._parts.append(dict(slice=slice(offset, offset + n), world=part["world"],
                                    inv=np.linalg.inv(part["world"]), node=part["node"], mesh=mesh, prim=prim,
                                    rest=_accessor(path, gltf, blob, part["POSITION"], 3), rest_n=rest_n))
            if part["NORMAL"] is not None and not self.normals:
                notes.append(f"{path}: the frames' normals are not animated (none given)")
            if part["TANGENT"] is not None:
                notes.append(f"{path}: tangents are not animated (morph targets hold positions and normals)")
            offset += n
        self.vertices = offset
        self.notes = sorted(set(notes))
        self._chunks = {}  # (part, frame, "POSITION"/"NORMAL") -> (scratch offset, bytes, min, max)
        self._written, self._end, self._closed = 0, 0, False
        self._temp, self._fh = None, None
        try:  # the scratch beside the output (its disk, not memory); a device or FIFO output: the temp folder
            if os.path.exists(self.path) and not os.path.isfile(self.path) and not os.path.isdir(self.path):
                import tempfile

                self._fh = tempfile.TemporaryFile()
            else:
                from .atomic import Temp

                self._temp = Temp(self.path)
                self._fh = os.fdopen(self._temp.create(), "wb")
        except OSError as e:
            self._drop()
            raise MeshIOError(f"{self.path}: cannot write a scratch file beside it ({e.strerror or e})") from e

    def write(self, block, normals=None):
        """The next ``len(block)`` frames: ``block`` (g, N, 3) world positions, ``normals`` (g, N, 3) world
        normals (given if and only if the writer was made with ``normals=True``)."""
        if self._closed:
            raise ValueError("the animation writer is closed")
        block = np.asarray(block)
        if block.ndim != 3 or block.shape[1:] != (self.vertices, 3):
            raise ValueError(f"frames of shape (g, {self.vertices}, 3) expected, got {block.shape}")
        if (normals is not None) != self.normals:
            raise ValueError("normals must be given with each block if and only if the writer has normals=True")
        if normals is not None:
            normals = np.asarray(normals)
            if normals.shape != block.shape:
                raise ValueError(f"normals of shape {block.shape} expected, got {normals.shape}")
        if self._written + len(block) > self.frames:
            raise ValueError(f"{self._written + len(block)} frames given to an animation of {self.frames}")
        for j in range(len(block)):
            f = self._written + j
            for i, part in enumerate(self._parts):
                inv, rows = part["inv"], part["slice"]
                local = block[j, rows] @ inv[:3, :3].T + inv[:3, 3]
                self._put((i, f, "POSITION"), local.astype(np.float32).astype(np.float64) - part["rest"], True)
                if part["rest_n"] is not None:
                    local_n = _unit(normals[j, rows] @ part["world"][:3, :3])
                    self._put((i, f, "NORMAL"), local_n.astype(np.float32).astype(np.float64) - part["rest_n"],
                              False)
        self._written += len(block)

    def _put(self, key, values, with_bounds):
        values = np.ascontiguousarray(values, dtype="<f4")
        lo = hi = None
        if with_bounds:
            lo, hi = values.min(axis=0).astype(float).tolist(), values.max(axis=0).astype(float).tolist()
        try:
            self._fh.write(memoryview(values).cast("B"))
        except OSError as e:
            raise MeshIOError(f"{self.path}: cannot write a scratch file beside it ({e.strerror or e})") from e
        self._chunks[key] = (self._end, values.nbytes, lo, hi)
        self._end += values.nbytes

    def close(self):
        """Write the .glb (all frames must have been given) and remove the scratch file."""
        if self._closed:
            return
        if self._written != self.frames:
            self.abort()
            raise ValueError(f"{self._written} of the animation's {self.frames} frames were given")
        try:
            self._finish()
        finally:
            self.abort()

    def abort(self):
        """Stop: nothing is written; the scratch file is removed."""
        self._closed = True
        self.gltf, self._parts, self._chunks = None, [], {}  # the scene and its rest positions let go
        self._drop()

    def _drop(self):
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._temp is not None:
            self._temp.remove()
            self._temp = None

    def _finish(self):
        import pygltflib as pg

        from .atomic import atomic_write

        gltf, k, path = self.gltf, self.frames, self.path
        blob = gltf.binary_blob() or b""
        self._fh.flush()
        sources = []  # per buffer view, in order: ("blob", bytes, start, length), ("scratch", start, length), ...
        for i, bv in enumerate(gltf.bufferViews):
            buffer = _item(path, gltf.buffers, bv.buffer, "buffer")
            if buffer.uri is None:
                data = blob
            elif buffer.uri.startswith("data:"):
                data = gltf.decode_data_uri(buffer.uri)
            else:
                raise MeshIOError(f"{path}: buffer {bv.buffer} is a file outside the GLB; not written")
            start, length = bv.byteOffset or 0, bv.byteLength
            if start + length > len(data):
                raise MeshIOError(f"{path}: bufferView {i} runs past its buffer")
            sources.append(("bytes", data, start, length))

        def add(source, length, count, width, bounds=None):
            gltf.bufferViews.append(pg.BufferView(buffer=0, byteOffset=0, byteLength=length))
            sources.append(source)
            acc = pg.Accessor(bufferView=len(gltf.bufferViews) - 1, componentType=_FLOAT, count=count,
                           type={1: "SCALAR", 3: "VEC3"}[width])
            if bounds is not None:
                acc.min, acc.max = bounds
            gltf.accessors.append(acc)
            return len(gltf.accessors) - 1

        nodes = []
        for i, part in enumerate(self._parts):  # the order write_animation always had: part by part, frame by frame
            n = part["slice"].stop - part["slice"].start
            part["prim"].targets = []
            for f in range(k):
                start, length, lo, hi = self._chunks[i, f, "POSITION"]
                target = {"POSITION": add(("scratch", start, length), length, n, 3, (lo, hi))}
                if (i, f, "NORMAL") in self._chunks:
                    start, length, _, _ = self._chunks[i, f, "NORMAL"]
                    target["NORMAL"] = add(("scratch", start, length), length, n, 3)
                part["prim"].targets.append(target)
            part["mesh"].weights = [0.0] * k
            if part["node"] not in nodes:
                nodes.append(part["node"])
        times = np.arange(k, dtype=np.float64) / self.fps
        t32 = times.astype("<f4")
        t_acc = add(("bytes", t32.tobytes(), 0, t32.nbytes), t32.nbytes, k, 1,
                    ([float(t32.min())], [float(t32.max())]))
        w_acc = add(("weights",), 4 * k * k, k * k, 1)  # frame f: weight 1 on target f (K x K), written by rows
        anim = pg.Animation(name="gcdeform frames", samplers=[pg.AnimationSampler(input=t_acc, output=w_acc,
                                                                            interpolation="STEP")], channels=[])
        for node in nodes:
            target = pg.AnimationChannelTarget(node=node, path="weights")
            anim.channels.append(pg.AnimationChannel(sampler=0, target=target))
        gltf.animations = (gltf.animations or []) + [anim]

        align, offset = gltf.required_alignment(), 0  # pygltflib's save_to_bytes layout: each view, padded
        for bv in gltf.bufferViews:
            bv.byteOffset, bv.buffer = offset, 0
            offset += bv.byteLength + (-bv.byteLength % align)
        gltf.buffers = [pg.Buffer(byteLength=offset)]
        text = gltf.gltf_to_json(separators=(",", ":"), indent=None).encode("utf-8")
        text += b" " * (-(12 + len(text)) % align)
        scratch = open(self._temp.path, "rb") if self._temp is not None else self._fh
        piece = bytearray(min(_PIECE, max(self._end, 1)))
        try:
            with atomic_write(path, "wb") as fh:
                fh.write(b"glTF" + struct.pack("<III", 2, 12 + 16 + len(text) + offset, len(text)) + b"JSON")
                fh.write(text)
                fh.write(struct.pack("<I", offset) + b"BIN\0")
                for bv, source in zip(gltf.bufferViews, sources, strict=True):
                    if source[0] == "bytes":
                        fh.write(memoryview(source[1])[source[2]:source[2] + source[3]])
                    elif source[0] == "scratch":
                        scratch.seek(source[1])
                        left = source[2]
                        while left:
                            got = scratch.readinto(memoryview(piece)[:min(left, len(piece))])
                            if not got:
                                raise MeshIOError(f"{path}: the scratch file is shorter than written")
                            fh.write(memoryview(piece)[:got])
                            left -= got
                    else:
                        row = np.zeros(k, "<f4")
                        for f in range(k):
                            row[f] = 1.0
                            fh.write(memoryview(row).cast("B"))
                            row[f] = 0.0
                    fh.write(b"\0" * (-bv.byteLength % align))
        finally:
            if scratch is not self._fh:
                scratch.close()


# ----------------------------------------------------------------------------- reading an animation

_COMPONENTS = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTHS = {"translation": 3, "rotation": 4, "scale": 3}


@dataclasses.dataclass
class GltfAnimation:
    """Poses read from a glTF animation (:func:`read_gltf_animation`).

    positions : (K, V, 3) world positions of the matched primitives' vertices at each frame (float64)
    times : (K,) the frames' times in seconds
    labels : (K,) one name per frame, ``"<file stem>@<time>s"``
    faces : (F, 3) triangles of the matched primitives in the same vertex order (as :func:`read_gltf`
            gives them: a mirroring node's winding reversed); (0, 3) for points
    animation : the animation's name (or ``"animation <i>"``)
    notes : lines about what was chosen (several animations, a part of the scene)
    """

    positions: np.ndarray
    times: np.ndarray
    labels: list
    faces: np.ndarray
    animation: str
    notes: list


def _field(obj, name):
    return obj.get(name) if isinstance(obj, dict) else getattr(obj, name, None)


def _values(path, gltf, blob, index, width=None):
    """Accessor ``index`` as (count, width) float64: float, or normalized integers (c / (2^b - 1), signed
    ones clamped at -1), dense or sparse (a sparse accessor without a bufferView starts from zeros)."""
    acc = _item(path, gltf.accessors, index, "accessor")
    w = _TYPES.get(acc.type)
    if w is None or (width is not None and w != width):
        raise MeshIOError(f"{path}: accessor {index} is {acc.type}, not {({1: 'SCALAR'}.get(width, f'VEC{width}'))}")
    kind = _COMPONENTS.get(acc.componentType)
    if kind is None or (kind != "<f4" and (not acc.normalized or kind == "<u4")):
        raise MeshIOError(f"{path}: accessor {index} has component type {acc.componentType} (not float or "
                          "normalized integers); not read")
    size = np.dtype(kind).itemsize

    def dense(view, offset, count, stride=None):
        bv = _item(path, gltf.bufferViews, view, "bufferView")
        if bv.buffer != 0:
            raise MeshIOError(f"{path}: accessor {index} is outside the binary chunk")
        start = (bv.byteOffset or 0) + (offset or 0)
        stride = stride or bv.byteStride or size * w
        end = start + stride * (count - 1) + size * w
        if count and (end > (bv.byteOffset or 0) + bv.byteLength or end > len(blob)):
            raise MeshIOError(f"{path}: accessor {index} runs past its buffer")
        if not count:
            return np.zeros((0, w))
        return np.ndarray((count, w), dtype=kind, buffer=blob, offset=start, strides=(stride, size)).astype(np.float64)

    out = np.zeros((acc.count, w)) if acc.bufferView is None else dense(acc.bufferView, acc.byteOffset, acc.count)
    sparse = acc.sparse
    if sparse is not None:
        n, ind, val = _field(sparse, "count"), _field(sparse, "indices"), _field(sparse, "values")
        ikind = _INDEX.get(_field(ind, "componentType"))
        if not isinstance(n, int) or n < 0 or ikind is None:
            raise MeshIOError(f"{path}: accessor {index} has a bad sparse part")
        bv = _item(path, gltf.bufferViews, _field(ind, "bufferView"), "bufferView")
        start = (bv.byteOffset or 0) + (_field(ind, "byteOffset") or 0)
        if start + np.dtype(ikind).itemsize * n > len(blob):
            raise MeshIOError(f"{path}: accessor {index} runs past its buffer")
        at = np.frombuffer(blob, dtype=ikind, count=n, offset=start).astype(np.int64)
        if n and at.max() >= acc.count:
            raise MeshIOError(f"{path}: accessor {index}'s sparse indices run past its count")
        out[at] = dense(_field(val, "bufferView"), _field(val, "byteOffset"), n, size * w)
    if kind != "<f4":
        out = np.maximum(out / np.iinfo(kind).max, -1.0)
    if not np.all(np.isfinite(out)):
        raise MeshIOError(f"{path}: accessor {index} holds NaN or inf")
    return out


def _slerp(a, b, u):
    """Rows of unit quaternions a -> b at fractions u, the short way round (b negated when a . b < 0)."""
    d = np.sum(a * b, axis=1)
    b = np.where(d[:, None] < 0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-9  # (almost) the same rotation: linear, normalised below
    wa = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / np.where(near, 1.0, s))
    wb = np.where(near, u, np.sin(u * theta) / np.where(near, 1.0, s))
    return wa[:, None] * a + wb[:, None] * b


def _sample(path, keys, values, interpolation, ts, rotation=False):
    """A sampler's values at times ``ts``: (len(ts), width). Before the first key the first value, after the
    last the last. STEP holds a key's value until the next key; LINEAR interpolates (rotations by slerp);
    CUBICSPLINE is the glTF Hermite spline over (in-tangent, value, out-tangent) triples (scaled by the key
    interval), so that at a key time it is the key's value. Rotations are normalised."""
    k = len(keys)
    if interpolation == "CUBICSPLINE":
        if len(values) != 3 * k:
            raise MeshIOError(f"{path}: a CUBICSPLINE sampler has {len(values)} values for {k} keys (3 a key)")
        triples = values.reshape(k, 3, -1)
        a, v, b = triples[:, 0], triples[:, 1], triples[:, 2]
    else:
        if len(values) != k:
            raise MeshIOError(f"{path}: an animation sampler has {len(values)} values for {k} keys")
        v = values
    i = np.searchsorted(keys, ts, side="right") - 1
    inside = (i >= 0) & (i < k - 1)
    out = v[np.clip(i, 0, k - 1)].copy()
    if interpolation != "STEP" and inside.any():
        j = i[inside]
        dt = keys[j + 1] - keys[j]
        u = (ts[inside] - keys[j]) / dt
        if interpolation == "LINEAR":
            if rotation:
                out[inside] = _slerp(v[j], v[j + 1], u)
            else:
                out[inside] = v[j] + u[:, None] * (v[j + 1] - v[j])
        else:
            u2, u3 = u * u, u * u * u
            out[inside] = ((2 * u3 - 3 * u2 + 1)[:, None] * v[j] + ((u3 - 2 * u2 + u) * dt)[:, None] * b[j]
                           + (-2 * u3 + 3 * u2)[:, None] * v[j + 1] + ((u3 - u2) * dt)[:, None] * a[j + 1])
    if rotation:
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.divide(out, norm, out=np.tile([0.0, 0.0, 0.0, 1.0], (len(out), 1)), where=norm > 0)
    return out


def _trs(t, r, s):
    """4x4 matrices (F,4,4) from translations (F,3), unit quaternions (F,4, x y z w) and scales (F,3)."""
    x, y, z, w = r.T
    m = np.zeros((len(t), 4, 4))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    m[:, 2, 0], m[:, 2, 1], m[:, 2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    m[:, :3, :3] *= s[:, None, :]
    m[:, :3, 3], m[:, 3, 3] = t, 1.0
    return m


def read_gltf_animation(path, vertex_count, frame_range=None):
    """Poses from a glTF file's animation: the world positions of the primitives with ``vertex_count``
    vertices at each keyframe, as a :class:`GltfAnimation`.

    The primitives: the whole scene (the order of :func:`instances`, as :func:`read_gltf` reads it) if
    it has ``vertex_count`` vertices, else the one primitive that has (none, or several: MeshIOError
    naming the counts there are). The animation: the file's first (a note says when there are more).
    The frames: the union of the key times of the animation's channels that move those primitives
    (their meshes' morph weights, their nodes' and ancestors' translation, rotation, scale), then
    ``frame_range`` (a slice over them). At time t a vertex is ``base + sum_i w_i(t) target_i``
    (POSITION targets; unanimated weights are the node's, else the mesh's, else 0) moved by the
    node's world matrix at t (animated TRS, parents composed). Samplers: STEP, LINEAR (rotations by
    slerp) and CUBICSPLINE, evaluated at any time (at its own key times a cubic spline is the key's
    value). Sparse accessors and normalized integer weights or rotations are read. Refused, one line
    each: no animation (MeshIOError "... has no animation": read it as one pose), none moving the
    primitives, skins, an animated node given by a matrix, keys not in increasing order.
    """
    glb = load_glb(path)
    gltf = _parse(path, glb)
    blob = gltf.binary_blob() or b""
    parts = instances(path, gltf, morph=True)
    if not gltf.animations:
        raise MeshIOError(f"{path}: has no animation", reason="no_animation")
    if not parts:
        raise MeshIOError(f"{path}: the scene has no triangle or point primitive")
    counts = [gltf.accessors[p["POSITION"]].count for p in parts]
    notes = []
    if sum(counts) != vertex_count:
        match = [i for i, c in enumerate(counts) if c == vertex_count]
        shown = ", ".join(map(str, counts[:12])) + (" ..." if len(counts) > 12 else "")
        if len(match) != 1:
            raise MeshIOError(f"{path}: {'several primitives have' if match else 'no primitive has'} "
                              f"{vertex_count} vertices (the scene has {sum(counts)}, its primitives {shown})")
        parts = [parts[match[0]]]
        node = gltf.nodes[parts[0]["node"]]
        notes.append(f"{path}: poses from primitive {parts[0]['primitive']} of node "
                     f"{node.name or parts[0]['node']} ({vertex_count} of the scene's {sum(counts)} vertices)")
    anim = gltf.animations[0]
    label = anim.name or "animation 0"
    if len(gltf.animations) > 1:
        notes.append(f"{path}: {len(gltf.animations)} animations; the first ({label}) is read")

    parent = {c: i for i, n in enumerate(gltf.nodes) for c in (n.children or [])}
    chain = set()
    for p in parts:
        n = p["node"]
        while n is not None:
            chain.add(n)
            n = parent.get(n)
    meshes = {p["node"] for p in parts}
    channels = []  # (node, path, keys, values, interpolation)
    for ci, ch in enumerate(anim.channels or []):
        target = ch.target
        node, what = (target.node, target.path) if target is not None else (None, None)
        if node is None or not ((what in _WIDTHS and node in chain) or (what == "weights" and node in meshes)):
            continue
        sampler = _item(path, anim.samplers, ch.sampler, "animation sampler")
        interpolation = sampler.interpolation or "LINEAR"
        if interpolation not in ("STEP", "LINEAR", "CUBICSPLINE"):
            raise MeshIOError(f"{path}: channel {ci} has interpolation {interpolation!r}")
        keys = _values(path, gltf, blob, sampler.input, 1)[:, 0]
        if not len(keys) or np.any(np.diff(keys) <= 0):
            raise MeshIOError(f"{path}: channel {ci}'s key times are not increasing")
        if what in _WIDTHS and gltf.nodes[node].matrix is not None and len(gltf.nodes[node].matrix) == 16 and \
                not np.allclose(gltf.nodes[node].matrix, np.eye(4).reshape(-1)):
            raise MeshIOError(f"{path}: node {node} is animated but given by a matrix (glTF allows TRS only)")
        values = _values(path, gltf, blob, sampler.output, _WIDTHS.get(what, 1))
        if what == "weights":
            mesh = gltf.meshes[gltf.nodes[node].mesh]
            ntargets = len(mesh.primitives[0].targets or [])
            if any(len(p.targets or []) != ntargets for p in mesh.primitives) or not ntargets or \
                    len(values) % ntargets:
                raise MeshIOError(f"{path}: channel {ci}'s weights do not match mesh {gltf.nodes[node].mesh}'s "
                                  "morph targets")
            values = values.reshape(-1, ntargets)
        channels.append((node, what, keys, values, interpolation))
    if not channels:
        raise MeshIOError(f"{path}: its animation ({label}) does not move the "
                          f"{'scene' if len(parts) > 1 or sum(counts) == vertex_count else 'primitive'}'s vertices")
    times = np.unique(np.concatenate([c[2] for c in channels]))
    if frame_range is not None:
        times = times[frame_range]
    sampled = {(node, what): _sample(path, keys, values, interp, times, rotation=what == "rotation")
               for node, what, keys, values, interp in channels}

    worlds = {}

    def world(n):
        if n not in worlds:
            node = gltf.nodes[n]
            if any((n, w) in sampled for w in _WIDTHS):
                f = len(times)
                t = sampled.get((n, "translation"), np.tile(node.translation or [0.0, 0.0, 0.0], (f, 1)))
                r = sampled.get((n, "rotation"), np.tile(node.rotation or [0.0, 0.0, 0.0, 1.0], (f, 1)))
                s = sampled.get((n, "scale"), np.tile(node.scale or [1.0, 1.0, 1.0], (f, 1)))
                local = _trs(np.asarray(t, float), np.asarray(r, float), np.asarray(s, float))
            else:
                local = np.broadcast_to(_local(node), (len(times), 4, 4))
            worlds[n] = local if parent.get(n) is None else world(parent[n]) @ local
        return worlds[n]

    out = np.empty((len(times), sum(gltf.accessors[p["POSITION"]].count for p in parts), 3))
    faces, offset = [], 0
    for p in parts:
        prim = gltf.meshes[p["mesh"]].primitives[p["primitive"]]
        base = _accessor(path, gltf, blob, p["POSITION"], 3)
        local = np.broadcast_to(base, (len(times),) + base.shape)
        if prim.targets:
            node, mesh = gltf.nodes[p["node"]], gltf.meshes[p["mesh"]]
            w = sampled.get((p["node"], "weights"))
            if w is None:
                # a node's own weights when pygltflib kept them (its Node has no such field), else the mesh's
                fixed = getattr(node, "weights", None) or mesh.weights or [0.0] * len(prim.targets)
                w = np.tile(np.asarray(fixed, float), (len(times), 1))
            targets = [_field(t, "POSITION") for t in prim.targets]
            local = local.copy()
            for i, a in enumerate(targets):  # each target read once, added to the frames that weigh it
                at = np.flatnonzero(w[:, i])
                if a is not None and len(at):
                    local[at] += w[at, i, None, None] * _values(path, gltf, blob, a, 3)[None]
        m = world(p["node"])
        n = len(base)
        out[:, offset:offset + n] = np.einsum("fij,fvj->fvi", m[:, :3, :3], local) + m[:, None, :3, 3]
        if p["indices"] is not None:
            tri = p["indices"].reshape(-1, 3)
            faces.append((tri[:, ::-1] if np.linalg.det(p["world"][:3, :3]) < 0 else tri) + offset)
        offset += n
    stem = os.path.splitext(os.path.basename(os.fspath(path)))[0]
    return GltfAnimation(positions=out, times=times, labels=[f"{stem}@{t:.6g}s" for t in times],
                         faces=np.concatenate(faces) if faces else np.zeros((0, 3), np.int64),
                         animation=label, notes=notes)
