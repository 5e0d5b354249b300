"""Tests for planner.mesh_file: a user's mesh file loaded, checked and mended as a pit prior."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose

from planner.mesh_file import MeshPrior, _fix_winding, load_mesh_prior
from planner.terrain import CylinderPrior, build_pit_model


@pytest.fixture(scope="module")
def cylinder():
    return build_pit_model(CylinderPrior(radius_m=10.0, depth_m=20.0, mesh_step_m=1.0))


@pytest.mark.parametrize("ext", ["ply", "stl", "obj", "glb"])
def test_mesh_file_round_trip(tmp_path, cylinder, ext):
    """An exported cylinder loads back as the same pit: rim radius, depth, closed solid."""
    path = tmp_path / f"pit.{ext}"
    cylinder.mesh.export(path)
    model = build_pit_model(MeshPrior(path))
    assert model.mesh.is_watertight and model.mesh.volume > 0
    assert_allclose(np.hypot(*model.rim_xy_m.T), 10.0, rtol=0.02)
    assert_allclose([model.rim_z_m, model.depth_m], [0.0, 20.0], atol=1e-6)
    assert model.has_floor and model.surround_radius_m == pytest.approx(30.0)


def test_mesh_file_scale_offset_and_inside_out(tmp_path, cylinder):
    """scale and offset_m apply; an inside-out file is flipped so normals leave the rock."""
    inside_out = cylinder.mesh.copy()
    inside_out.invert()
    path = tmp_path / "flipped.ply"
    inside_out.export(path)
    model = build_pit_model(MeshPrior(path, scale=2.0, offset_m=(0.0, 0.0, 5.0)))
    assert model.mesh.volume > 0
    assert_allclose([model.rim_z_m, model.depth_m], [5.0, 40.0], atol=1e-6)
    assert_allclose(np.hypot(*model.rim_xy_m.T), 20.0, rtol=0.02)


def test_mesh_with_some_faces_wound_the_wrong_way_is_mended(tmp_path, cylinder):
    """A file with a scattering of flipped faces loads as the same pit, consistently wound,
    normals out of the rock; a surface that cannot be oriented is refused, naming the file."""
    mesh = cylinder.mesh.copy()
    rng = np.random.default_rng(3)
    bad = rng.choice(len(mesh.faces), size=len(mesh.faces) // 10, replace=False)
    faces = mesh.faces.copy()
    faces[bad] = faces[bad][:, ::-1]
    scrambled = trimesh.Trimesh(mesh.vertices, faces, process=False)
    assert not scrambled.is_winding_consistent
    path = tmp_path / "scrambled.ply"
    scrambled.export(path)
    model = build_pit_model(MeshPrior(path))
    assert model.mesh.is_winding_consistent and model.mesh.volume > 0
    assert_allclose(np.hypot(*model.rim_xy_m.T), 10.0, rtol=0.02)
    assert_allclose([model.rim_z_m, model.depth_m], [0.0, 20.0], atol=1e-6)
    # a Moebius strip has no consistent winding at all
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ring = [(30 + w * np.cos(a / 2)) * np.array([np.cos(a), np.sin(a), 0])
            + np.array([0, 0, w * np.sin(a / 2)]) for a in t for w in (-3.0, 3.0)]
    tri = []
    for i in range(40):
        j = (i + 1) % 40
        a, b = 2 * i, 2 * i + 1
        c, d = (2 * j, 2 * j + 1) if j else (1, 0)  # the half twist joins the ends crossed
        tri += [(a, c, b), (b, c, d)]
    strip = trimesh.Trimesh(np.array(ring), np.array(tri), process=False)
    path = tmp_path / "moebius.ply"
    strip.export(path)
    with pytest.raises(ValueError, match=r"moebius\.ply: faces are not consistently wound"):
        build_pit_model(MeshPrior(path))


def test_mesh_with_a_hole_in_the_pit_is_rejected(tmp_path, cylinder):
    """Removing the floor leaves open edges round the pit: rejected, naming the file."""
    mesh = cylinder.mesh.copy()
    floor = np.isclose(mesh.triangles_center[:, 2], -20.0) & (mesh.face_normals[:, 2] > 0.9)
    mesh.update_faces(~floor)
    path = tmp_path / "holey.ply"
    mesh.export(path)
    with pytest.raises(ValueError, match=r"holey\.ply: the mesh has \d+ open \(boundary\) edges "
                                         r"in the pit region"):
        build_pit_model(MeshPrior(path))


def test_open_terrain_tile_edges_far_from_the_pit_are_fine(tmp_path):
    """A heightfield tile open at its outer edge is accepted: the holes do not matter there."""
    from planner.dem import heightfield_mesh

    x = np.linspace(-40.0, 40.0, 81)
    gx, gy = np.meshgrid(x, x)
    z = np.where(np.hypot(gx, gy) < 10.0, -12.0, 0.0)
    path = tmp_path / "tile.stl"
    heightfield_mesh(x, x, z).export(path)
    model = build_pit_model(MeshPrior(path))
    assert not model.mesh.is_watertight
    assert_allclose(model.depth_m, 12.0)


def test_bad_mesh_files_are_rejected(tmp_path, cylinder):
    """Missing file, unreadable file, and a pit away from the site origin."""
    with pytest.raises(ValueError, match=r"nope\.ply: mesh file not found"):
        build_pit_model(MeshPrior(tmp_path / "nope.ply"))
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"\x00" * 10)
    with pytest.raises(ValueError, match=r"junk\.stl: (not a readable|no triangles)"):
        build_pit_model(MeshPrior(junk))
    path = tmp_path / "pit.ply"
    cylinder.mesh.export(path)
    with pytest.raises(ValueError, match=r"pit\.ply: no pit at the site origin"):
        build_pit_model(MeshPrior(path, offset_m=(18.0, 0.0, 0.0)))


def test_terrain_re_exports_the_mesh_file_half():
    """Callers of planner.terrain still find the mesh-file names there, the same objects."""
    import planner.mesh_file as mesh_file
    import planner.terrain as terrain

    for name in ("MeshPrior", "load_mesh_prior", "find_rim"):
        assert getattr(terrain, name) is getattr(mesh_file, name)


def test_load_mesh_prior_is_what_build_pit_model_uses(tmp_path, cylinder):
    """Loading a file directly and through build_pit_model gives the same pit."""
    path = tmp_path / "pit.ply"
    cylinder.mesh.export(path)
    a, b = load_mesh_prior(MeshPrior(path)), build_pit_model(MeshPrior(path))
    assert_allclose(a.rim_xy_m, b.rim_xy_m)
    assert (a.depth_m, a.rim_z_m, a.source) == (b.depth_m, b.rim_z_m, b.source)


@pytest.mark.parametrize("n_flipped", [0, 1, 7])
def test_fix_winding_counts_and_undoes_flipped_faces(cylinder, n_flipped):
    """The faces flipped by hand are flipped back (orientation kept from the first face)."""
    mesh = cylinder.mesh.copy()
    faces = mesh.faces.copy()
    idx = np.arange(1, 1 + 13 * n_flipped, 13)[:n_flipped]
    faces[idx] = faces[idx][:, ::-1]
    scrambled = trimesh.Trimesh(mesh.vertices, faces, process=False)
    assert _fix_winding(scrambled) == n_flipped
    assert scrambled.is_winding_consistent
    np.testing.assert_array_equal(scrambled.faces, mesh.faces)


@pytest.mark.parametrize("scale", [0.0, -1.0])
def test_mesh_prior_refuses_a_scale_that_is_not_positive(tmp_path, scale):
    """The scale must be > 0, and the message names the file."""
    with pytest.raises(ValueError, match=r"pit\.ply: scale must be > 0"):
        MeshPrior(tmp_path / "pit.ply", scale=scale)
