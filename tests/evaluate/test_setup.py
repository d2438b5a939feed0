from __future__ import annotations

import pytest

from vvn.collection import save_collection
from vvn.errors import VvnError
from vvn.evaluate.setup import prepare_network, require_truth
from vvn.network.build import BuildSettings
from vvn.sources.procedural import make_procedural_collection

from toydata import make_toy_collection


def test_prepare_network_refuses_a_different_split(tmp_path):
    c = save_collection(make_procedural_collection("chair", 12, seed=2, progress=False), tmp_path / "C")
    prep = prepare_network(c, tmp_path / "R", BuildSettings(k=4), workers=1, seed=0, test_fraction=0.25, progress=False)
    assert set(prep.split.test_sources).isdisjoint(i.source_id for i in prep.train.instances)
    assert prep.net_dir.is_dir()
    # the same settings reuse the training split and network
    again = prepare_network(c, tmp_path / "R", BuildSettings(k=4), workers=1, seed=0, test_fraction=0.25, progress=False)
    assert again.split == prep.split
    with pytest.raises(VvnError, match="another split"):
        prepare_network(c, tmp_path / "R", BuildSettings(k=4), workers=1, seed=1, test_fraction=0.25, progress=False)
    # a network of other settings (another --stride, --k, ...) is refused naming the evaluation's
    # --overwrite, and rebuilt in place when overwrite is given; the split is kept
    with pytest.raises(VvnError, match="other settings.*rerun with --overwrite"):
        prepare_network(c, tmp_path / "R", BuildSettings(k=3), workers=1, seed=0, test_fraction=0.25, progress=False)
    from vvn.network.model import read_network_settings

    assert read_network_settings(prep.net_dir)["k"] == 4
    rebuilt = prepare_network(c, tmp_path / "R", BuildSettings(k=3), workers=1, seed=0, test_fraction=0.25,
                              progress=False, overwrite=True)
    assert rebuilt.net_dir == prep.net_dir and read_network_settings(rebuilt.net_dir)["k"] == 3
    assert rebuilt.split == prep.split


def test_require_truth(tmp_path):
    from dataclasses import replace

    col = make_toy_collection(3)
    col.instances[1] = replace(col.instances[1], truth=None)
    d = save_collection(col, tmp_path / "C")
    with pytest.raises(VvnError, match="needs ground truth"):
        require_truth(d, "alignment evaluation")
