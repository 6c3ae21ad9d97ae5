"""Compiled (numba) per-pixel kernels of the renderer: mesh shading, floor, sensor noise.

Array layouts: images are (H, W[, 3]) C-contiguous; colours float32 in [0, 1] (display values);
textures are square power-of-two float32 arrays in [0, 1].
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["shade_mesh", "shade_floor", "to_uint8", "block_rays"]

_PART_LEAF = 1
_PART_STEM = 2
_PART_POT = 3
_PART_SOIL = 4
_PART_FLOOR = 5


@nb.njit(cache=True, inline="always")
def _bilinear(tex, s, t):
    m = tex.shape[0] - 1
    s0 = math.floor(s)
    t0 = math.floor(t)
    fs = s - s0
    ft = t - t0
    i0 = int(s0) & m
    j0 = int(t0) & m
    i1 = (i0 + 1) & m
    j1 = (j0 + 1) & m
    return ((tex[i0, j0] * (1 - ft) + tex[i0, j1] * ft) * (1 - fs)
            + (tex[i1, j0] * (1 - ft) + tex[i1, j1] * ft) * fs)


@nb.njit(cache=True, inline="always")
def _nearest(tex, s, t):
    m = tex.shape[0] - 1
    return tex[int(math.floor(s)) & m, int(math.floor(t)) & m]


@nb.njit(cache=True, nogil=True)
def shade_mesh(rgb, part_img, leaf_img, depth_img, ys, xs, prim, bu, bv, tfar, dirs, centre,
               vnormals, faces, vuv, face_part, face_leaf, leaf_offset, leaf_colour, leaf_tex,
               floor_tex, light, ambient, pilea, leaf_tex_scale, stem_colour):
    """Shade ray hits on the mesh and write colour, part, leaf id and depth per pixel."""
    n = ys.shape[0]
    for k in range(n):
        f = prim[k]
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        w1 = bu[k]
        w2 = bv[k]
        w0 = 1.0 - w1 - w2
        nx = vnormals[a, 0] * w0 + vnormals[b, 0] * w1 + vnormals[c, 0] * w2
        ny = vnormals[a, 1] * w0 + vnormals[b, 1] * w1 + vnormals[c, 1] * w2
        nz = vnormals[a, 2] * w0 + vnormals[b, 2] * w1 + vnormals[c, 2] * w2
        nn = math.sqrt(nx * nx + ny * ny + nz * nz) + 1e-12
        nx /= nn
        ny /= nn
        nz /= nn
        dx = dirs[k, 0]
        dy = dirs[k, 1]
        dz = dirs[k, 2]
        dn = nx * dx + ny * dy + nz * dz
        back = dn > 0
        if back:
            nx, ny, nz, dn = -nx, -ny, -nz, -dn
        dl = math.sqrt(dx * dx + dy * dy + dz * dz)
        lam = nx * light[0] + ny * light[1] + nz * light[2]
        if lam < 0:
            lam = 0.0
        shade = ambient + 0.75 * lam + 0.15 * (-dn / dl)
        t = tfar[k]
        px = centre[0] + t * dx
        py = centre[1] + t * dy
        pz = centre[2] + t * dz
        p = face_part[f]
        r = 0.0
        g = 0.0
        bl = 0.0
        if p == _PART_LEAF:
            lid = face_leaf[f]
            u = vuv[a, 0] * w0 + vuv[b, 0] * w1 + vuv[c, 0] * w2
            v = vuv[a, 1] * w0 + vuv[b, 1] * w1 + vuv[c, 1] * w2
            s = (u + leaf_offset[lid, 0]) * leaf_tex_scale
            q = (v + leaf_offset[lid, 1]) * leaf_tex_scale
            tex = _bilinear(leaf_tex, s, q)
            tex2 = _bilinear(leaf_tex, q * 0.23 + 97.0, s * 0.23 + 31.0)
            rad = math.sqrt(u * u + v * v)
            if pilea:
                th = math.atan2(v, u)
                kv = 11.0
                ph = th * (kv / (2 * math.pi))
                arc = abs(ph - round(ph)) * (2 * math.pi / kv) * rad
                vein = math.exp(-(arc / 0.0006) ** 2) if rad > 0.003 else 0.0
            else:
                mid = math.exp(-(v / 0.0005) ** 2)
                lat = (u - 0.9 * abs(v)) / 0.007
                lat = abs(lat - round(lat)) * 0.007
                lv = math.exp(-(lat / 0.0004) ** 2) if abs(v) > 0.001 else 0.0
                vein = max(mid, lv)
            cr = leaf_colour[lid, 0]
            cg = leaf_colour[lid, 1]
            cb = leaf_colour[lid, 2]
            if back:
                cr = cr * 0.8 + 0.08
                cg = cg * 0.8 + 0.08
                cb = cb * 0.8 + 0.08
            mod = (0.55 + 0.6 * tex + 0.35 * (tex2 - 0.5)) * (1.0 + 0.35 * vein)
            if back:  # the blade is translucent: light from above shines through the underside
                trans = -(nx * light[0] + ny * light[1] + nz * light[2])
                if trans > 0:
                    mod *= 1.0 + 0.6 * trans / shade
            r = cr * mod
            g = cg * mod
            bl = cb * mod
            leaf_img[ys[k], xs[k]] = lid
        elif p == _PART_STEM:
            tex = _nearest(leaf_tex, (px + pz) * 9000.0, (py - pz) * 9000.0)
            m = 0.8 + 0.4 * tex
            r = stem_colour[0] * m
            g = stem_colour[1] * m
            bl = stem_colour[2] * m
        elif p == _PART_POT:
            tex = _nearest(floor_tex, px * 5000.0 + pz * 3000.0, py * 5000.0)
            m = 0.85 + 0.3 * tex
            r = 0.15 * m
            g = 0.15 * m
            bl = 0.16 * m
        else:  # soil
            tex = _nearest(floor_tex, px * 12000.0, py * 12000.0)
            m = 0.4 + 1.2 * tex
            r = 0.13 * m
            g = 0.09 * m
            bl = 0.065 * m
        y = ys[k]
        x = xs[k]
        rgb[y, x, 0] = r * shade
        rgb[y, x, 1] = g * shade
        rgb[y, x, 2] = bl * shade
        part_img[y, x] = p
        depth_img[y, x] = t


@nb.njit(cache=True, nogil=True)
def shade_floor(rgb, part_img, depth_img, xn, yn, rt, centre, floor_z, plant_xy, half, floor_tex,
                tex_scale, light_level, shadow):
    """Intersect the free pixels' rays with the floor square and shade it (``shadow``: (n, n)
    light factor over the square, index [x, y])."""
    H, W = part_img.shape
    m = floor_tex.shape[0] - 1
    ns = shadow.shape[0]
    sscale = ns / (2.0 * half)
    for y in range(H):
        for x in range(W):
            if part_img[y, x] != 0:
                continue
            a = xn[y, x]
            b = yn[y, x]
            dz = a * rt[2, 0] + b * rt[2, 1] + rt[2, 2]
            if dz > -1e-6:
                continue
            t = (floor_z - centre[2]) / dz
            ex = centre[0] - plant_xy[0] + t * (a * rt[0, 0] + b * rt[0, 1] + rt[0, 2])
            ey = centre[1] - plant_xy[1] + t * (a * rt[1, 0] + b * rt[1, 1] + rt[1, 2])
            if abs(ex) >= half or abs(ey) >= half:
                continue
            tex = floor_tex[int(math.floor(ex * tex_scale)) & m, int(math.floor(ey * tex_scale)) & m]
            r2 = (ex * ex + ey * ey) * (1.0 / 0.35**2)
            si = min(max(int((ex + half) * sscale), 0), ns - 1)
            sj = min(max(int((ey + half) * sscale), 0), ns - 1)
            g = light_level * (0.7 + 0.6 * tex) / (1.0 + r2) * shadow[si, sj]
            rgb[y, x, 0] = g
            rgb[y, x, 1] = g
            rgb[y, x, 2] = g * 1.04
            part_img[y, x] = _PART_FLOOR
            depth_img[y, x] = t


@nb.njit(cache=True, nogil=True)
def to_uint8(rgb, sigma, seed):
    """Colours in [0, 1] to 8-bit, with optional zero-mean noise of standard deviation ``sigma``
    grey levels.

    The noise is triangular (sum of two uniforms, close enough to Gaussian for a sensor) and
    counter-based: one 64-bit hash per pixel of (``seed``, pixel index) feeds its three channels,
    so it is reproducible and cheap.
    """
    H, W, C = rgb.shape
    out = np.empty((H, W, C), dtype=np.uint8)
    scale = sigma * math.sqrt(6.0)  # u1 + u2 - 1 with u ~ U(0, 1) has variance 1/6
    golden = np.uint64(0x9E3779B97F4A7C15)
    base = np.uint64(seed) * golden
    for y in range(H):
        for x in range(W):
            h = base + np.uint64(y * W + x) * golden
            h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            h = h ^ (h >> np.uint64(31))
            for c in range(C):
                v = rgb[y, x, c] * 255.0 + 0.5
                if sigma > 0:
                    a = np.int64(h & np.uint64(1023))
                    h = h >> np.uint64(10)
                    b = np.int64(h & np.uint64(1023))
                    h = h >> np.uint64(10)
                    v += (float(a + b) * (1.0 / 1024.0) - 1.0 + 1.0 / 1024.0) * scale
                if v < 0:
                    v = 0.0
                elif v > 255:
                    v = 255.0
                out[y, x, c] = np.uint8(v)
    return out


@nb.njit(cache=True, nogil=True)
def block_rays(blocks, x0, y0, block, W, H, xn, yn, rt):
    """Pixels and world ray directions of every pixel in the marked blocks.

    ``blocks[i, j]`` covers pixels ``x0 + block * j ...`` and ``y0 + block * i ...`` (clipped to
    the image). Directions are ``rt @ (xn, yn, 1)`` (unnormalised; unit depth).
    """
    nby, nbx = blocks.shape
    n = 0
    for i in range(nby):
        for j in range(nbx):
            if blocks[i, j]:
                h = min(block, H - (y0 + block * i))
                w = min(block, W - (x0 + block * j))
                if h > 0 and w > 0:
                    n += h * w
    ys = np.empty(n, dtype=np.int64)
    xs = np.empty(n, dtype=np.int64)
    dirs = np.empty((n, 3), dtype=np.float32)
    k = 0
    for i in range(nby):
        for j in range(nbx):
            if not blocks[i, j]:
                continue
            for dy in range(block):
                y = y0 + block * i + dy
                if y >= H:
                    break
                for dx in range(block):
                    x = x0 + block * j + dx
                    if x >= W:
                        break
                    a = xn[y, x]
                    b = yn[y, x]
                    ys[k] = y
                    xs[k] = x
                    dirs[k, 0] = a * rt[0, 0] + b * rt[0, 1] + rt[0, 2]
                    dirs[k, 1] = a * rt[1, 0] + b * rt[1, 1] + rt[1, 2]
                    dirs[k, 2] = a * rt[2, 0] + b * rt[2, 1] + rt[2, 2]
                    k += 1
    return ys, xs, dirs
