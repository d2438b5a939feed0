"""The real-photo commands on the shared car photos: make coco, cameras with the sorted sheet."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from vvn.cli import main

CARS = "data/car_parts_photos"


@pytest.fixture(scope="module")
def photo_collection(shared, tmp_path_factory):
    out = tmp_path_factory.mktemp("photos") / "C"
    r = CliRunner().invoke(main, ["collection", "make", "coco", str(shared / CARS / "annotations.json"), "--images",
                                  str(shared / CARS / "JPEGImages"), "--class", "car", "--limit", "8", "--out", str(out), "-q"])
    assert r.exit_code == 0, r.output
    assert "car instances" in r.output
    return out


def test_make_coco_and_cameras(photo_collection, tmp_path):
    sheet = tmp_path / "sorted.png"
    r = CliRunner().invoke(main, ["cameras", str(photo_collection), "--json", "--sheet", str(sheet)])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    assert s["with_camera"] == s["instances"] >= 5
    assert s["checks"]["reprojection"]["median_px150"] is not None and sheet.stat().st_size > 1000
    r = CliRunner().invoke(main, ["collection", "show", str(photo_collection), "--out", str(tmp_path / "c.png")])
    assert r.exit_code == 0, r.output


def test_make_coco_bad_class(shared, tmp_path):
    r = CliRunner().invoke(main, ["collection", "make", "coco", str(shared / CARS / "annotations.json"), "--images",
                                  str(shared / CARS / "JPEGImages"), "--class", "dog", "--out", str(tmp_path / "D")])
    assert r.exit_code == 2 and "no keypoint category named 'dog'" in r.output
    assert not (tmp_path / "D").exists()
