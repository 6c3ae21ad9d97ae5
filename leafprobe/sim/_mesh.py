"""Mesh building blocks of the plant generator: leaf blades, tubes, surfaces of revolution.

Every function returns plain arrays (``vertices (V, 3) float64`` metres, ``faces (F, 3) int64``)
in the frame stated in its docstring; the generator in :mod:`leafprobe.sim.plants` assembles them.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "star_blade",
    "tube",
    "revolve",
    "frame_from_normal",
    "max_circumradius",
]


def star_blade(
    outline: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    *,
    rings: int,
    sectors: int,
    height: Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]],
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """A leaf blade meshed as a star around its centre (vertex 0), in the leaf's local frame.

    Parameters
    ----------
    outline : callable
        ``R(theta)`` (metres) of the margin seen from the centre, for ``theta`` (radians) in
        [0, 2 pi): the blade must be star-shaped around its centre.
    rings, sectors : int
        Number of concentric rings and of angular sectors.
    height : callable
        ``h(x, y)`` (metres), the blade's deformation along local +z; it should have a zero
        gradient at the centre so that the centre normal is +z.

    Returns
    -------
    vertices : (V, 3) float64 ndarray
        Local frame: the blade lies near the x-y plane, its upper side towards +z.
    faces : (F, 3) int64 ndarray
        Counter-clockwise seen from +z, so face normals point out of the upper side.
    uv : (V, 2) float64 ndarray
        Flat local coordinates (metres) of each vertex, for texturing.
    """
    theta = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)
    radius = outline(theta)
    frac = np.arange(1, rings + 1) / rings
    xy = [np.zeros((1, 2))]
    for f in frac:
        xy.append(np.stack([f * radius * np.cos(theta), f * radius * np.sin(theta)], axis=1))
    uv = np.concatenate(xy)
    z = height(uv[:, 0], uv[:, 1])
    z = z - z[0]
    vertices = np.column_stack([uv, z])
    faces = []
    s = np.arange(sectors)
    s1 = (s + 1) % sectors
    # centre fan
    faces.append(np.stack([np.zeros(sectors, dtype=np.int64), 1 + s, 1 + s1], axis=1))
    for k in range(rings - 1):
        a = 1 + k * sectors
        b = 1 + (k + 1) * sectors
        faces.append(np.stack([a + s, b + s, b + s1], axis=1))
        faces.append(np.stack([a + s, b + s1, a + s1], axis=1))
    return vertices, np.concatenate(faces).astype(np.int64), uv


def frame_from_normal(normal: NDArray[np.float64], x_hint: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation (3, 3) whose columns are the local x, y, z axes: z = ``normal``, x near ``x_hint``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    x = np.asarray(x_hint, dtype=float) - np.dot(x_hint, n) * n
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(n, x)
    return np.column_stack([x, y, n])


def tube(path: NDArray[np.float64], radius: NDArray[np.float64] | float, *, sides: int = 8,
         cap_start: bool = False, cap_end: bool = True) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """A tube (outward normals) along a polyline, world frame, metres.

    Parameters
    ----------
    path : (N, 3) float ndarray
        Centre line, N >= 2.
    radius : float or (N,) float ndarray
        Tube radius at each path point, metres.
    sides : int
        Polygon sides of the cross-section.
    cap_start, cap_end : bool
        Close the tube with a fan at its first / last point.
    """
    path = np.asarray(path, dtype=float)
    n = len(path)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    tang = np.gradient(path, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    # parallel-transport frame
    ref = np.array([0.0, 0.0, 1.0]) if abs(tang[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(tang[0], ref)
    u /= np.linalg.norm(u)
    us = []
    for i in range(n):
        u = u - np.dot(u, tang[i]) * tang[i]
        u /= np.linalg.norm(u)
        us.append(u)
    us = np.array(us)
    vs = np.cross(tang, us)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = (np.cos(ang)[None, :, None] * us[:, None, :] + np.sin(ang)[None, :, None] * vs[:, None, :])
    verts = path[:, None, :] + r[:, None, None] * ring
    vertices = verts.reshape(-1, 3)
    s = np.arange(sides)
    s1 = (s + 1) % sides
    faces = []
    for i in range(n - 1):
        a, b = i * sides, (i + 1) * sides
        faces.append(np.stack([a + s, a + s1, b + s1], axis=1))
        faces.append(np.stack([a + s, b + s1, b + s], axis=1))
    vlist = [vertices]
    nv = len(vertices)
    if cap_start:
        vlist.append(path[:1])
        c = nv
        nv += 1
        faces.append(np.stack([np.full(sides, c), s1, s], axis=1))
    if cap_end:
        vlist.append(path[-1:])
        c = nv
        nv += 1
        a = (n - 1) * sides
        faces.append(np.stack([np.full(sides, c), a + s, a + s1], axis=1))
    return np.concatenate(vlist), np.concatenate(faces).astype(np.int64)


def revolve(profile: NDArray[np.float64], *, center: tuple[float, float], sectors: int = 64
            ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Surface of revolution about the vertical axis through ``center`` (x, y), world frame.

    Parameters
    ----------
    profile : (N, 2) float ndarray
        ``(r, z)`` points in metres, in order along the profile.
    """
    profile = np.asarray(profile, dtype=float)
    ang = np.linspace(0, 2 * np.pi, sectors, endpoint=False)
    r = profile[:, 0][:, None]
    x = center[0] + r * np.cos(ang)[None, :]
    y = center[1] + r * np.sin(ang)[None, :]
    z = np.broadcast_to(profile[:, 1][:, None], x.shape)
    vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    s = np.arange(sectors)
    s1 = (s + 1) % sectors
    faces = []
    for i in range(len(profile) - 1):
        a, b = i * sectors, (i + 1) * sectors
        faces.append(np.stack([a + s, a + s1, b + s1], axis=1))
        faces.append(np.stack([a + s, b + s1, b + s], axis=1))
    return vertices, np.concatenate(faces).astype(np.int64)


def max_circumradius(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> float:
    """Upper bound (metres) of the distance from any point of a triangle to its nearest vertex.

    For a triangle that distance is at most its circumradius when acute, half its longest edge
    otherwise; both are at most ``longest edge / sqrt(3)``, which is returned (over all faces).
    Two meshes whose vertex sets are farther apart than the sum of their bounds cannot intersect.
    """
    tri = vertices[faces]
    e = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
    return float(e.max() / np.sqrt(3.0)) if len(e) else 0.0
