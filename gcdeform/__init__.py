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
    "green_coordinates": "coordinates",
    "green_coordinates_3d": "green3d",
    "PointsOnCageError": "cage",
    "CageGeometry": "green3d",
    "green_coordinates_2d": "green2d",
    "polygon_edges": "green2d",
    "jacobian_2d": "green2d",
    "CageGeometry2D": "green2d",
    "deform": "deformation",
    "scale_factors": "deformation",
    "green_gradients_3d": "jacobian",
    "jacobians": "jacobian",
    "distortion": "jacobian",
    "edge_normals_2d": "deformation",
    "CageError": "cage",
    "unit_cube": "cage",
    "face_normals": "cage",
    "mean_value_coordinates": "mvc",
    "mvc_gradients": "mvc",
    "mvc_jacobians": "mvc",
    "MVCGeometry": "mvc",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'gcdeform' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
