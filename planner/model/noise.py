"""Seeded 3D value noise fixed to space: the truth's roughness and the surface's albedo.

Owner: model. One lattice function, seeded random corner values blended trilinearly with a smooth
(quintic) fade; octaves sum it at halving wavelengths. Because it is a function of the site-frame
position only, the same surface point gets the same value from every view, which is what lets
features match across images (the renderer's albedo) and what keeps the truth deterministic
(its roughness). Band-limiting to a pixel footprint (``fbm(..., footprint_m=...)``) fades out
octaves finer than about two footprints, so a distant view shows the filtered surface instead
of aliasing it.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Lattice cells per table side: the table (65**3 float32, 1.1 MB) stays in cache, and each
#: octave turns the lattice by its own random rotation, so the 64-cell period never lines up
#: between octaves or with the site axes.
_N = 64
_S = _N + 1


@lru_cache(maxsize=64)
def _lattice(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(flat value table in [-1, 1], rotation (3, 3), offset (3,)) of one seeded field."""
    rng = np.random.default_rng(np.uint64(seed & 0xFFFFFFFFFFFF) + np.uint64(0x5EED))
    core = rng.uniform(-1.0, 1.0, (_N, _N, _N)).astype(np.float32)
    table = np.pad(core, ((0, 1), (0, 1), (0, 1)), mode="wrap")  # corner +1 never wraps
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.diag(r))
    return table.ravel(), rotation, rng.uniform(0.0, _N, 3)


def value_noise(points: np.ndarray, seed: int = 0) -> np.ndarray:
    """Value noise of unit lattice spacing at ``points``, in [-1, 1].

    Parameters
    ----------
    points : (N, 3) float
        Positions in lattice units (site-frame metres divided by the wavelength).
    seed : int
        Selects an independent field (its own table, rotation and offset).

    Returns
    -------
    (N,) float32
    """
    table, rotation, offset = _lattice(int(seed))
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    r = rotation.astype(np.float32)
    # column by column, not ``p @ r``: a threaded BLAS call on an (N, 3) array is many times
    # slower than three multiply-adds on a loaded machine
    q = [p[:, 0] * r[0, j] + p[:, 1] * r[1, j] + p[:, 2] * r[2, j] + np.float32(offset[j])
         for j in range(3)]
    idx = np.zeros(p.shape[0], dtype=np.int32)
    fade = []
    for j, stride in enumerate((_S * _S, _S, 1)):
        base = np.floor(q[j])
        f = q[j] - base
        idx += (base.astype(np.int32) & (_N - 1)) * np.int32(stride)
        # quintic fade: continuous first and second derivatives, so shaded roughness is smooth
        fade.append(f * f * f * (f * (f * np.float32(6) - np.float32(15)) + np.float32(10)))
    fx, fy, fz = fade
    c = [table.take(idx + o) for o in (0, 1, _S, _S + 1, _S * _S, _S * _S + 1, _S * _S + _S,
                                        _S * _S + _S + 1)]
    l0 = c[0] + fz * (c[1] - c[0])
    l1 = c[2] + fz * (c[3] - c[2])
    l2 = c[4] + fz * (c[5] - c[4])
    l3 = c[6] + fz * (c[7] - c[6])
    p0 = l0 + fy * (l1 - l0)
    p1 = l2 + fy * (l3 - l2)
    return p0 + fx * (p1 - p0)


def fbm(points_m: np.ndarray, wavelength_m: float, octaves: int, *, seed: int = 0,
        gain: float = 0.5, footprint_m: np.ndarray | None = None) -> np.ndarray:
    """Fractal sum of value noise: octave ``k`` has wavelength ``wavelength_m / 2**k``.

    Parameters
    ----------
    points_m : (N, 3) float
        Site-frame positions, metres.
    wavelength_m : float
        Wavelength of the coarsest octave, metres.
    octaves : int
        Number of octaves (>= 1).
    seed : int
        Field seed; each octave uses its own derived seed.
    gain : float
        Amplitude ratio of one octave to the one before it.
    footprint_m : (N,) float, optional
        Size of the pixel at each point, metres: octaves with wavelengths below two footprints
        are faded out (fully gone at one footprint), and not evaluated where they are zero.

    Returns
    -------
    (N,) float32, normalised so the sum of octave amplitudes is 1 (values in [-1, 1]).
    """
    if octaves < 1 or not wavelength_m > 0:
        raise ValueError(f"fbm needs octaves >= 1 and wavelength_m > 0, got {octaves}, "
                         f"{wavelength_m}")
    p = np.asarray(points_m, dtype=np.float32).reshape(-1, 3)
    out = np.zeros(p.shape[0], dtype=np.float32)
    amp, total = 1.0, 0.0
    log_fp = None if footprint_m is None else np.log2(
        np.maximum(np.asarray(footprint_m, dtype=np.float32), np.float32(1e-9)))
    for k in range(octaves):
        lam = wavelength_m / 2.0 ** k
        if footprint_m is None:
            out += np.float32(amp) * value_noise(p * np.float32(1.0 / lam), seed * 7919 + k)
        else:
            # weight 1 for lam >= 2 footprints, 0 for lam <= 1 footprint, linear in log2 between
            assert log_fp is not None
            w = np.clip(np.float32(np.log2(lam)) - log_fp, 0.0, 1.0)
            live = np.nonzero(w > 0)[0]
            if live.size == p.shape[0]:
                out += np.float32(amp) * w * value_noise(p * np.float32(1.0 / lam), seed * 7919 + k)
            elif live.size:
                out[live] += np.float32(amp) * w[live] * value_noise(
                    p[live] * np.float32(1.0 / lam), seed * 7919 + k)
        total += amp
        amp *= gain
    return out / np.float32(total)
