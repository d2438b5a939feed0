"""Renaming a separate test collection's keypoints (vvn.evaluate.crosscams, ``eval align --rename``)."""

from __future__ import annotations

import pytest

from vvn.collection import Collection
from vvn.errors import VvnError
from vvn.evaluate.crosscams import parse_rename, rename_keypoints


def test_parse_rename():
    assert parse_rename(None) is None
    assert parse_rename("a=b, b=a") == (("a", "b"), ("b", "a"))
    for bad in ("a", "a=", "=b", "a=b,a=c"):
        with pytest.raises(VvnError, match="--rename"):
            parse_rename(bad)


def test_rename_swaps_sides_and_keeps_mirror_pairs():
    names = ["left_front_light", "left_mirror", "right_front_light", "right_mirror"]
    col = Collection("car", names, [("left_front_light", "right_front_light"), ("left_mirror", "right_mirror")], [], {})
    out = rename_keypoints(col, parse_rename("left_front_light=right_front_light,right_front_light=left_front_light"))
    assert out.keypoint_names == ["right_front_light", "left_mirror", "left_front_light", "right_mirror"]
    assert {tuple(sorted(p)) for p in out.mirror_pairs} == {("left_front_light", "right_front_light"),
                                                              ("left_mirror", "right_mirror")}
    assert rename_keypoints(col, None) is col
    with pytest.raises(VvnError, match="not among"):
        rename_keypoints(col, (("wheel", "x"),))
    with pytest.raises(VvnError, match="both be named"):
        rename_keypoints(col, (("left_mirror", "right_mirror"),))
