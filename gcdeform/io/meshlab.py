"""Every other format pymeshlab reads (3DS, DAE, WRL, X3D, CTM, ...)."""

import numpy as np

from ._common import Mesh


def read_pymeshlab(path):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(path)
    m = ms.current_mesh()
    vertices = np.asarray(m.vertex_matrix(), dtype=np.float64)
    faces = np.asarray(m.face_matrix(), dtype=np.int64).reshape(-1, 3)
    colors = uv = None
    if m.has_vertex_color():
        colors = np.asarray(m.vertex_color_matrix(), dtype=np.float64)
    if m.has_vertex_tex_coord():
        uv = np.asarray(m.vertex_tex_coord_matrix(), dtype=np.float64)
    return Mesh(vertices, faces, uv=uv, colors=colors)
