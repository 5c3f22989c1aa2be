"""Solid (3D) procedural noise for the photo renderer's textures, fully vectorised.

A texture keyed to the 3D position of a surface point looks the same from
every camera, as real surface colour does, which is what multi-view stereo and
SIFT matching need. Value noise on a hashed integer lattice (no random stream,
no tiling), summed over octaves; each octave is turned by its own fixed
rotation so the lattice axes never line up into a visible grid.

Band limiting: an octave whose wavelength is under a few pixels would alias
(it would flicker between views), so :func:`fbm` fades each octave out by the
pixel footprint at the point, like a mip-map.
"""

from __future__ import annotations

import numpy as np

# Odd 32-bit constants for the lattice hash (any large odd numbers with mixed bits will do).
_PRIME_X = np.uint32(0x8DA6B343)
_PRIME_Y = np.uint32(0xD8163841)
_PRIME_Z = np.uint32(0xCB1AB31F)
_MIX = np.uint32(0x5BD1E995)


def _rotations(count: int) -> np.ndarray:
    """Fixed rotations (count, 3, 3), the same in every run (a seeded QR of Gaussian matrices)."""
    rng = np.random.default_rng(20221865)
    q, r = np.linalg.qr(rng.normal(size=(count, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


_OCTAVE_ROTATIONS = _rotations(16)


def _mix(h: np.ndarray) -> np.ndarray:
    """Scramble uint32 hashes in place (one multiply-xorshift round) and map their top 24 bits to [-1, 1)."""
    h ^= h >> np.uint32(16)
    h *= _MIX
    h ^= h >> np.uint32(15)
    h *= _MIX
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(2.0 / 16777216.0) - np.float32(1.0)


def lattice_hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, salt: int) -> np.ndarray:
    """Values in [-1, 1) for integer lattice points (any equal shapes of int64); the same point gives the same value."""
    h = (ix.astype(np.uint32) * _PRIME_X) ^ (iy.astype(np.uint32) * _PRIME_Y) ^ (iz.astype(np.uint32) * _PRIME_Z)
    h ^= np.uint32(salt & 0xFFFFFFFF)
    return _mix(h)


def value_noise(points: np.ndarray, salt: int = 0) -> np.ndarray:
    """Smooth noise (N,) float32 in about [-1, 1] at points (N, 3) float32 in lattice units (feature size about 1)."""
    base = np.floor(points)
    frac = points - base
    weight = frac * frac * (np.float32(3.0) - np.float32(2.0) * frac)  # smoothstep: no creases at cell faces
    # Hash of a corner = xor of per-axis products, so the 8 corners share 6 products.
    cells = base.astype(np.int32).view(np.uint32)  # wraps negatives, as the hash wants
    hx = (cells[:, 0] * _PRIME_X, (cells[:, 0] + np.uint32(1)) * _PRIME_X)
    hy = (cells[:, 1] * _PRIME_Y, (cells[:, 1] + np.uint32(1)) * _PRIME_Y)
    hz0 = cells[:, 2] * _PRIME_Z ^ np.uint32(salt & 0xFFFFFFFF)
    hz = (hz0, (cells[:, 2] + np.uint32(1)) * _PRIME_Z ^ np.uint32(salt & 0xFFFFFFFF))
    wx, wy, wz = weight[:, 0], weight[:, 1], weight[:, 2]
    result = np.zeros(len(points), dtype=np.float32)
    for dx in (0, 1):
        fx = wx if dx else np.float32(1.0) - wx
        for dy in (0, 1):
            fxy = fx * (wy if dy else np.float32(1.0) - wy)
            hxy = hx[dx] ^ hy[dy]
            for dz in (0, 1):
                result += fxy * (wz if dz else np.float32(1.0) - wz) * _mix(hxy ^ hz[dz])
    return result


def value_noise_2d(points: np.ndarray, salt: int = 0) -> np.ndarray:
    """Smooth noise (N,) float32 in about [-1, 1] at points (N, 2) in lattice units: half the work of 3D, for planes."""
    base = np.floor(points)
    frac = points - base
    weight = frac * frac * (np.float32(3.0) - np.float32(2.0) * frac)
    cells = base.astype(np.int32).view(np.uint32)
    hx = (cells[:, 0] * _PRIME_X, (cells[:, 0] + np.uint32(1)) * _PRIME_X)
    salted = np.uint32(salt & 0xFFFFFFFF)
    hy = (cells[:, 1] * _PRIME_Y ^ salted, (cells[:, 1] + np.uint32(1)) * _PRIME_Y ^ salted)
    wx, wy = weight[:, 0], weight[:, 1]
    result = np.zeros(len(points), dtype=np.float32)
    for dx in (0, 1):
        fx = wx if dx else np.float32(1.0) - wx
        for dy in (0, 1):
            result += fx * (wy if dy else np.float32(1.0) - wy) * _mix(hx[dx] ^ hy[dy])
    return result


def band_fade(wavelength: float, footprint: np.ndarray | None) -> np.ndarray | float:
    """Weight (N,) of an octave of ``wavelength`` m where a pixel covers ``footprint`` m: 1 above 4 px, 0 under 2 px."""
    if footprint is None:
        return 1.0
    return np.clip(wavelength / np.maximum(footprint, 1e-12) * 0.5 - 1.0, 0.0, 1.0).astype(np.float32)


def fbm(points: np.ndarray, wavelength: float, octaves: int, salt: int = 0, gain: float = 0.55,
        footprint: np.ndarray | None = None) -> np.ndarray:
    """Fractal noise (N,) float32 in about [-1, 1]: ``octaves`` octaves from ``wavelength`` m down, each half the last.

    Parameters
    ----------
    points : (N, 3) metres, or (N, 2) surface coordinates of a plane or cylinder (2D noise, half the cost)
    wavelength : feature size of the coarsest octave, m
    octaves : how many octaves
    salt : picks an independent pattern
    gain : amplitude ratio of successive octaves
    footprint : (N,) metres a pixel covers at each point, or None (no band limit); an
        octave is only evaluated where it is not faded out
    """
    points = np.asarray(points, dtype=np.float32)
    total = np.zeros(len(points), dtype=np.float32)
    # Normalised over all octaves, evaluated or not: the coarse octaves keep their contrast in every view.
    norm = sum(gain ** octave for octave in range(octaves))
    amplitude = 1.0
    for octave in range(octaves):
        scale = wavelength / 2.0 ** octave
        fade = band_fade(scale, footprint)
        rows = None
        if footprint is not None:
            rows = np.flatnonzero(fade > 0)
            if len(rows) == 0:
                break  # finer octaves fade out too
        p = points if rows is None or len(rows) == len(points) else points[rows]
        # (N, d) @ (d, d) column by column: numpy's matmul is slow for a 3-wide inner dimension.
        dims = p.shape[1]
        m = (_OCTAVE_ROTATIONS[octave % len(_OCTAVE_ROTATIONS)] / scale).astype(np.float32)
        if dims == 2:  # a planar rotation by the angle of the 3D one's first column
            angle = np.arctan2(m[1, 0], m[0, 0])
            m = (np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]) / scale).astype(np.float32)
        rotated = np.empty_like(p)
        for k in range(dims):
            rotated[:, k] = sum(p[:, j] * m[k, j] for j in range(dims))
        noise_fn = value_noise_2d if dims == 2 else value_noise
        noise = noise_fn(rotated, salt + 7919 * octave) * np.float32(amplitude)
        if rows is None:
            total += noise
        elif len(rows) == len(points):
            total += noise * fade
        else:
            total[rows] += noise * fade[rows]
        amplitude *= gain
    # Value noise sums have a standard deviation well under their range: scale to about [-1, 1].
    return total * np.float32(1.8 / norm)


def ridges(points: np.ndarray, wavelength: float, salt: int = 0, footprint: np.ndarray | None = None) -> np.ndarray:
    """Thin vein-like lines (N,) in [0, 1] (1 on a line): where two-octave noise crosses zero."""
    n = fbm(points, wavelength, 2, salt, gain=0.4)
    # The line's width grows with the footprint so it never gets thinner than about a pixel.
    width = 0.08 if footprint is None else np.maximum(0.08, 0.6 * footprint / wavelength)
    return np.clip(1.0 - np.abs(n) / width, 0.0, 1.0) * band_fade(0.5 * wavelength, footprint)
