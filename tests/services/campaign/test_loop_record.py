"""What a model campaign keeps of each loop for the predictor's fit: the verified pairs."""

from __future__ import annotations

import sqlite3

import numpy as np

from services.campaign.execute import loop_record
from services.pipeline.model_loop import image_name, image_suffix
from services.pipeline.model_table import PlanImages, node_images


def test_the_record_holds_each_matched_pair_by_instance_image(tiny_prepared, tmp_path):
    """loop.json's ``pair_inliers``: per pair in COLMAP's database, the two instance images
    and the inliers it verified; none when the loop kept no database."""
    prep = tiny_prepared
    images = node_images(prep, [0, 3])
    plan = PlanImages("t", images, np.zeros(prep.instance.n_patches), 0.0, 0.0)
    colmap = tmp_path / "colmap"
    colmap.mkdir()
    con = sqlite3.connect(colmap / "database.db")
    con.execute("CREATE TABLE images (image_id INTEGER PRIMARY KEY, name TEXT)")
    con.execute("CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY, rows INTEGER)")
    names = [image_name(k, img, image_suffix(prep.scenario)) for k, img in images]
    con.executemany("INSERT INTO images VALUES (?, ?)", [(i + 1, n) for i, n in enumerate(names)])
    con.execute("INSERT INTO two_view_geometries VALUES (?, ?)", (1 * 2147483647 + 2, 321))
    con.commit()
    con.close()
    row = {"_reconstruction": {"colmap_dir": str(colmap), "image_status": [], "models": []},
           "_eval": {}}
    got = loop_record(prep, plan, row)
    want = [images[0][1].image, images[1][1].image, 321]
    assert got["pair_inliers"] == [[int(want[0]), int(want[1]), 321]]
    row["_reconstruction"]["colmap_dir"] = str(tmp_path / "gone")
    assert loop_record(prep, plan, row)["pair_inliers"] is None
