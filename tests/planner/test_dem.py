"""Tests for planner.dem: GeoTIFF heightfields to site-frame pit models."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile
from numpy.testing import assert_allclose

from planner.dem import read_geotiff
from planner.patches import LABELS, PatchParams, make_patches
from planner.terrain import DemPrior, build_pit_model

SCALE, TIE = 33550, 33922


def _write(path, height, pixel_m=(1.0, 1.0), tags=True, nodata=None):
    extratags = []
    if tags:
        extratags += [(SCALE, "d", 3, (pixel_m[0], pixel_m[1], 0.0), True),
                      (TIE, "d", 6, (0.0, 0.0, 0.0, 500_000.0, 4_760_000.0, 0.0), True)]
    if nodata is not None:
        extratags.append((42113, "s", 0, str(nodata), True))
    tifffile.imwrite(path, np.asarray(height, np.float32), extratags=extratags)
    return path


def _pit(n=61, pixel=1.0, radius=10.0, depth=15.0, level=1500.0, centre=None):
    x = (np.arange(n) + 0.5) * pixel
    gx, gy = np.meshgrid(x, x)
    cx, cy = centre if centre is not None else (n * pixel / 2, n * pixel / 2)
    return np.where(np.hypot(gx - cx, gy - cy) < radius, level - depth, level)


def test_geotiff_round_trip(tmp_path):
    """Heights, pixel scale and tie point come back as written."""
    h = np.arange(30, dtype=float).reshape(5, 6)
    dem = read_geotiff(_write(tmp_path / "a.tif", h, pixel_m=(2.0, 3.0)))
    assert_allclose(dem.height_m, h)
    assert dem.pixel_m == (2.0, 3.0)
    assert dem.tiepoint_m == (500_000.0, 4_760_000.0)


def test_dem_pit_model_in_the_site_frame(tmp_path):
    """A 10 m radius, 15 m deep pit: level at z = 0, depth 15, rim round the lowest cells."""
    model = build_pit_model(DemPrior(_write(tmp_path / "pit.tif", _pit())))
    assert model.mesh.is_watertight and model.mesh.is_winding_consistent
    assert model.mesh.volume > 0
    assert model.rim_z_m == 0.0 and model.depth_m == pytest.approx(15.0)
    r = np.hypot(*model.rim_xy_m.T)
    assert np.all((r > 9.4) & (r < 11.6))  # one pixel of wall slope round the 10 m edge
    assert_allclose(model.mesh.bounds[1, 2], 0.0, atol=1e-9)
    assert model.surround_radius_m == pytest.approx(30.0)


def test_dem_patches_face_the_axis(tmp_path):
    """Patches on a DEM pit: the wall faces the axis, the floor faces up."""
    model = build_pit_model(DemPrior(_write(tmp_path / "pit.tif", _pit())))
    p = make_patches(model, PatchParams(size_m=3.0))
    wall, floor = p.label == LABELS.index("wall"), p.label == LABELS.index("floor")
    assert wall.sum() > 50 and floor.sum() > 10
    radial = np.einsum("ij,ij->i", p.normal[wall, :2], p.centre_m[wall, :2])
    assert np.all(radial < 0)
    assert_allclose(p.normal[floor, 2], 1.0, atol=1e-6)


def test_explicit_centre_and_block_averaging(tmp_path):
    """An off-centre pit found from centre_xy_m; a big DEM is averaged to max_cells."""
    h = _pit(n=120, pixel=0.5, radius=6.0, depth=8.0, centre=(20.0, 25.0))
    model = build_pit_model(DemPrior(_write(tmp_path / "big.tif", h, pixel_m=(0.5, 0.5)),
                                     centre_xy_m=(20.0, 25.0), max_cells=3600))
    assert len(model.mesh.vertices) < 4000
    assert model.depth_m == pytest.approx(8.0, abs=0.5)
    r = np.hypot(*model.rim_xy_m.T)
    assert np.all((r > 5.0) & (r < 7.5))


@pytest.mark.parametrize("case, message", [
    ("missing", "DEM file not found"),
    ("notags", "no ModelPixelScale tag"),
    ("degrees", "looks like degrees"),
    ("flat", "no pit at the site origin"),
    ("nodata", "no-data cells inside the pit"),
])
def test_bad_dems_are_rejected_naming_the_file(tmp_path, case, message):
    """Each bad DEM raises a ValueError that names the file and says what is wrong."""
    path = tmp_path / f"{case}.tif"
    if case == "notags":
        _write(path, _pit(), tags=False)
    elif case == "degrees":
        _write(path, _pit(), pixel_m=(1e-5, 1e-5))
    elif case == "flat":
        _write(path, np.full((20, 20), 100.0))
    elif case == "nodata":
        h = _pit()
        h[30, 33] = -9999.0
        _write(path, h, nodata=-9999)
    with pytest.raises(ValueError, match=rf"{case}\.tif: .*{message}"):
        build_pit_model(DemPrior(path, centre_xy_m=(30.5, 30.5) if case == "nodata" else None))
