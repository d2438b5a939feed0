"""The options every ``vvn`` command shares, and how commands print (one style everywhere).

- ``--json``: print the command's result as one JSON object on stdout (for machines); without it
  the result is a few lines of text. Progress and log lines go to stderr.
- ``--overwrite``: every command that writes an output refuses an existing one without it, and
  replaces it atomically with it (:mod:`vvn.io`).
- ``-q/--quiet``: no progress bars. Bars are drawn only on a terminal; in a log they become a
  line every few seconds (:func:`vvn.progress.bar`).
- ``--backend``: the grid features (``sift`` or ``mobilenet``), under this one name everywhere.
- ``--mirror/--no-mirror``: the one style of boolean flag.
- ``--learned/--no-learned``, ``--learned-dim``, ``--learned-from``: the descriptor learned on the
  truth of the training renders (:mod:`vvn.features.learned`); :func:`learned_settings` turns them
  into the build's settings.
- ``--robust-scale``, ``--match-quantile``: the reconstruction's robust loss and the share of each
  view's matches it keeps (``vvn reconstruct``, ``vvn eval recon``); :func:`match_loss_settings`.

Choices are the library's own tuples (:class:`LibraryChoice` imports them when first needed, so
``vvn`` starts fast).
"""

from __future__ import annotations

import importlib
import json
from typing import Any, Callable

import click

__all__ = [
    "LibraryChoice",
    "backend_option",
    "stride_option",
    "resolve_stride",
    "learned_options",
    "learned_settings",
    "match_loss_options",
    "match_loss_settings",
    "silhouette_option",
    "depth_transfer_option",
    "learned_depth_option",
    "depth_camera_option",
    "LearnedDepthType",
    "emit",
    "json_option",
    "overwrite_option",
    "quiet_option",
]


class LibraryChoice(click.Choice):
    """A :class:`click.Choice` whose choices are a tuple of a library module, imported on first use."""

    def __init__(self, module: str, name: str, case_sensitive: bool = True):
        self._where = (module, name)
        self._choices: tuple[str, ...] | None = None
        super().__init__((), case_sensitive=case_sensitive)

    @property
    def choices(self) -> tuple[str, ...]:  # type: ignore[override]
        if self._choices is None:
            module, name = self._where
            self._choices = tuple(getattr(importlib.import_module(module), name))
        return self._choices

    @choices.setter
    def choices(self, value) -> None:  # click.Choice.__init__ assigns it; the library decides
        pass


def json_option(f: Callable) -> Callable:
    return click.option("--json", "as_json", is_flag=True, help="Print the result as one JSON object (for machines).")(f)


def quiet_option(f: Callable) -> Callable:
    return click.option("-q", "--quiet", is_flag=True, help="No progress bars.")(f)


def overwrite_option(what: str = "the output") -> Callable[[Callable], Callable]:
    def deco(f: Callable) -> Callable:
        return click.option("--overwrite", is_flag=True,
                            help=f"Replace {what} when it exists, atomically (without it, an existing output is refused).")(f)

    return deco


def backend_option(f: Callable) -> Callable:
    from ..features.extract import DEFAULT_BACKEND

    return click.option("--backend", type=LibraryChoice("vvn.features.extract", "BACKENDS"), default=DEFAULT_BACKEND,
                        show_default=True, help="Grid features.")(f)


def stride_option(f: Callable) -> Callable:
    """``--stride``: the grid step of the features (pixels of the 150-px frame). Its default, None, is
    the collection's (:func:`vvn.features.default_stride`: 6 for renders, 3 for renders of thin
    objects such as chairs, the paper's 8 for photographs); a command resolves it with
    :func:`resolve_stride`."""
    return click.option("--stride", type=click.IntRange(1, 64), default=None,
                        help="Grid step (px of the 150-px frame) [default: 6 for renders, 3 for renders of thin "
                             "objects (under 300 grid points each at 6), the paper's 8 for photographs].")(f)


def resolve_stride(stride: int | None, collection) -> int:
    """``--stride`` as given, else the collection's default (:func:`vvn.features.default_stride`)."""
    if stride is not None:
        return int(stride)
    from ..features import default_stride

    return default_stride(collection)


def match_loss_options(f: Callable) -> Callable:
    """``--robust-scale`` and ``--match-quantile``: the reconstruction's robust loss and the share of
    each view's matches it keeps (:class:`vvn.reconstruct.ReconstructionSettings`); the defaults are
    the library's, ``--robust-scale 10 --match-quantile 1`` the reconstruction before session 6."""
    from ..reconstruct import ReconstructionSettings

    d = ReconstructionSettings()
    f = click.option("--match-quantile", type=click.FloatRange(0, 1, min_open=True), default=d.match_quantile or 1.0,
                     show_default=True,
                     help="Share of each view's matches kept, the cheapest by geodesic cost (1: all).")(f)
    return click.option("--robust-scale", type=click.FloatRange(min=0), default=d.robust_scale, show_default=True,
                        help="Cauchy scale (px of the 150-px frames) of the anchored solver's robust loss "
                             "(0: least squares).")(f)


def silhouette_option(f: Callable) -> Callable:
    """``--silhouette/--no-silhouette``: hold the reconstruction's points inside the target's mask
    (``ReconstructionSettings.silhouette``; ``--no-silhouette`` is the reconstruction before session 9)."""
    from ..reconstruct import ReconstructionSettings

    return click.option("--silhouette/--no-silhouette", default=ReconstructionSettings().silhouette, show_default=True,
                        help="Move points whose pixel falls outside the target's mask to the nearest mask pixel "
                             "(depth kept).")(f)


def depth_transfer_option(f: Callable) -> Callable:
    """``--depth-transfer W``: move the target's points W of the way to the depth of the network's most
    similar training objects (``ReconstructionSettings.depth_transfer``; needs a network built from a
    rendered collection, which stores their true depth)."""
    return click.option("--depth-transfer", type=click.FloatRange(0, 1), default=0.0, show_default=True,
                        help="Share of the way each target point moves towards the true depth of the network's "
                             "5 most similar training objects (rendered collections only; 0 = off).")(f)


class LearnedDepthType(click.ParamType):
    """``auto`` or a share in [0, 1]."""

    name = "auto|W"

    def convert(self, value, param, ctx):
        from ..errors import VvnError
        from ..reconstruct.recon import parse_learned_depth

        try:
            return parse_learned_depth(value)
        except VvnError as e:
            self.fail(str(e), param, ctx)


def learned_depth_option(f: Callable) -> Callable:
    """``--learned-depth auto|W``: move the target's points towards the depth a U-Net trained on renders
    predicts (``ReconstructionSettings.learned_depth``): ``auto`` (default) by a share chosen per target
    from the net's error on the network's own images and the class prior where the network has no net
    of its own; W a fixed share (needs ``NET/depth_net.npz``, ``vvn network learn-depth``; 0 = off).
    ``--learned-depth-mirror`` says what the mirror points do (``ReconstructionSettings.learned_depth_mirror``)."""
    from ..reconstruct.recon import LEARNED_DEPTH_MIRROR

    f = click.option("--learned-depth-mirror", type=click.Choice(LEARNED_DEPTH_MIRROR), default="auto",
                     show_default=True,
                     help="With --learned-depth, the mirror points: auto (reflected when the test camera was "
                          "refitted with the learned depth, else as solved), as solved, following their target "
                          "points, or reflected from them about the symmetry plane.")(f)
    return click.option("--learned-depth", type=LearnedDepthType(), default="auto", show_default=True,
                        help="Move each target point towards the depth the learned depth predicts: 'auto' = by "
                             "a share chosen per target from the net's error on the network's own images (the "
                             "packaged class prior where the network has no net that saw none of its models; "
                             "off where there is none); a number = that fixed share (needs the network's own "
                             "net: vvn network learn-depth; 0 = off).")(f)


def depth_camera_option(f: Callable) -> Callable:
    """``--depth-camera auto|plane|off`` (``ReconstructionSettings.depth_camera``): refit each test
    camera to its keypoints and the learned depth at them, where the automatic learned depth is on,
    to dock with and for the hidden side's symmetry plane (auto), for the plane only (plane), or not
    (off)."""
    return click.option("--depth-camera", type=LibraryChoice("vvn.reconstruct.target_camera", "DEPTH_CAMERA"),
                        default="auto", show_default=True,
                        help="Refit each test camera to its keypoints and the learned depth at them, where the "
                             "automatic learned depth is on: auto = dock with it and reflect the hidden side "
                             "about its symmetry plane (see --learned-depth-mirror); plane = dock with the "
                             "keypoint camera, reflect about the refit's plane; off = no refit.")(f)


def match_loss_settings(robust_scale: float | None = None, match_quantile: float | None = None) -> dict:
    """ReconstructionSettings keywords of :func:`match_loss_options`' values: ``robust_scale`` 0 is
    least squares (None), ``match_quantile`` 1 keeps every match (None); an argument left None is
    left out (the library's default)."""
    kw = {}
    if robust_scale is not None:
        kw["robust_scale"] = robust_scale or None
    if match_quantile is not None:
        kw["match_quantile"] = None if match_quantile >= 1 else match_quantile
    return kw


def pose_choice_options(f: Callable) -> Callable:
    """``--hypotheses`` and ``--choice`` of the photo-only commands (``vvn align --image``, ``vvn reconstruct``)."""
    f = click.option("--choice", type=LibraryChoice("vvn.photo", "CHOICE_RULES"), default="combined",
                     show_default=True,
                     help="Rule keeping one pose hypothesis: classifier log probability minus 8 x the relative "
                          "residual excess (combined, chosen on training photos), the classifier's top bin, or the "
                          "lowest residual.")(f)
    return click.option("--hypotheses", type=click.IntRange(1, 24), default=4, show_default=True,
                        help="Pose-classifier bins tried without --viewpoint; the best by --choice is kept.")(f)


def learned_options(f: Callable) -> Callable:
    for opt in reversed((
        click.option("--learned/--no-learned", default=False, show_default=True,
                     help="Match with a descriptor projection learned from the truth correspondences of the "
                          "training renders (needs truth; beyond the paper)."),
        click.option("--learned-dim", type=click.IntRange(min=1), default=None,
                     help="Dimension of the learned descriptor [default: 64]."),
        click.option("--learned-from", metavar="NET", type=click.Path(exists=True), default=None,
                     help="Use the learned descriptor of another network (its NET or descriptor.npz) instead."),
    )):
        f = opt(f)
    return f


def learned_settings(learned: bool, learned_dim: int | None, learned_from: str | None) -> dict[str, Any]:
    """``{"learned": LearnedSettings | None, "learned_from": str | None}`` for :class:`BuildSettings`."""
    from ..features.learned import LearnedSettings

    if learned and learned_from is not None:
        raise click.UsageError("give either --learned or --learned-from, not both")
    if learned_dim is not None and not learned:
        raise click.UsageError("--learned-dim applies with --learned only")
    st = LearnedSettings(**({} if learned_dim is None else {"dim": learned_dim})) if learned else None
    return {"learned": st, "learned_from": learned_from}


def emit(result: dict[str, Any], as_json: bool, text: Callable[[dict[str, Any]], list[str]] | None = None) -> None:
    """Print a command's result: one JSON object with ``--json``, else the lines ``text(result)``
    (default: one ``key: value`` line per entry)."""
    if as_json:
        click.echo(json.dumps(result, default=_plain))
        return
    lines = text(result) if text is not None else [f"{k}: {v}" for k, v in result.items()]
    for line in lines:
        click.echo(line)


def _plain(obj: Any) -> Any:
    try:
        return obj.item()  # numpy scalars
    except AttributeError:
        return str(obj)


def prior_option(f: Callable) -> Callable:
    """``--prior``, ``--hull-vote`` and ``--depth-surface``: the network edges' warp prior
    (:class:`vvn.network.build.BuildSettings` ``prior``), its vote hull's threshold and where it lifts
    points; the command takes ``prior``, ``hull_vote`` and ``depth_surface`` (:func:`prior_settings`
    turns them into BuildSettings keywords)."""
    f = click.option("--depth-surface", type=LibraryChoice("vvn.network.depth_prior", "SURFACES"), default="auto",
                     show_default=True,
                     help="Where the depth prior lifts grid points: the vote hull when it meets enough of the "
                          "network's own lines of sight, else the keypoints' depth (auto); or hull, keypoints, "
                          "hull_keypoints.")(f)
    f = click.option("--hull-vote", type=click.FloatRange(0, 1, min_open=True), default=None,
                     help="Share of the network's masks a voxel of the depth prior's vote hull needs "
                          "[default: 0.85 for renders, 0.5 for photographs].")(f)
    return click.option("--prior", type=LibraryChoice("vvn.network.depth_prior", "PRIORS"), default="auto",
                        show_default=True,
                        help="Warp prior of the network's edges: depth (keypoint depth and vote hull, beyond the "
                             "paper), tps (the paper's 2D keypoint warp), or auto: tps, docked with the keypoint "
                             "depth lift, where the automatic learned depth serves the collection (procedural "
                             "cars), else the one that reconstructs held-out training models better (renders "
                             "of 4 or more models: two small networks are built to check), else depth.")(f)


def prior_settings(prior: str, hull_vote: float | None, depth_surface: str = "auto") -> dict:
    """BuildSettings keywords of ``--prior``, ``--hull-vote`` and ``--depth-surface`` (either of the
    last two turns ``--prior auto`` into ``depth``)."""
    from ..network.depth_prior import DepthPriorSettings

    if prior == "auto" and (hull_vote is not None or depth_surface != "auto"):
        prior = "depth"  # the depth prior's own options ask for it
    if hull_vote is not None and prior == "tps":
        raise click.UsageError("--hull-vote applies with --prior depth (or auto) only")
    if depth_surface != "auto" and prior == "tps":
        raise click.UsageError("--depth-surface applies with --prior depth (or auto) only")
    return {"prior": prior, "depth_prior": DepthPriorSettings(hull_vote=hull_vote, surface=depth_surface)}


def dock_weight_option(f: Callable) -> Callable:
    """``--dock-weight``: the docking prior's weight (:class:`vvn.network.dock.DockSettings` ``alpha_scale``)."""
    return click.option("--dock-weight", type=click.FloatRange(min=0), default=None, metavar="W",
                        help="Weight of the docking prior, times the network's alpha (1: the paper's) "
                             "[default: 1 with the box prior; with the depth prior 0.5, or 0.25 on a network "
                             "of the thin objects' 3-px grid].")(f)


def dock_prior_option(f: Callable) -> Callable:
    """``--dock-prior``: the docking prior (:class:`vvn.network.dock.DockSettings` ``prior``)."""
    return click.option("--dock-prior", type=LibraryChoice("vvn.network.dock", "DOCK_PRIORS"), default="auto",
                        show_default=True,
                        help="Docking prior: depth (the test grid lifted through the class's keypoint shape and "
                             "vote hull, beyond the paper), box (the paper's bounding-box map), or auto: the kind "
                             "the network was built with (depth, else box).")(f)
