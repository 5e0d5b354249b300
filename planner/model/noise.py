"""Seeded 3D value noise fixed to space: the truth's roughness and the surface's albedo.

One lattice function, seeded random corner values blended trilinearly with a smooth
(quintic) fade; octaves sum it at halving wavelengths. Because it is a function of the site-frame
position only, the same surface point gets the same value from every view, which is what lets
features match across images (the renderer's albedo) and what keeps the truth deterministic
(its roughness). Band-limiting to a pixel footprint (``fbm(..., footprint_m=...)``) fades out
octaves finer than about two footprints, so a distant view shows the filtered surface instead
of aliasing it.
"""

from __future__ import annotations

from functools import lru_cache

import numba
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
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    out = np.zeros(p.shape[0], dtype=np.float32)
    _fbm_kernel(p, _octave_fields((int(seed),)), np.ones(1, np.float32), np.ones(1, np.float32),
                np.zeros(1, np.float32), np.zeros(0, np.float32), out)
    return out


def _octave_fields(seeds: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tables (K, S**3), rotations (K, 3, 3) and offsets (K, 3), float32, of K seeded fields."""
    return _stacked_fields(seeds)


@lru_cache(maxsize=8)
def _stacked_fields(seeds: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    fields = [_lattice(s) for s in seeds]
    return (np.stack([f[0] for f in fields]),
            np.stack([f[1] for f in fields]).astype(np.float32),
            np.stack([f[2] for f in fields]).astype(np.float32))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fbm_kernel(p: np.ndarray, fields: tuple[np.ndarray, np.ndarray, np.ndarray],
                scale: np.ndarray, amp: np.ndarray, log2_lam: np.ndarray,
                log2_fp: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover (compiled)
    """Adds ``sum_k amp_k w_k noise_k(p * scale_k)`` to ``out``, point by point, in float32.

    The arithmetic is the one :func:`value_noise` always did, in the same order and precision
    (rotate, offset, floor, quintic fade, trilinear blend), fused over all octaves, so no
    temporary arrays are made. ``w_k`` is the footprint weight ``clip(log2_lam_k - log2_fp, 0,
    1)``, or 1 when ``log2_fp`` is empty; octaves of weight 0 are skipped.
    """
    tables, rot, off = fields
    n_oct = scale.shape[0]
    use_fp = log2_fp.shape[0] > 0
    s1 = np.int32(_S)
    s2 = np.int32(_S * _S)
    mask = np.int32(_N - 1)
    six, fifteen, ten = np.float32(6.0), np.float32(15.0), np.float32(10.0)
    zero, one = np.float32(0.0), np.float32(1.0)
    for i in range(p.shape[0]):
        acc = zero
        for k in range(n_oct):
            w = one
            if use_fp:
                w = log2_lam[k] - log2_fp[i]
                if w <= zero:
                    continue
                if w > one:
                    w = one
            x0 = p[i, 0] * scale[k]
            x1 = p[i, 1] * scale[k]
            x2 = p[i, 2] * scale[k]
            idx = np.int32(0)
            fx = zero
            fy = zero
            fz = zero
            for j in range(3):
                q = x0 * rot[k, 0, j] + x1 * rot[k, 1, j] + x2 * rot[k, 2, j] + off[k, j]
                base = np.floor(q)
                f = q - base
                fade = f * f * f * (f * (f * six - fifteen) + ten)
                if j == 0:
                    idx += (np.int32(base) & mask) * s2
                    fx = fade
                elif j == 1:
                    idx += (np.int32(base) & mask) * s1
                    fy = fade
                else:
                    idx += np.int32(base) & mask
                    fz = fade
            t = tables[k]
            c0 = t[idx]
            c1 = t[idx + 1]
            c2 = t[idx + s1]
            c3 = t[idx + s1 + 1]
            c4 = t[idx + s2]
            c5 = t[idx + s2 + 1]
            c6 = t[idx + s2 + s1]
            c7 = t[idx + s2 + s1 + 1]
            l0 = c0 + fz * (c1 - c0)
            l1 = c2 + fz * (c3 - c2)
            l2 = c4 + fz * (c5 - c4)
            l3 = c6 + fz * (c7 - c6)
            p0 = l0 + fy * (l1 - l0)
            p1 = l2 + fy * (l3 - l2)
            acc += amp[k] * w * (p0 + fx * (p1 - p0))
        out[i] += acc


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
    p = np.ascontiguousarray(np.asarray(points_m, dtype=np.float32).reshape(-1, 3))
    lam = wavelength_m / 2.0 ** np.arange(octaves)
    amps = gain ** np.arange(octaves)
    if footprint_m is None:
        log2_fp = np.zeros(0, np.float32)
    else:
        log2_fp = np.log2(np.maximum(np.asarray(footprint_m, dtype=np.float32).reshape(-1),
                                     np.float32(1e-9)))
        if log2_fp.shape[0] != p.shape[0]:
            raise ValueError(f"fbm: {log2_fp.shape[0]} footprints for {p.shape[0]} points")
    out = np.zeros(p.shape[0], dtype=np.float32)
    # weight 1 for lam >= 2 footprints, 0 for lam <= 1 footprint, linear in log2 between
    _fbm_kernel(p, _octave_fields(tuple(int(seed) * 7919 + k for k in range(octaves))),
                (1.0 / lam).astype(np.float32), amps.astype(np.float32),
                np.log2(lam).astype(np.float32), log2_fp, out)
    return out / np.float32(amps.sum())
