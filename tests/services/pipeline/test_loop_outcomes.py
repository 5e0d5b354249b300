"""Reading a loop's verified pairs back from COLMAP's database for the predictor's fit."""

from __future__ import annotations

import sqlite3

import numpy as np

from services.pipeline.loop_outcomes import verified_pairs

BASE = 2147483647


def _db(path, images, pairs):
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE images (image_id INTEGER PRIMARY KEY, name TEXT)")
    con.execute("CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY, rows INTEGER)")
    con.executemany("INSERT INTO images VALUES (?, ?)", images)
    con.executemany("INSERT INTO two_view_geometries VALUES (?, ?)",
                    [(a * BASE + b, n) for a, b, n in pairs])
    con.commit()
    con.close()


def test_the_pairs_come_back_by_instance_image(tmp_path):
    db = tmp_path / "database.db"
    _db(db, [(1, "img0000_a.png"), (2, "img0001_b.png"), (3, "img0002_c.png")],
        [(1, 2, 240), (1, 3, 0), (2, 3, 17)])
    got = verified_pairs(db, {"img0000_a.png": 10, "img0001_b.png": 11, "img0002_c.png": 12},
                         on_skip=lambda why: None)
    assert got is not None
    assert sorted(map(tuple, got.tolist())) == [(10, 11, 240), (10, 12, 0), (11, 12, 17)]


def test_a_missing_or_broken_database_gives_none_and_says_why(tmp_path):
    said: list[str] = []
    assert verified_pairs(tmp_path / "none.db", {}, on_skip=said.append) is None
    assert said == []  # no database kept: nothing to say
    broken = tmp_path / "broken.db"
    broken.write_bytes(b"not a database at all" * 10)
    assert verified_pairs(broken, {}, on_skip=said.append) is None
    assert len(said) == 1 and "broken.db" in said[0]
    db = tmp_path / "other.db"
    _db(db, [(1, "x.png"), (2, "y.png")], [(1, 2, 50)])
    assert verified_pairs(db, {"x.png": 0}, on_skip=said.append) is None
    assert "does not hold" in said[-1]
    assert np.asarray(verified_pairs(db, {"x.png": 0, "y.png": 1},
                                     on_skip=said.append)).shape == (1, 3)
