"""``vvn network build`` with the learned descriptor options."""

from __future__ import annotations

import json
from dataclasses import replace

from click.testing import CliRunner

from vvn.cli import main
from vvn.collection import save_collection
from vvn.features.learned import LEARNED_FILE
from vvn.sources.procedural import make_procedural_collection


def test_network_build_learned_options(tmp_path):
    c = make_procedural_collection("car", 6, seed=6, progress=False)
    c.instances = [replace(i, camera=i.truth.camera) for i in c.instances]  # cameras are not what is tested
    d = str(save_collection(c, tmp_path / "C"))
    net = tmp_path / "net"
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(net), "--k", "4", "--learned", "--learned-dim",
                                  "16", "--no-precompute", "-q", "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output)
    assert rep["learned"]["models"] == 6 and rep["learned"]["class"] == "car" and (net / LEARNED_FILE).is_file()
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "n2"), "--k", "4", "--learned-from",
                                  str(net), "--no-precompute", "-q"])
    assert r.exit_code == 0, r.output
    assert "learned descriptor: trained on" in r.output
    for args, msg in ((["--learned-dim", "8"], "--learned-dim applies with --learned only"),
                      (["--learned", "--learned-from", str(net)], "not both"),
                      (["--learned-from", d], "vvn: error:")):
        r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "n3"), "--k", "4", "-q", *args])
        assert r.exit_code == 2 and msg in r.output, r.output
        assert "Traceback" not in r.output
