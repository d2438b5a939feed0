"""The preamble the ``diag_*`` scripts share: the command line of a tuning collection and its network.

Every diagnostic takes ``DIR --out OUT [--features F] [--max-instances N] [--robust-scale S]
[--match-quantile Q] [--no-silhouette] [--learned-depth auto|W]`` (the last four: the reconstruction settings, :func:`settings`) and prepares the network
as ``vvn eval recon`` does (:func:`vvn.evaluate.setup.prepare_network`; an existing ``--out`` is
reused), then opens an :class:`vvn.network.align.Aligner` on it.
"""

from __future__ import annotations

import argparse


def add_loss_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--robust-scale`` and ``--match-quantile`` (the reconstruction's loss, :func:`settings`) on ``ap``;
    also used by the benchmarks that have their own command line."""
    ap.add_argument("--robust-scale", type=float, default=None,
                    help="the reconstruction's Cauchy scale [default: the library's; 0 = least squares]")
    ap.add_argument("--match-quantile", type=float, default=None,
                    help="share of each view's matches kept [default: the library's; 1 = all]")
    ap.add_argument("--no-silhouette", action="store_true",
                    help="the points as solved, not held in the test mask (the reconstruction before session 9)")
    from vvn.reconstruct.recon import parse_learned_depth

    ap.add_argument("--learned-depth", type=parse_learned_depth, default="auto", metavar="auto|W",
                    help="the reconstruction's learned depth [default: auto, the library's since session 13; "
                         "0 = off, the reconstruction before session 13]")
    return ap


def parser(doc: str) -> argparse.ArgumentParser:
    """An argument parser with the shared arguments; the script adds its own."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--features", default="sift")
    ap.add_argument("--max-instances", type=int, default=None)
    return add_loss_arguments(ap)


def settings(args, **kw):
    """The :class:`vvn.reconstruct.ReconstructionSettings` of the parsed ``args``, the keywords ``kw``
    taking precedence (``--robust-scale 10 --match-quantile 1``: the defaults before session 6, which docs/fidelity.md
    sections 2-2e used)."""
    from vvn.cli.common import match_loss_settings
    from vvn.reconstruct import ReconstructionSettings

    base = {**match_loss_settings(args.robust_scale, args.match_quantile), "silhouette": not args.no_silhouette,
            "learned_depth": getattr(args, "learned_depth", "auto")}
    return ReconstructionSettings(**{**base, **kw})


def prepared(args):
    """(prepared network, aligner) of the parsed ``args``."""
    from vvn.evaluate.setup import prepare_network
    from vvn.features import make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings

    prep = prepare_network(args.collection, args.out, BuildSettings(features=make_config(args.features)),
                           progress=False)
    return prep, Aligner(prep.net_dir)
