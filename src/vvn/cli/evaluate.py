"""``vvn eval``: the paper's alignment experiment and the reconstruction evaluation."""

from __future__ import annotations

from pathlib import Path

import click

from .common import (LibraryChoice, backend_option, resolve_stride, stride_option, dock_prior_option, dock_weight_option, emit, json_option, match_loss_options,
                     match_loss_settings, overwrite_option, prior_option, prior_settings, quiet_option,
                     depth_camera_option, depth_transfer_option, learned_depth_option, silhouette_option)

__all__ = ["register"]


def experiment_options(f):
    """The options every evaluation shares: features, split, network size, workers and docking."""
    for opt in reversed((
        backend_option,
        stride_option,
        click.option("--weights", type=click.Path(dir_okay=False), default=None, help="MobileNet weights (.tflite)."),
        click.option("--test-fraction", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.2,
                     show_default=True),
        click.option("--seed", type=int, default=0, show_default=True),
        click.option("--k", type=click.IntRange(min=1), default=30, show_default=True, help="Pose neighbours in the network."),
        click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True),
        click.option("--docking-objects", type=click.IntRange(min=1), default=5, show_default=True,
                     help="Docking objects nearest in pose (the paper's 10 is a setting)."),
        prior_option,
        dock_prior_option,
        dock_weight_option,
    )):
        f = opt(f)
    return f


@click.group("eval")
def eval_group() -> None:
    """Evaluate alignment and reconstruction against ground truth."""


def _table(report: dict) -> list[str]:
    bins = "  ".join(f"{a:>3}-{b:<3}" for a, b in report["bins_deg"])
    lines = [f"{report['class']} ({report['backend']}), {report['pairs']} pairs; mean error (px) by viewpoint difference"
             f" (bins from {report.get('bins_from', 'truth')})",
             f"  {'method':22s} {bins}"]
    for m, vals in report["methods"].items():
        row = "  ".join(f"{v:7.1f}" if v is not None else "     - " for v in vals)
        lines.append(f"  {m:22s} {row}")
    if report.get("pose_accuracy"):
        acc = report["pose_accuracy"]
        lines.append("  pose accuracy: " + ", ".join(f"{k} {v:.2f}" for k, v in acc.items()))
    return lines


@eval_group.command("align")
@click.argument("path", metavar="DIR", type=click.Path())
@experiment_options
@click.option("--methods", default=",".join(("nn", "siftflow", "vvn", "vvn_pred_pose", "vvn_pred_pose_top2", "vvn_pred_pose_top4")),
              show_default=True, help="Comma-separated methods.")
@click.option("--out", "out", type=click.Path(file_okay=False), default=None,
              help="Report folder [default: DIR.eval-align-<backend>].")
@click.option("--siftflow-pairs", type=click.IntRange(min=1), default=20, show_default=True, help="SIFT flow pairs per bin.")
@click.option("--dock-rule", type=LibraryChoice("vvn.network.dock", "DOCK_RULES"), default="cheapest_incoming", show_default=True,
              help="Keep only each docking point's cheapest incoming edge (the paper's rule), or all edges.")
@click.option("--test", "test", metavar="TEST", type=click.Path(file_okay=False), default=None,
              help="Separate test collection (the network is built on all of DIR; test cameras from their keypoints "
                   "in DIR's class frame).")
@click.option("--keypoints", default=None, metavar="NAMES", help="Score only these comma-separated keypoint names.")
@click.option("--rename", default=None, metavar="OLD=NEW,...",
              help="Rename TEST's keypoints to DIR's names first (applied at once: a=b,b=a swaps two).")
@overwrite_option("the report in --out, and its network when built with other settings (the training split and "
                  "network are reused when they match)")
@json_option
@quiet_option
def align_cmd(path, backend, stride, weights, methods, out, test_fraction, seed, k, siftflow_pairs, workers, dock_rule,
              docking_objects, prior, hull_vote, depth_surface, dock_prior, dock_weight, test, keypoints, rename, overwrite,
              as_json, quiet) -> None:
    """Keypoint-transfer error by viewpoint difference (paper eq. 5) for NN, SIFT flow and VVN.

    DIR is split by model, or, with --test TEST, is the training collection and TEST the test one.
    Without truth (real photos) the bins come from the keypoint-estimated cameras.
    """
    from ..evaluate.alignment import AlignEvalSettings, evaluate_alignment
    from ..evaluate.crosscams import parse_rename

    from ..features import make_config
    from ..network.build import BuildSettings

    build = BuildSettings(k=k, features=make_config(backend, resolve_stride(stride, path), weights), **prior_settings(prior, hull_vote, depth_surface))
    st = AlignEvalSettings(build=build, methods=tuple(m.strip() for m in methods.split(",") if m.strip()),
                           test_fraction=test_fraction, seed=seed, siftflow_pairs=siftflow_pairs, workers=workers,
                           dock_rule=dock_rule, dock_objects=docking_objects, dock_prior=dock_prior,
                           dock_alpha_scale=dock_weight,
                           keypoints=tuple(n.strip() for n in keypoints.split(",") if n.strip()) if keypoints else None,
                           rename=parse_rename(rename))
    out = out or f"{Path(path).resolve()}.eval-align-{backend}" + (f"-test-{Path(test).name}" if test else "")
    report = evaluate_alignment(path, out, st, test=test, progress=not quiet, overwrite=overwrite)
    emit(report, as_json, lambda r: [*_table(r), f"report, plot and example alignments in {out}"])


def register(group: click.Group) -> None:
    group.add_command(eval_group)


@eval_group.command("recon")
@click.argument("path", metavar="DIR", type=click.Path())
@experiment_options
@click.option("--out", "out", type=click.Path(file_okay=False), default=None,
              help="Report folder [default: DIR.eval-recon-<backend>].")
@click.option("--methods", default="full,no_inliers,no_resampling,no_snapping,no_mirror,flat", show_default=True)
@click.option("--max-instances", type=click.IntRange(min=1), default=None, help="Score only the first N test objects.")
@click.option("--test", "test", metavar="TEST", type=click.Path(file_okay=False), default=None,
              help="Separate test collection (network on all of DIR; test cameras from their keypoints in DIR's frame).")
@click.option("--pose", type=LibraryChoice("vvn.network.align", "POSES"), default="estimated", show_default=True,
              help="Camera that docks each test object: its keypoint-estimated one (the paper's), or the true one "
                   "(an oracle: how much of the error is the camera's).")
@match_loss_options
@silhouette_option
@depth_transfer_option
@learned_depth_option
@depth_camera_option
@overwrite_option("the report in --out, and its network when built with other settings (the training split and "
                  "network are reused when they match)")
@json_option
@quiet_option
def recon_cmd(path, backend, stride, weights, out, methods, test_fraction, seed, k, max_instances, workers, docking_objects,
              prior, hull_vote, depth_surface, dock_prior, dock_weight, test, pose, robust_scale, match_quantile, silhouette, depth_transfer,
              learned_depth, learned_depth_mirror, depth_camera, overwrite, as_json, quiet) -> None:
    """Shape error of single-image reconstructions against the true surface, with the ablations.

    With --test TEST the network is built on all of DIR and TEST's objects are reconstructed; test
    objects without truth (real photos) get the residual and the depth extent instead of shape errors.
    The learned depth is automatic by default (the class prior, or a net of the network that saw
    none of its models, weighed per object by its error on the network's images); with a fixed
    --learned-depth W the network's learned depth (NET/depth_net.npz) is trained first, with
    `vvn network learn-depth`'s defaults, when the network has none (PyTorch).
    """
    from ..evaluate.reconstruction import run_reconstruction_experiment
    from ..features import make_config
    from ..network.build import BuildSettings
    from ..reconstruct import ReconstructionSettings

    out = out or f"{Path(path).resolve()}.eval-recon-{backend}" + (f"-test-{Path(test).name}" if test else "")
    build = BuildSettings(k=k, features=make_config(backend, resolve_stride(stride, path), weights), **prior_settings(prior, hull_vote, depth_surface))
    rep = run_reconstruction_experiment(path, out, build, test_fraction=test_fraction, seed=seed, workers=workers, max_instances=max_instances,
                                        methods=[m.strip() for m in methods.split(",") if m.strip()], test=test,
                                        progress=not quiet, dock_objects=docking_objects, dock_prior=dock_prior,
                                        dock_weight=dock_weight, overwrite=overwrite, pose=pose,
                                        settings=ReconstructionSettings(silhouette=silhouette, depth_transfer=depth_transfer,
                                                                        learned_depth=learned_depth, learned_depth_mirror=learned_depth_mirror,
                                                                        depth_camera=depth_camera,
                                                                        **match_loss_settings(robust_scale, match_quantile)))
    emit({k: v for k, v in rep.items() if k != "per_instance"}, as_json, lambda r: [*_recon_table(r), f"report in {out}"])


def _recon_table(rep: dict) -> list[str]:
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    lines = [f"{rep['class']}: {rep['instances']} test objects (chamfer and depth error over the bbox diagonal)"]
    for m, s in rep["methods"].items():
        if s.get("chamfer") is None and s.get("depth_extent") is not None:
            lines.append(f"  {m:14s} residual {f(s.get('residual_px'), '.2f')} px  depth extent "
                         f"{f(s.get('depth_extent'), '.3f')} (no truth)")
            continue
        lines.append(f"  {m:14s} chamfer {f(s.get('chamfer'), '.4f')}  depth {f(s.get('depth_error'), '.4f')}  "
                     f"rotation {f(s.get('rotation_deg'), '.1f')} deg (mean pitch {f(s.get('tilt_x_deg'), '+.1f')}, "
                     f"yaw {f(s.get('tilt_y_deg'), '+.1f')})  depth scale {f(s.get('depth_scale'), '.2f')} "
                     f"(correlation {f(s.get('depth_correlation'), '.2f')})")
    for m, srcs in (rep.get("learned_depth_source") or {}).items():
        w = rep["methods"].get(m, {}).get("learned_depth_weight")
        lines.append(f"  {m:14s} learned depth: mean share {f(w, '.2f')} ({'; '.join(srcs)})")
    dc = rep.get("depth_camera") or {}
    if dc.get("refitted"):
        lines.append(f"  test cameras refitted with the learned depth: {dc['refitted']} of {dc['of']} "
                     f"(mean turn {f(dc.get('mean_turned_deg'), '.1f')} deg)")
    if rep.get("failures"):
        lines.append(f"  not reconstructed: {len(rep['failures'])} ({', '.join(sorted(rep['failures'])[:5])})")
    return lines


@eval_group.command("dense")
@click.argument("path", metavar="DIR", type=click.Path())
@experiment_options
@click.option("--out", "out", type=click.Path(file_okay=False), default=None,
              help="Report folder [default: DIR.eval-recon-<backend>, shared with eval recon].")
@click.option("--max-instances", type=click.IntRange(min=1), default=None, help="Score only the first N test objects.")
@overwrite_option("dense.json in --out, and its network when built with other settings (the training split and "
                  "network are reused when they match)")
@json_option
@quiet_option
def dense_cmd(path, backend, stride, weights, out, test_fraction, seed, k, max_instances, workers, docking_objects, prior,
              hull_vote, depth_surface, dock_prior, dock_weight, overwrite, as_json, quiet) -> None:
    """Dense correspondence error of the network's matches against truth, by viewpoint difference.

    Every grid point of every test object, against a truth correspondence in each network object
    (fit on shared 3D keypoints, nearest visible surface point; see vvn.evaluate.correspondence).
    """
    from ..evaluate.correspondence import run_correspondence_experiment
    from ..features import make_config
    from ..network.build import BuildSettings

    from ..io import check_output

    out = out or f"{Path(path).resolve()}.eval-recon-{backend}"
    check_output(Path(out) / "dense.json", overwrite)
    build = BuildSettings(k=k, features=make_config(backend, resolve_stride(stride, path), weights), **prior_settings(prior, hull_vote, depth_surface))
    rep = run_correspondence_experiment(path, out, build, test_fraction=test_fraction, seed=seed, workers=workers,
                                        max_instances=max_instances, progress=not quiet, dock_objects=docking_objects,
                                        dock_prior=dock_prior, dock_weight=dock_weight, overwrite=overwrite)
    emit(rep, as_json, lambda r: [*_dense_table(r), f"report in {Path(out) / 'dense.json'}"])


def _dense_table(rep: dict) -> list[str]:
    bins = "  ".join(f"{a:>3}-{b:<3}" for a, b in rep["bins_deg"])
    lines = [f"{rep['class']} ({rep['backend']}), {rep['instances']} test objects; dense match error "
             f"(px of the 150-px frame) by viewpoint difference", f"  {'':22s}{bins}"]

    def row(name, vals, spec):
        lines.append(f"  {name:22s}" + "  ".join(f"{'-':>7}" if v is None else f"{v:7{spec}}" for v in vals))

    row("median error", rep["median_error"], ".1f")
    row("median error visible", rep["median_error_visible"], ".1f")
    row("2D warp error", rep["tps_error"], ".1f")
    row("warp coefficient", rep["warp_coefficient"], ".2f")
    row("warp share", rep["warp_share"], ".2f")
    row("hidden share", rep["hidden_share"], ".2f")
    return lines
