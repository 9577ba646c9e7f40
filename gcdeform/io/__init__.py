"""Files: meshes, cages and point sets in many formats, atomic writes.

One module per format family, each a reader and a writer of plain arrays (the
bind file has a package of its own, :mod:`gcdeform.bindfile`):

=================  ============================================================
module             what it reads and writes
=================  ============================================================
``mesh``           :func:`read_mesh`, :func:`read_cage`, :func:`write_mesh`: the
                   format by extension, and the rules every format follows
``obj``            Wavefront OBJ (gcdeform's own parser)
``off``            OFF / COFF / NOFF (own parser)
``ply``            PLY (through plyfile), with colour, UV and quality names mapped
``points``         XYZ text and ``.npy`` point arrays
``npy``            the ``.npy`` format read by parts: a header checked, then the data in place
                   (point sets here, a bind ``.npz``'s members in :mod:`gcdeform.bindfile`)
``stl_gltf``       STL and glTF/GLB, through trimesh
``gltf``           glTF 2.0 scenes (``.glb``, ``.gltf``) through pygltflib, written back into a copy;
                   morph-target animations written streamed, and read as poses
``meshlab``        everything else pymeshlab reads
``usd``            USD point caches (``.usdc``, ``.usda``, ``.usd``, through usd-core, the ``usd``
                   extra): :class:`~gcdeform.io.usd.UsdCacheWriter` writes an animation block by
                   block, :func:`~gcdeform.io.usd.read_usd_animation` reads a prim's poses in world space
``polygon2d``      2D cage files: polygon text/CSV, (V,2) ``.npy``, OBJ ``l`` lines
``cache``          PC2 and MDD point caches, written frame block by frame block, read mapped
``usd``            USD stages of a mesh animation (time-sampled points) through usd-core, both ways
``atomic``         :func:`atomic_write`: a temporary name, then a rename; output batches
                   committed together (every writer's: meshes, reports, bind files)
=================  ============================================================

*Why own OBJ and OFF readers.* gcdeform must keep the file's positions, in the
file's order and number, because cage face indices (``exit_faces``) and bound
rows refer to them. trimesh triangulates quads in another order ("all first
halves, then all second halves", which renumbers cage faces), and splits or
silently re-assigns positions at UV seams; no library tested both keeps the
file's positions and reports UV seams. PLY has a complete, well-kept parser in
plyfile, which reads mixed binary polygon files correctly and writes float64
bit-exactly; gcdeform only maps its property names.
"""

from ..errors import BindFileError, MeshIOError
from .atomic import atomic_write
from .mesh import (
                   READ_FORMATS,
                   TRIANGULATION_RULE,
                   WRITE_FORMATS,
                   CageInfo,
                   Corners,
                   Mesh,
                   read_cage,
                   read_cage_stack,
                   read_mesh,
                   triangulate,
                   write_mesh,
)
from .polygon2d import is_polygon_cage_file, read_polygon_cage

__all__ = [
    "BindFileError", "MeshIOError", "atomic_write", "READ_FORMATS", "TRIANGULATION_RULE", "WRITE_FORMATS",
    "CageInfo", "Corners", "Mesh", "read_cage", "read_cage_stack", "read_mesh", "triangulate", "write_mesh",
    "is_polygon_cage_file", "read_polygon_cage",
]
