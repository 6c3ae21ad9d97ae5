"""Hand-made carved-like clouds for the segmentation unit tests (no simulator needed).

A flat leaf seen from a camera ring at elevation theta carves into a bicone: its two shells sit at
+-(a - rho) tan(theta) from the mid-plane (a = half-width, rho = distance from the leaf centre).
:func:`carved_plant` builds a vertical stem tube plus elliptic leaves thickened that way, sampled
at about one point per ``spacing_m`` squared, with the true leaf centres and normals.
"""

from __future__ import annotations

import numpy as np


def _frame(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    x = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.95 else np.cross(n, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return x, np.cross(n, x), n


def carved_leaf(center, normal, a, b, *, theta_deg=10.0, spacing_m=0.001, rng):
    """Points (M, 3) on both shells of a carved elliptic leaf of half-axes a, b (metres)."""
    x, y, n = _frame(normal)
    area = np.pi * a * b
    m = int(2 * area / spacing_m**2)
    r = np.sqrt(rng.random(m))
    phi = rng.random(m) * 2 * np.pi
    u, v = a * r * np.cos(phi), b * r * np.sin(phi)
    h = (1.0 - r) * min(a, b) * np.tan(np.radians(theta_deg))
    side = np.where(rng.random(m) < 0.5, 1.0, -1.0)
    pts = center + u[:, None] * x + v[:, None] * y + (side * h)[:, None] * n
    return pts + rng.normal(0, spacing_m * 0.2, pts.shape)


def stem(base, top, radius, *, spacing_m=0.001, rng):
    base, top = np.asarray(base, float), np.asarray(top, float)
    axis = top - base
    length = np.linalg.norm(axis)
    x, y, n = _frame(axis)
    m = int(2 * np.pi * radius * length / spacing_m**2)
    t = rng.random(m) * length
    phi = rng.random(m) * 2 * np.pi
    pts = base + t[:, None] * n + radius * (np.cos(phi)[:, None] * x + np.sin(phi)[:, None] * y)
    return pts + rng.normal(0, spacing_m * 0.2, pts.shape)


def carved_plant(n_leaves=6, *, seed=0, spacing_m=0.001, stem_radius=0.002):
    """(points (N, 3), labels (N,) 0 stem / 1 leaf, instance (N,), leaves [(centre, normal, area)])."""
    rng = np.random.default_rng(seed)
    base = np.array([0.0, 0.0, -0.30])
    height = 0.12
    parts, labels, inst, leaves = [stem(base, base + [0, 0, height], stem_radius, spacing_m=spacing_m, rng=rng)], [], [], []
    labels.append(np.zeros(len(parts[0]), int))
    inst.append(np.full(len(parts[0]), -1))
    for i in range(n_leaves):
        az = np.radians(137.5 * i)
        z = base[2] + 0.02 + height * 0.8 * i / max(1, n_leaves - 1)
        a, b = 0.025 + 0.01 * rng.random(), 0.015 + 0.005 * rng.random()
        dist = 0.008 + a
        c = base + [dist * np.cos(az), dist * np.sin(az), z - base[2]]
        tilt = np.radians(rng.uniform(10, 40))
        normal = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        # long axis radial: build the leaf so its a-axis points away from the stem
        x, y, n = _frame(normal)
        radial = np.array([np.cos(az), np.sin(az), 0.0])
        radial -= radial.dot(n) * n
        radial /= np.linalg.norm(radial)
        pts = carved_leaf(np.zeros(3), [0, 0, 1], a, b, spacing_m=spacing_m, rng=rng)
        R = np.column_stack([radial, np.cross(n, radial), n])
        pts = c + pts @ R.T
        # a petiole from the stem to the leaf base
        pet_start = base + [0, 0, z - base[2] - 0.004]
        pet_end = c - a * radial
        pet = stem(pet_start, pet_end, 0.0012, spacing_m=spacing_m, rng=rng)
        parts += [pts, pet]
        labels += [np.ones(len(pts), int), np.zeros(len(pet), int)]
        inst += [np.full(len(pts), i), np.full(len(pet), -1)]
        leaves.append((c, normal, np.pi * a * b))
    return np.concatenate(parts), np.concatenate(labels), np.concatenate(inst), leaves
