"""Shared by the scripts that tests/blender_client.py runs inside Blender (Blender's own Python, which has no
numpy): the arguments after ``--``, a minimal .npy reader and writer (little-endian float32, C order), an
empty scene and an OBJ import that keeps the file's coordinates."""

import ast
import struct
import sys


def args():
    """The script's arguments: those after ``--`` on Blender's command line."""
    argv = sys.argv
    return argv[argv.index("--") + 1:] if "--" in argv else []


def read_npy(path):
    """(shape, flat list of floats) of a little-endian float32 C-order .npy file (format 1.0 or 2.0)."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:6] != b"\x93NUMPY":
        raise ValueError(f"{path}: not an .npy file")
    major = data[6]
    if major == 1:
        (hlen,), start = struct.unpack("<H", data[8:10]), 10
    else:
        (hlen,), start = struct.unpack("<I", data[8:12]), 12
    header = ast.literal_eval(data[start:start + hlen].decode("latin1"))
    if header["descr"] != "<f4" or header["fortran_order"]:
        raise ValueError(f"{path}: want little-endian float32 in C order, got {header}")
    shape = tuple(header["shape"])
    count = 1
    for n in shape:
        count *= n
    body = data[start + hlen:]
    return shape, list(struct.unpack("<%df" % count, body[:4 * count]))


def write_npy(path, shape, values):
    """Write ``values`` (a flat sequence of floats) as a little-endian float32 C-order .npy of ``shape``."""
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': %r, }" % (tuple(shape),)
    pad = 64 - (10 + len(header) + 1) % 64
    header = (header + " " * pad + "\n").encode("latin1")
    with open(path, "wb") as f:
        f.write(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header)
        f.write(struct.pack("<%df" % len(values), *values))


def empty_scene(bpy):
    """Remove the factory start-up's objects (cube, camera, light) and their meshes."""
    for ob in list(bpy.data.objects):
        bpy.data.objects.remove(ob, do_unlink=True)
    for me in list(bpy.data.meshes):
        bpy.data.meshes.remove(me)


def import_obj(bpy, path):
    """Import the OBJ at ``path`` with Blender 3.4's importer (``wm.obj_import``) as one mesh object whose
    coordinates are the file's own: forward +Y and up +Z are Blender's own axes, so no conversion (the
    importer's defaults, forward -Z and up Y, would rotate the file's Y-up into Blender's Z-up). The object
    is made active and selected; its world matrix must be the identity. Returns the object."""
    bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z", global_scale=1.0, clamp_size=0.0,
                          validate_meshes=False)
    obs = [ob for ob in bpy.context.scene.objects if ob.type == "MESH"]
    if len(obs) != 1:
        raise RuntimeError(f"{path}: imported {len(obs)} mesh objects, want 1")
    ob = obs[0]
    for i in range(4):
        for j in range(4):
            if ob.matrix_world[i][j] != (1.0 if i == j else 0.0):
                raise RuntimeError(f"{path}: the imported object's matrix is not the identity: {ob.matrix_world}")
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    return ob


def mesh_coords(mesh):
    """The mesh's vertex coordinates, flat (x0, y0, z0, x1, ...)."""
    co = [0.0] * (3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    return co
