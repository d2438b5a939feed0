"""The public face: ``import vvn`` is light and exposes the stage entry points; every subpackage
curates its names."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import vvn

SUBPACKAGES = ("baselines", "evaluate", "features", "geometry", "network", "reconstruct", "sources", "viz")


def test_import_vvn_is_light():
    code = ("import sys, vvn; heavy = [m for m in ('numba', 'vvn.network', 'vvn.features', 'cv2', 'matplotlib', "
            "'plotly', 'zarr') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"
    code = "import sys, vvn; vvn.geometry; print('vvn.network' in sys.modules, 'vvn.geometry.warps' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False True"  # a subpackage loads on first use, and only that one


def test_every_public_name_resolves():
    for name in vvn.__all__:
        assert getattr(vvn, name) is not None, name
    assert vvn.Aligner is importlib.import_module("vvn.network.align").Aligner
    assert vvn.build_network is importlib.import_module("vvn.network.build").build_network
    assert "reconstruct_image" in dir(vvn) and "viz" in dir(vvn)
    assert vvn.reconstruct_image is importlib.import_module("vvn.reconstruct.pipeline").reconstruct
    assert vvn.reconstruct is importlib.import_module("vvn.reconstruct")  # the subpackage, whatever was imported
    assert vvn.viz.save_reconstruction is importlib.import_module("vvn.viz.pointcloud").save_reconstruction
    with pytest.raises(AttributeError, match="no attribute"):
        vvn.no_such_thing  # noqa: B018


@pytest.mark.parametrize("name", SUBPACKAGES)
def test_subpackages_curate_their_names(name):
    pkg = importlib.import_module(f"vvn.{name}")
    assert pkg.__doc__ and len(pkg.__doc__.split()) > 5, f"vvn.{name} has no docstring"
    assert pkg.__all__ and len(set(pkg.__all__)) == len(pkg.__all__)
    for n in pkg.__all__:
        obj = getattr(pkg, n)
        home = getattr(obj, "__module__", None)
        if home is not None and callable(obj):
            assert home.startswith(f"vvn.{name}."), f"vvn.{name}.{n} comes from {home}"


def test_vvn_error_is_a_value_error():
    assert issubclass(vvn.VvnError, ValueError)
