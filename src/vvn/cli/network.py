"""``vvn network``: build a virtual view network from a collection and precompute its geodesics."""

from __future__ import annotations

import time
from pathlib import Path

import click

from .common import (backend_option, stride_option, emit, json_option, learned_options, learned_settings, prior_option, prior_settings,
                     quiet_option)
from ..errors import VvnError

__all__ = ["register"]


@click.group("network")
def network_group() -> None:
    """Build and inspect virtual view networks."""


@network_group.command("build")
@click.argument("collection", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--out", "out", metavar="NET", type=click.Path(file_okay=False), required=True, help="Network directory.")
@click.option("--k", type=click.IntRange(min=1), default=30, show_default=True, help="Pose neighbours per object.")
@click.option("--alpha", type=click.FloatRange(min=0), default=None,
              help="Warp weight [default: alpha-scale x median descriptor distance / 150 px].")
@click.option("--alpha-scale", type=click.FloatRange(min=0), default=4.0, show_default=True,
              help="The constant of the default alpha.")
@backend_option
@stride_option
@click.option("--weights", type=click.Path(dir_okay=False), default=None, help="MobileNetV2 .tflite file.")
@learned_options
@prior_option
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Local worker processes (features, the prior check, precompute).")
@click.option("--scheduler", metavar="ADDR", default=None, help="Dask scheduler address for the precompute.")
@click.option("--mirrors/--no-mirrors", default=True, show_default=True, help="Put the mirrored copies in the network.")
@click.option("--precompute/--no-precompute", default=True, show_default=True,
              help="Precompute the geodesic table (else stop after writing the graph).")
@click.option("--overwrite", is_flag=True, help="Rebuild NET from scratch (without it, a NET with other settings is refused and one with the same settings is resumed).")
@json_option
@quiet_option
def build_command(collection, out, k, alpha, alpha_scale, backend, stride, weights, learned, learned_dim, learned_from,
                  prior, hull_vote, depth_surface, workers, scheduler, mirrors, precompute, overwrite, as_json, quiet):
    """Build the network of collection DIR into NET and precompute its point-to-point geodesics.

    Running it again with the same settings resumes an interrupted precompute.
    """
    from ..features import cached_config
    from ..network.build import BuildSettings, build_network
    from ..network.depth_prior import network_prior_kind, network_surface
    from ..network.model import read_network_settings

    if scheduler is not None and workers != 1:
        raise click.UsageError("give either --workers or --scheduler, not both")
    if weights is not None and backend != "mobilenet":
        raise click.UsageError("--weights applies to --backend mobilenet only")
    t0 = time.perf_counter()
    features = cached_config(collection, backend, stride, weights)
    settings = BuildSettings(k=k, alpha=alpha, alpha_scale=alpha_scale, features=features,
                             **prior_settings(prior, hull_vote, depth_surface),
                             **learned_settings(learned, learned_dim, learned_from))
    path = build_network(collection, out, settings, mirrors=mirrors, workers=workers,
                         scheduler=scheduler, precompute=precompute, overwrite=overwrite, progress=not quiet)
    st = read_network_settings(path)
    summary = {
        "network": str(path),
        "objects": st["objects"],
        "nodes": st["nodes"],
        "edges": st["edges"],
        "pairs": st["pairs"],
        "alpha": st["alpha"],
        "warps": st["warps"],
        "prior": network_prior_kind(st),
        "hull_vote": (st.get("prior") or {}).get("hull_vote") if network_surface(st) != "keypoints" else None,
        "surface": network_surface(st),
        "hull_hit": st.get("hull_hit"),
        "prior_choice": st.get("prior_choice"),
        "skipped_instances": len(st.get("skipped_instances", [])),
        "learned": st.get("learned_info"),
        "precomputed": (path / "table").is_dir() and precompute,
        "seconds": round(time.perf_counter() - t0, 2),
    }
    emit(summary, as_json, lambda r: [
        f"network {r['network']}: {r['objects']} objects, {r['nodes']} nodes, {r['edges']} edges "
        f"({r['pairs']} object pairs, alpha {r['alpha']:.4g})",
        f"  warp prior: {r['prior']}" + _surface_note(r)
        + (f" [auto: {r['prior_choice']['why']}]" if r.get("prior_choice") else ""),
        f"  geodesic table: {'precomputed' if r['precomputed'] else 'not computed (--no-precompute)'}; "
        f"{r['skipped_instances']} instance(s) skipped; {r['seconds']} s",
    ] + ([f"  learned descriptor: trained on {r['learned']['positives']} truth matches of {r['learned']['models']} "
          f"{r['learned']['class']} models"] if r["learned"] else []))


def _surface_note(r: dict) -> str:
    """What the build summary says of the depth prior's surface (and the vote hull's fit)."""
    fit = f"; the hull met {r['hull_hit']:.0%} of the network's own lines of sight" if r.get("hull_hit") is not None else ""
    if r.get("surface") == "keypoints":
        return f" (lifted through the keypoints{fit})"
    if r.get("hull_vote") is not None:
        return f" (vote hull at {r['hull_vote']:.0%}{fit})"
    return ""


@network_group.command("learn-depth")
@click.argument("net", metavar="NET", type=click.Path(file_okay=False, exists=True))
@click.option("--views", type=click.IntRange(min=1), default=40, show_default=True,
              help="New renders per model of the network's collection.")
@click.option("--epochs", type=click.IntRange(min=1), default=12, show_default=True)
@click.option("--seed", type=int, default=11, show_default=True, help="Seeds the renders' viewpoints (CAD) and the training.")
@click.option("--channels", type=click.IntRange(min=1), default=24, show_default=True, help="U-Net width (first level).")
@click.option("--procedural", type=click.IntRange(min=0), default=0, show_default=True,
              help="Also learn from this many procedural models of the network's class (more shapes than a few CAD meshes).")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="PyTorch CPU threads [default: its own].")
@click.option("--from", "source", metavar="FILE|packaged", default=None,
              help="Install a trained net instead of training one: another network's depth_net.npz, a class prior, "
                   "or 'packaged' for the class prior shipped with vvn (procedural cars). Checked against NET's "
                   "models; no PyTorch needed.")
@click.option("--overwrite", is_flag=True, help="Replace NET/depth_net.npz (without it, one with these settings is kept "
                                              "and one with others refused).")
@json_option
@quiet_option
def learn_depth_command(net, views, epochs, seed, channels, procedural, threads, source, overwrite, as_json, quiet):
    """Train (or, with --from, install) the learned depth of network NET (beyond the paper; training needs PyTorch).

    A U-Net from a view's image and mask to its depth, trained on new renders of the network's
    TRAINING models (their true depth; procedural or CAD collections), stored as NET/depth_net.npz
    for `vvn reconstruct --learned-depth` and `vvn eval recon --learned-depth` (NumPy inference).
    With --from a trained net is installed instead (no training).
    """
    from ..network.model import read_network_settings
    from ..reconstruct.learned_depth import DepthNet, install_depth_net, learn_network_depth, packaged_prior

    if source is not None:
        if source == "packaged":
            cls = str(read_network_settings(net).get("class", ""))
            source = packaged_prior(cls)
            if source is None:
                raise VvnError(f"no class prior of the learned depth is packaged for {cls!r} (only: car); "
                               f"train one with `vvn network learn-depth {net}`")
        elif not Path(source).is_file():
            raise VvnError(f"{source}: no such depth net file")
        path = install_depth_net(net, source, overwrite=overwrite)
    else:
        path = learn_network_depth(net, views=views, epochs=epochs, seed=seed, channels=channels, procedural=procedural,
                                   threads=threads, overwrite=overwrite, progress=not quiet)
    info = DepthNet.load(path).info
    r = {"file": str(path), **{k: info.get(k) for k in ("views", "epochs", "seed", "channels", "procedural",
                                                          "maps", "models", "seconds")},
         "final_loss": (info.get("loss") or [None])[-1]}
    emit(r, as_json, lambda r: [f"learned depth: {r['maps']} maps of {len(r['models'])} network models"
                                + (f" + {r['procedural']} procedural" if r["procedural"] else "") + f", {r['epochs']} epochs, "
                                f"final loss {r['final_loss']} ({r['seconds']} s); {r['file']}"])


@network_group.command("info")
@click.argument("net", metavar="NET", type=click.Path(file_okay=False))
@json_option
def info_command(net, as_json):
    """Print the settings and sizes of network NET, and how it docks by default (the docking prior
    and its weight resolved against it; --dock-prior / --dock-weight change them at test time)."""
    from ..network.dock import DockSettings, resolve_dock_settings
    from ..network.model import read_network_settings

    st = read_network_settings(net)
    dock = resolve_dock_settings(DockSettings(), st)
    st = {k: v for k, v in st.items() if k not in ("keypoint_names", "mirror_pairs", "sha256")}
    st["docking"] = {"prior": dock.prior, "weight": dock.weight, "objects": dock.objects}
    emit(st, as_json)


def register(group: click.Group) -> None:
    group.add_command(network_group)
