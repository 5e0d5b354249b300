"""How bright a surface point looks: albedo texture, reflectance law, sensor.

- **Albedo** (:func:`albedo_at`): the truth's mean albedo times ``exp(contrast * noise)``, with
  the noise a fractal sum fixed to the site-frame position (:func:`planner.model.noise.fbm`) and
  band-limited to each pixel's footprint, so every view sees the same surface and none aliases.
- **Reflectance** (:func:`reflectance`), as the radiance factor I/F over the albedo:

  - ``lunar_lambert`` (Moon, airless regolith): McEwen's lunar-Lambert law
    ``2 L mu0 / (mu0 + mu) + (1 - L) mu0``, a Lommel-Seeliger term (single scattering, the
    law regolith follows; L = 1) blended with Lambert; it equals 1 at normal incidence and
    emission. A small ``ambient`` stands in for light scattered into shadows from lit rock.
  - ``lambert`` (Mars, Earth): ``mu0`` from the sun plus a sky term ``sky * (1 + n_z) / 2``,
    the irradiance of a uniform sky on a surface tilted away from the zenith, which lights
    shadows too.

- **Sensor** (:func:`expose`): auto-exposure puts a high percentile of the lit pixels at a set
  share of full well; shot noise (Poisson, its Gaussian limit above 100 electrons), read
  noise, an sRGB-like gamma, 8-bit quantisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner.model.noise import fbm

#: Spread of one octave of :func:`planner.model.noise.value_noise` (measured over 10^6 points).
VALUE_NOISE_STD = 0.40
#: Albedo values are kept in this range whatever the texture does.
ALBEDO_RANGE = (0.01, 0.95)


@dataclass(frozen=True)
class AlbedoTexture:
    """The albedo texture of a truth (see :class:`planner.model.truth.Truth`).

    Parameters
    ----------
    albedo : float
        Mean albedo.
    contrast : float
        Relative spread (the standard deviation of log albedo).
    scale_m : float
        Wavelength of the coarsest octave, metres.
    finest_m : float
        Wavelength of the finest octave, metres (below any pixel footprint used).
    gain : float
        Amplitude ratio between octaves (0.85: rock and regolith stay textured at small
        scales, as blocks, fractures and clasts keep them down to centimetres).
    seed : int
    """

    albedo: float = 0.12
    contrast: float = 0.35
    scale_m: float = 4.0
    finest_m: float = 0.005
    gain: float = 0.85
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.albedo < 1:
            raise ValueError(f"AlbedoTexture.albedo must be in (0, 1), got {self.albedo}")
        if not 0 < self.finest_m < self.scale_m:
            raise ValueError(f"AlbedoTexture: need 0 < finest_m < scale_m, got {self.finest_m}, "
                             f"{self.scale_m}")

    @property
    def octaves(self) -> int:
        return int(np.ceil(np.log2(self.scale_m / self.finest_m))) + 1


def albedo_at(texture: AlbedoTexture, points_m: np.ndarray,
              footprint_m: np.ndarray | None = None) -> np.ndarray:
    """Albedo (N,) float32 at site-frame points, band-limited to ``footprint_m`` (N,) metres."""
    n = fbm(points_m, texture.scale_m, texture.octaves, seed=texture.seed, gain=texture.gain,
            footprint_m=footprint_m)
    # fbm divides by the sum of the octave amplitudes; rescale so that the unfiltered texture
    # has unit spread (independent octaves add in quadrature; one octave's spread is about
    # VALUE_NOISE_STD), then log-normal: the albedo stays positive whatever the contrast
    amps = texture.gain ** np.arange(texture.octaves)
    z = n * np.float32(amps.sum() / np.sqrt(np.sum(amps ** 2)) / VALUE_NOISE_STD)
    a = texture.albedo * np.exp(np.float32(texture.contrast) * z)
    return np.clip(a, *ALBEDO_RANGE).astype(np.float32)


@dataclass(frozen=True)
class PhotometryParams:
    """The reflectance law of a body.

    Parameters
    ----------
    law : "lunar_lambert" or "lambert"
    limb_l : float
        Lunar-Lambert L (1 = pure Lommel-Seeliger, 0 = Lambert).
    sky : float
        Lambert law: sky irradiance relative to the direct sun on a surface facing it.
    ambient : float
        Light reaching every point (scattered from lit surfaces), relative to the direct sun.
    """

    law: Literal["lunar_lambert", "lambert"] = "lunar_lambert"
    limb_l: float = 0.9
    sky: float = 0.0
    ambient: float = 0.01

    def __post_init__(self) -> None:
        if self.law not in ("lunar_lambert", "lambert"):
            raise ValueError(f"PhotometryParams.law must be 'lunar_lambert' or 'lambert', got "
                             f"{self.law!r}")
        if not 0 <= self.limb_l <= 1:
            raise ValueError(f"PhotometryParams.limb_l must be in [0, 1], got {self.limb_l}")
        if self.sky < 0 or self.ambient < 0:
            raise ValueError(f"PhotometryParams: sky and ambient must be >= 0, got {self.sky}, "
                             f"{self.ambient}")

    @classmethod
    def for_body(cls, body: str) -> PhotometryParams:
        """Moon: lunar-Lambert; Mars: Lambert under a dusty sky; Earth: Lambert, clear sky."""
        if body == "moon":
            return cls("lunar_lambert", limb_l=0.9, sky=0.0, ambient=0.01)
        if body == "mars":
            return cls("lambert", limb_l=0.0, sky=0.3, ambient=0.02)
        if body == "earth":
            return cls("lambert", limb_l=0.0, sky=0.15, ambient=0.02)
        raise ValueError(f"PhotometryParams.for_body: unknown body {body!r}; expected moon, "
                         "mars or earth")


def reflectance(params: PhotometryParams, mu0: np.ndarray, mu: np.ndarray, lit: np.ndarray,
                normal_z: np.ndarray) -> np.ndarray:
    """Radiance factor over albedo (N,) for the sun at cosine ``mu0`` and the view at ``mu``.

    Parameters
    ----------
    mu0 : (N,) float
        Cosine of the incidence angle (sun to normal); clipped at 0.
    mu : (N,) float
        Cosine of the emission angle (camera to normal); clipped at 0.
    lit : (N,) bool
        The point sees the sun (no shadow ray hit).
    normal_z : (N,) float
        Up component of the normal (the sky term's view of the sky).
    """
    mu0 = np.clip(mu0, 0.0, 1.0)
    mu = np.clip(mu, 0.0, 1.0)
    if params.law == "lunar_lambert":
        with np.errstate(divide="ignore", invalid="ignore"):
            ls = np.where(mu0 + mu > 0, 2.0 * mu0 / (mu0 + mu), 0.0)
        direct = params.limb_l * ls + (1.0 - params.limb_l) * mu0
    else:
        direct = mu0
    sky = params.sky * 0.5 * (1.0 + np.clip(normal_z, -1.0, 1.0))
    return np.where(lit, direct, 0.0) + sky + params.ambient


@dataclass(frozen=True)
class SensorParams:
    """Exposure and noise of the camera.

    Parameters
    ----------
    full_well_e : float
        Electrons at saturation.
    read_noise_e : float
        Read noise, electrons RMS.
    auto_percentile : float
        Auto-exposure meters this percentile of the scene's radiance ...
    auto_level : float
        ... and puts it at this share of full well.
    exposure : float or None
        Fixed electrons per unit radiance factor instead of auto-exposure.
    gamma : float
        Output encoding exponent (1 / 2.2 like sRGB).
    """

    full_well_e: float = 20000.0
    read_noise_e: float = 8.0
    auto_percentile: float = 99.0
    auto_level: float = 0.8
    exposure: float | None = None
    gamma: float = 1.0 / 2.2

    def __post_init__(self) -> None:
        if not (self.full_well_e > 0 and self.read_noise_e >= 0):
            raise ValueError("SensorParams: full_well_e > 0 and read_noise_e >= 0 needed, got "
                             f"{self.full_well_e}, {self.read_noise_e}")
        if not (0 < self.auto_percentile <= 100 and 0 < self.auto_level <= 1):
            raise ValueError("SensorParams: auto_percentile in (0, 100] and auto_level in (0, 1] "
                             f"needed, got {self.auto_percentile}, {self.auto_level}")
        if self.exposure is not None and not self.exposure > 0:
            raise ValueError(f"SensorParams.exposure must be > 0 or None, got {self.exposure}")


def expose(radiance: np.ndarray, valid: np.ndarray, sensor: SensorParams,
           rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """8-bit image of a radiance-factor image, and the exposure used (electrons per unit).

    Parameters
    ----------
    radiance : (H, W) float
        Radiance factor I/F per pixel (0 where the ray left the scene).
    valid : (H, W) bool
        Pixels that saw the scene (metered by auto-exposure).
    """
    if sensor.exposure is not None:
        gain = sensor.exposure
    else:
        seen = radiance[valid]
        level = float(np.percentile(seen, sensor.auto_percentile)) if seen.size else 0.0
        gain = sensor.auto_level * sensor.full_well_e / max(level, 1e-6)
    mean = np.clip(radiance.astype(np.float32) * np.float32(gain), 0.0, 4.0 * sensor.full_well_e)
    # shot noise: Poisson where counts are low, its Gaussian limit elsewhere (the same to
    # well under a percent above 100 electrons, and several times faster); read noise is
    # Gaussian, so above 100 electrons shot plus read noise is one Gaussian of variance
    # mean + read**2: one draw per pixel instead of two
    z = rng.standard_normal(mean.shape, dtype=np.float32)
    read = np.float32(sensor.read_noise_e)
    electrons = mean + np.sqrt(mean + read * read) * z
    low = mean < 100.0
    electrons[low] = rng.poisson(mean[low]).astype(np.float32) + read * z[low]
    signal = np.clip(electrons / sensor.full_well_e, 0.0, 1.0)
    out = np.round(255.0 * signal ** sensor.gamma)
    return out.astype(np.uint8), float(gain)
