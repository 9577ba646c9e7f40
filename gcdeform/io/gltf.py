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
"""

import base64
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


def instances(path, gltf):
    """The scene's primitives in order: dicts of node, world matrix, accessor indices and (F*3,) indices."""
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
            if prim.targets:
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
            parts.append(dict(node=ni, world=world, POSITION=attrs.POSITION, NORMAL=attrs.NORMAL,
                              TANGENT=attrs.TANGENT, TEXCOORD_0=attrs.TEXCOORD_0, COLOR_0=attrs.COLOR_0,
                              indices=idx))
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

    >>> with AnimationWriter(path, glb, frames=K, fps=24.0, normals=True) as w:  # doctest: +SKIP
    ...     for block, nblock in blocks:      # (g, N, 3) world positions and world normals, frames in order
    ...         w.write(block, normals=nblock)
    >>> w.notes                                # doctest: +SKIP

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
