"""Inside Blender: animate a cage through given poses and export it with Blender's own exporter.

Arguments (after ``--``): CAGE.obj POSES.npy OUT FRAME_START FPS OPTIONS_JSON

- imports CAGE.obj without axis conversion (_common.import_obj);
- POSES.npy is (K, V, 3) float32: scene frame FRAME_START + k shows poses[k]. Done with relative
  shape keys: a basis "Basis" of all zeros (the object's own mesh then has zero coordinates) and
  one key "pose_k" per pose whose value is keyed 1 at frame FRAME_START + k and 0 at the others, with
  constant interpolation, so the evaluated positions are 0 + 1 * (poses[k] - 0) = poses[k] exactly;
- scene frame range FRAME_START .. FRAME_START + K - 1, scene fps FPS;
- exports OUT by its extension: ``.pc2`` with ``bpy.ops.export_shape.pc2`` (add-on io_export_pc2) and
  ``rot_x90=False`` (its default True rotates to Y-up), ``world_space=False``, ``apply_modifiers=True``,
  ``range_start``/``range_end`` the scene's range, ``sampling='1'``; ``.mdd`` with
  ``bpy.ops.export_shape.mdd`` (add-on io_shape_mdd), ``fps=FPS``, ``frame_start``/``frame_end`` the
  scene's range, ``use_rest_frame=False``;
- OPTIONS_JSON, a JSON object, names exporter options that replace those (e.g. ``{"rot_x90": true}``).
"""

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common  # noqa: E402
import addon_utils  # noqa: E402
import bpy  # noqa: E402


def main():
    cage_path, poses_path, out_path, frame_start, fps, options = _common.args()
    options = json.loads(options)
    frame_start, fps = int(frame_start), int(fps)
    (k, v, three), flat = _common.read_npy(poses_path)
    assert three == 3

    _common.empty_scene(bpy)
    ob = _common.import_obj(bpy, cage_path)
    if len(ob.data.vertices) != v:
        raise RuntimeError(f"{cage_path} has {len(ob.data.vertices)} vertices, the poses {v}")

    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = frame_start, frame_start + k - 1
    scene.render.fps, scene.render.fps_base = fps, 1.0

    basis = ob.shape_key_add(name="Basis", from_mix=False)
    basis.data.foreach_set("co", [0.0] * (3 * v))
    ob.data.shape_keys.use_relative = True
    for i in range(k):
        key = ob.shape_key_add(name=f"pose_{i}", from_mix=False)
        key.data.foreach_set("co", flat[3 * v * i:3 * v * (i + 1)])
        key.slider_min, key.slider_max = 0.0, 1.0
        for j in range(k):
            key.value = 1.0 if i == j else 0.0
            key.keyframe_insert("value", frame=frame_start + j)
    ob.data.update()
    for fc in ob.data.shape_keys.animation_data.action.fcurves:
        for kp in fc.keyframe_points:
            kp.interpolation = "CONSTANT"

    ext = os.path.splitext(out_path)[1].lower()
    if ext == ".pc2":
        addon_utils.enable("io_export_pc2", default_set=True, handle_error=None)
        kwargs = dict(rot_x90=False, world_space=False, apply_modifiers=True, range_start=scene.frame_start,
                      range_end=scene.frame_end, sampling="1")
        result = bpy.ops.export_shape.pc2(filepath=out_path, **{**kwargs, **options})
    elif ext == ".mdd":
        addon_utils.enable("io_shape_mdd", default_set=True, handle_error=None)
        kwargs = dict(fps=float(fps), frame_start=scene.frame_start, frame_end=scene.frame_end,
                      use_rest_frame=False)
        result = bpy.ops.export_shape.mdd(filepath=out_path, **{**kwargs, **options})
    else:
        raise ValueError(f"{out_path}: want .pc2 or .mdd")
    if result != {"FINISHED"} or not os.path.isfile(out_path):
        raise RuntimeError(f"export of {out_path} gave {result}")
    print(f"export_cage_animation: {k} poses of {v} vertices to {out_path}")


main()
