"""Test shapes for the cage generator (trimesh primitives): limbs, spikes, handles, holes, components, points.

Each function returns ``(vertices (V,3), faces (T,3) or None)``. The primitives
are concatenated, not united: they overlap, as in a triangle soup.
"""

import numpy as np
import trimesh


def _join(*meshes):
    return trimesh.util.concatenate(meshes)


def _rod(a, b, radius, sections=24):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return trimesh.creation.cylinder(radius=radius, segment=[a, b], sections=sections)


def sphere():
    s = trimesh.creation.icosphere(4)
    return np.asarray(s.vertices), np.asarray(s.faces)


def torus():
    t = trimesh.creation.torus(1.0, 0.35, major_sections=64, minor_sections=32)
    return np.asarray(t.vertices), np.asarray(t.faces)


def limbs(subdivisions=4, sections=32):
    """A body with four limbs and a head, each a separate closed primitive, overlapping."""
    body = trimesh.creation.icosphere(subdivisions, radius=1.0)
    parts = [body, trimesh.creation.icosphere(subdivisions, radius=0.45).apply_translation([0, 0, 1.35])]
    for x, y in [(0.5, 0.5), (0.5, -0.5), (-0.5, 0.5), (-0.5, -0.5)]:
        parts.append(_rod([x * 0.9, y * 0.9, -0.3], [x * 2.4, y * 2.4, -2.0], 0.14, sections))
    m = _join(*parts)
    return np.asarray(m.vertices), np.asarray(m.faces)


def spikes():
    """A box with a cone on each face and on each corner direction: the spiky case."""
    parts = [trimesh.creation.box(extents=[1, 1, 1])]
    dirs = [np.array(d, float) for d in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1),
                                         (1, 1, 1), (-1, 1, 1), (1, -1, 1), (1, 1, -1)]]
    for d in dirs:
        d /= np.linalg.norm(d)
        cone = trimesh.creation.cone(radius=0.12, height=0.7, sections=24)
        align = trimesh.geometry.align_vectors([0, 0, 1], d)
        cone.apply_transform(align)
        cone.apply_translation(d * 0.35)
        parts.append(cone)
    m = _join(*parts)
    return np.asarray(m.vertices), np.asarray(m.faces)


def mug():
    """A cup with a handle: genus 1 from the handle (a cylinder and a torus that overlap)."""
    cup = trimesh.creation.cylinder(radius=0.5, height=1.2, sections=48)
    handle = trimesh.creation.torus(0.35, 0.08, major_sections=48, minor_sections=16)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([0.72, 0, 0])
    m = _join(cup, handle)
    return np.asarray(m.vertices), np.asarray(m.faces)


def holes():
    """A sphere with three holes of different sizes: an open mesh."""
    s = trimesh.creation.icosphere(4)
    c = s.triangles_center
    keep = np.ones(len(s.faces), bool)
    for d, r in [((1, 0, 0), 0.35), ((0, 1, 0), 0.2), ((0, 0, -1), 0.08)]:
        keep &= np.linalg.norm(c - np.array(d, float), axis=1) > r
    return np.asarray(s.vertices), np.asarray(s.faces[keep])


def two_components():
    a = trimesh.creation.icosphere(3, radius=1.0)
    b = trimesh.creation.box(extents=[1.2, 0.8, 1.0]).apply_translation([3.0, 0.5, 0])
    m = _join(a, b)
    return np.asarray(m.vertices), np.asarray(m.faces)


def soup():
    """The mug as a triangle soup: no vertex shared, the faces shuffled."""
    v, f = mug()
    sv = v[f].reshape(-1, 3)
    sf = np.arange(len(sv)).reshape(-1, 3)
    return sv, sf[np.random.default_rng(1).permutation(len(sf))]


def points():
    """A point set: 4,000 points on a bean-shaped surface (no faces)."""
    rng = np.random.default_rng(7)
    p = rng.normal(size=(4000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p *= [1.6, 0.9, 0.7]
    p[:, 2] += 0.3 * np.cos(p[:, 0] * 2)
    return p, None


SYNTHETIC = {"sphere": sphere, "torus": torus, "limbs": limbs, "spikes": spikes, "mug": mug, "holes": holes,
             "two_components": two_components, "soup": soup, "points": points}
