"""The preamble the ``diag_*`` scripts share: the command line of a tuning collection and its network.

Every diagnostic takes ``DIR --out OUT [--features F] [--max-instances N]`` and prepares the network
as ``vvn eval recon`` does (:func:`vvn.evaluate.setup.prepare_network`; an existing ``--out`` is
reused), then opens an :class:`vvn.network.align.Aligner` on it.
"""

from __future__ import annotations

import argparse


def parser(doc: str) -> argparse.ArgumentParser:
    """An argument parser with the shared arguments; the script adds its own."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--features", default="sift")
    ap.add_argument("--max-instances", type=int, default=None)
    return ap


def prepared(args):
    """(prepared network, aligner) of the parsed ``args``."""
    from vvn.evaluate.setup import prepare_network
    from vvn.features import make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings

    prep = prepare_network(args.collection, args.out, BuildSettings(features=make_config(args.features)),
                           progress=False)
    return prep, Aligner(prep.net_dir)
