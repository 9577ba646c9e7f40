"""gcdeform: shape-preserving cage deformation with Green Coordinates.

Lipman, Levin, Cohen-Or, "Green Coordinates", SIGGRAPH 2008.

>>> import numpy as np, gcdeform
>>> v, f = gcdeform.unit_cube()
>>> x = np.array([[0.25, 0.5, 0.75]])
>>> phi, psi = gcdeform.green_coordinates(x, v, f)
>>> y = gcdeform.deform(phi, psi, v, 3.0 * v, f)   # a uniform scale of the cage
>>> bool(np.allclose(y, 3.0 * x))
True

Names are imported lazily, so ``import gcdeform`` (and the CLI's ``--help``)
stays fast and compiles nothing.
"""

__version__ = "0.1.0"

_EXPORTS = {
    # the math: arrays in, arrays out
    "green_coordinates": "coordinates",
    "bind_points": "coordinates",
    "green_coordinates_3d": "green3d",
    "CageGeometry": "green3d",
    "green_coordinates_2d": "green2d",
    "polygon_edges": "green2d",
    "jacobian_2d": "green2d",
    "CageGeometry2D": "green2d",
    "green_gradients_3d": "jacobian",
    "mean_value_coordinates": "mvc",
    "mvc_gradients": "mvc",
    "mvc_jacobians": "mvc",
    "MVCGeometry": "mvc",
    "deform": "deformation",
    "scale_factors": "deformation",
    "edge_normals_2d": "deformation",
    "jacobians": "jacobian",
    "distortion": "metrics",
    "split_cage": "polygons",
    "unit_cube": "cage",
    "face_normals": "cage",
    # the pipeline: files in, result objects out
    "bind_file": "pipeline",
    "apply_files": "pipeline",
    "deform_files": "pipeline",
    "report_files": "pipeline",
    "check_files": "pipeline",
    "compare_files": "pipeline",
    "info_file": "pipeline",
    "cage_file": "pipeline",
    "repair_file": "pipeline",
    "repair_cage": "cagerepair",
    "generate_cage": "cagegen",
    # errors
    "GcdeformError": "errors",
    "CageError": "errors",
    "PoseError": "errors",
    "MeshIOError": "errors",
    "BindFileError": "errors",
    "OptionError": "errors",
    "PointsOnCageError": "errors",
    "PointsOutsideCageError": "errors",
}

__all__ = sorted(_EXPORTS)


_SUBMODULES = ("analysis", "cage", "cagegen", "cagerepair", "cli", "constants", "coordinates", "deformation",
               "errors", "exterior", "io", "jacobian", "kernels", "metrics", "pipeline", "polygons", "poses")


def __getattr__(name):
    import importlib

    if name in _SUBMODULES:  # gcdeform.io, gcdeform.pipeline, ... without an explicit import
        return importlib.import_module(f".{name}", __name__)
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'gcdeform' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
