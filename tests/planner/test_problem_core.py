"""Instance invariants, the npz round trip and the content hash (planner.problem core)."""

import dataclasses

import numpy as np
import pytest

from planner.problem import (
    INSTANCE_FORMAT_VERSION,
    Instance,
    content_hash,
    load_instance,
    save_instance,
)
from planner.synthetic import random_instance


def test_round_trip_preserves_every_field(tmp_path):
    """save -> load gives back the same arrays and scalars."""
    inst = random_instance(7)
    back = load_instance(save_instance(inst, tmp_path / "i.npz"))
    for f in dataclasses.fields(Instance):
        a, b = getattr(inst, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        else:
            assert a == b, f.name


def test_invalid_instance_is_refused_with_the_field_named():
    """A structural mistake names the field that is wrong."""
    inst = random_instance(1)
    with pytest.raises(ValueError, match="start_site"):
        dataclasses.replace(inst, start_site=99)
    with pytest.raises(ValueError, match="node_view_ptr"):
        dataclasses.replace(inst, node_view_ptr=inst.node_view_ptr[:-1])


def test_load_of_a_non_instance_names_the_file(tmp_path):
    """A file that is not an instance is refused with its path in the message."""
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        load_instance(bad)


def test_load_of_another_npz_names_the_file_and_what_is_missing(tmp_path):
    """An npz of other arrays (a geometry file, say) is refused with a message, not a KeyError."""
    import json

    other = tmp_path / "scene.geometry.npz"
    header = np.frombuffer(json.dumps({"format_version": INSTANCE_FORMAT_VERSION}).encode(),
                           np.uint8)
    np.savez(other, __header__=header, vertices=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"scene.geometry.npz.*missing .*rating_names"):
        load_instance(other)
    np.savez(tmp_path / "plain.npz", a=np.zeros(2))
    with pytest.raises(ValueError, match="plain.npz"):
        load_instance(tmp_path / "plain.npz")


def test_content_hash_is_stable_and_sensitive(tmp_path):
    """Same inputs give the same hash; a changed file byte changes it."""
    f = tmp_path / "a.kml"
    f.write_text("x")
    h1 = content_hash({"a": 1}, f)
    assert h1 == content_hash({"a": 1}, f)
    f.write_text("y")
    assert h1 != content_hash({"a": 1}, f)
    assert content_hash({"a": 1}) != content_hash({"a": 2})


def test_synthetic_instance_is_seeded():
    """The same seed gives the same instance; another seed another one."""
    a, b, c = random_instance(3), random_instance(3), random_instance(4)
    np.testing.assert_array_equal(a.view_ratings_deg, b.view_ratings_deg)
    assert a.n_views != c.n_views or not np.array_equal(a.view_patch, c.view_patch)


def test_node_index_finds_division_site_pairs():
    """node_index inverts (node_division, node_site) and says -1 when absent."""
    inst = random_instance(2)
    for n in range(inst.n_nodes):
        assert inst.node_index(int(inst.node_division[n]), int(inst.node_site[n])) == n
    assert inst.node_index(inst.n_divisions + 5, 0) == -1




def test_image_aimed_finds_the_nodes_image_within_a_degree(tiny_instance):
    """image_aimed maps a report's (pan, tilt) to the node's image: across 0/360 degrees,
    within the tolerance in each angle, and -1 past it."""
    inst = tiny_instance
    node = next(n for n in range(inst.n_nodes) if inst.images_of(n).stop - inst.images_of(n).start > 1)
    for image in range(inst.images_of(node).start, inst.images_of(node).stop):
        pan, tilt = float(inst.image_pan_deg[image]), float(inst.image_tilt_deg[image])
        assert inst.image_aimed(node, pan, tilt) == image
        assert inst.image_aimed(node, pan + 360.6, tilt - 0.6) == image  # a turn and 0.6 off
        assert inst.image_aimed(node, pan - 359.4, tilt) == image
        assert inst.image_aimed(node, pan, tilt + 1.5) != image
    far = float(inst.image_tilt_deg[inst.images_of(node)].max()) + 30.0
    assert inst.image_aimed(node, 0.0, far) == -1
