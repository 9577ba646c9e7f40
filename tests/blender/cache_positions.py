"""Inside Blender: the positions that the Mesh Cache modifier gives a mesh, frame by frame.

Arguments (after ``--``): MESH.obj CACHE FORMAT OUT.npy REST.npy FRAMES SETTINGS_JSON

- imports MESH.obj without axis conversion (_common.import_obj) and writes its vertex coordinates as
  imported, (N, 3), to REST.npy (the caller checks them against the file's: vertex order and coordinates);
- adds a Mesh Cache modifier reading CACHE, ``cache_format`` FORMAT ('PC2' or 'MDD'), with the settings of
  tests/blender_client.EXACT (or those SETTINGS_JSON names, a JSON object of modifier properties);
- for each frame of FRAMES (comma-separated numbers; a fraction sets the subframe) sets the scene's frame and
  reads the evaluated mesh's vertex positions, written to OUT.npy as (len(FRAMES), N, 3) float32.
"""

import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common  # noqa: E402
import bpy  # noqa: E402


def main():
    mesh_path, cache_path, fmt, out_path, rest_path, frames, settings = _common.args()
    frames = [float(f) for f in frames.split(",") if f]
    settings = json.loads(settings)

    _common.empty_scene(bpy)
    ob = _common.import_obj(bpy, mesh_path)
    n = len(ob.data.vertices)
    _common.write_npy(rest_path, (n, 3), _common.mesh_coords(ob.data))

    mod = ob.modifiers.new("MeshCache", "MESH_CACHE")
    mod.cache_format = fmt
    mod.filepath = os.path.abspath(cache_path)
    for name, value in settings.items():
        setattr(mod, name, set(value) if name == "flip_axis" else value)

    scene = bpy.context.scene
    out = []
    for f in frames:
        whole = math.floor(f)
        scene.frame_set(int(whole), subframe=f - whole)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        ob_eval = ob.evaluated_get(depsgraph)
        me = ob_eval.to_mesh()
        if len(me.vertices) != n:
            raise RuntimeError(f"evaluated mesh has {len(me.vertices)} vertices, want {n}")
        out.extend(_common.mesh_coords(me))
        ob_eval.to_mesh_clear()
    _common.write_npy(out_path, (len(frames), n, 3), out)
    print(f"cache_positions: {len(frames)} frames of {n} vertices from {cache_path} ({fmt})")


main()
