"""The embedded demo: the whole pipeline on a procedural collection, no files or downloads needed.

``run_demo`` makes a procedural collection with ground truth, estimates its cameras from keypoints,
holds out a few models, builds the virtual view network on the rest (grid features, edges, exact
geodesic table), aligns some held-out objects and reconstructs each from its single image (plus its
mirror), scores the reconstructions against the true surfaces, and writes every picture along the way.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .cameras import camera_errors, run_cameras
from .collection import load_collection, save_collection
from . import io as vio
from .errors import VvnError
from .evaluate.protocol import split_by_source, transfer_error
from .evaluate.reconstruction import score_reconstruction
from .features import cached_config
from .features.extract import DEFAULT_BACKEND
from .geometry.rotations import rotation_angle_deg
from .network.align import Aligner
from .network.build import BuildSettings, build_network
from .network.dock import DockSettings
from .network.model import load_network
from .parallel import DEFAULT_WORKERS
from .reconstruct import ReconstructionSettings, flat_reconstruction, reconstruct_from_alignment
from .reconstruct.target_camera import refine_target_camera
from .sources.procedural import make_procedural_collection
from .viz.alignment import alignment_figure
from .viz.pointcloud import save_reconstruction
from .viz.report import demo_report
from .viz.sheets import contact_sheet, save_png

__all__ = ["DemoSettings", "run_demo"]


@dataclass(frozen=True)
class DemoSettings:
    """Settings of the demo.

    Attributes
    ----------
    class_name : procedural class; instances : collection size; seed : every random choice.
    test_models : held-out models; reconstructions : how many of them are aligned and reconstructed.
    build : the network build (k, features, warp prior); dock : the docking settings (number of
        objects, prior); reconstruction : the reconstruction settings; workers : precompute
        processes. backend : the descriptors when ``build.features`` is None (the default), at the
        demo collection's stride (:func:`vvn.features.default_stride`: 6 for the cars, 3 for thin
        classes such as the chair); a ``build.features`` given wins. The paper's priors:
        ``DemoSettings(build=BuildSettings(prior="tps"), dock=DockSettings(prior="box"),
        reconstruction=ReconstructionSettings())``.

    The default reconstruction is the library's (``ReconstructionSettings()``): its learned depth
    (beyond the paper) is automatic, the class prior the package ships
    (:func:`vvn.reconstruct.learned_depth.packaged_prior`: a U-Net trained on renders of 100
    procedural cars of another seed, none of the demo's) weighed per object by its error on the
    demo's network images; for a class without one, or a collection of the prior's own seed, the
    demo says so and reconstructs without it. A fixed ``learned_depth`` W > 0 installs the prior in
    the demo's network and moves every object's points W of the way.
    """

    class_name: str = "car"
    instances: int = 120
    seed: int = 0
    test_models: int = 6
    reconstructions: int = 2
    build: BuildSettings = BuildSettings()
    dock: DockSettings = DockSettings()
    reconstruction: ReconstructionSettings = ReconstructionSettings()
    workers: int = DEFAULT_WORKERS
    backend: str = DEFAULT_BACKEND


def run_demo(out: str | os.PathLike, settings: DemoSettings = DemoSettings(), *, overwrite: bool = False,
             log: Callable[[str], None] = print, progress: bool = True) -> dict[str, Any]:
    """Run the pipeline into ``out``; returns (and writes to ``out/summary.json``) a summary.

    An existing ``out`` is refused unless ``overwrite`` (and then only a previous demo output is replaced).
    """
    final = Path(out)
    if final.is_dir() and any(final.iterdir()) and overwrite:
        if not (final / "summary.json").exists() and not (final / "collection").exists():
            raise VvnError(f"{final}: not a previous demo output; refusing to delete it (choose another --out)")
    # written in place (the network records its collection's path); a failure restores the old one
    with vio.replace_dir(final, overwrite=overwrite) as work:
        return _run(work, settings, log, progress)


def _run(out: Path, st: DemoSettings, log: Callable[[str], None], progress: bool) -> dict[str, Any]:
    """The demo's steps, writing into the folder ``out``."""
    t0 = time.perf_counter()
    summary: dict[str, Any] = {"class": st.class_name, "instances": st.instances, "seed": st.seed}

    log(f"[1/6] procedural {st.class_name} collection: {st.instances} instances")
    col = make_procedural_collection(st.class_name, st.instances, seed=st.seed, progress=progress)
    cdir = save_collection(col, out / "collection", overwrite=True)
    save_png(contact_sheet(col, max_instances=32), out / "collection.png")

    log("[2/6] cameras from keypoints (factorization with missing data)")
    cam = run_cameras(cdir, seed=st.seed)
    summary["cameras"] = {k: cam[k] for k in ("instances", "median_rotation_error_deg", "p90_rotation_error_deg") if k in cam}
    col = load_collection(cdir)
    errs = camera_errors(col, {i.id: i.camera for i in col.instances})["errors_deg"]
    cam_plot = {"azimuth_deg": np.array([col[i].truth.azimuth for i in errs]), "error_deg": np.array(list(errs.values()))}

    split = split_by_source(col, st.test_models / len(col.source_ids), seed=st.seed)
    by_id = {i.id: i for i in col.instances}
    train = col.subset([by_id[i] for i in split.train if by_id[i].camera is not None], split="train")
    tdir = save_collection(train, out / "train", overwrite=True)
    summary["split"] = {"train_instances": len(train), "test_models": split.test_sources}

    build = st.build if st.build.features is not None else replace(st.build, features=cached_config(tdir, st.backend))
    log(f"[3/6] network on {len(train)} training images and their mirrors ({build.features.backend} features, "
        f"stride {build.features.stride}, k={build.k})")
    net_dir = build_network(tdir, out / "network", build, workers=st.workers, overwrite=True, progress=progress)

    rec_settings = _install_depth_prior(net_dir, st, summary, log)
    net = load_network(net_dir, mmap=True, edges=True)
    if rec_settings.learned_depth_auto:
        _auto_depth_summary(net, summary, log)
    summary["network"] = {"objects": net.num_objects, "nodes": net.num_nodes, "edges": int(len(net.edge_src)),
                          "k": int(net.settings["k"]), "alpha": net.alpha}

    tests = [by_id[i] for i in split.test if by_id[i].camera is not None][: st.reconstructions]
    log(f"[4/6] aligning {len(tests)} held-out object(s) to every network object")
    aligner = Aligner(net_dir, st.dock)
    aligned, refits = {}, {}
    for inst in tests:  # docked with the keypoint camera refitted with the learned depth; the mirror with the mirrored one
        refit = refits[inst.id] = refine_target_camera(aligner.network, inst.image, inst.mask, inst.keypoints,
                                                       inst.camera, mode=rec_settings.depth_camera,
                                                       class_name=col.class_name, depth_prior=lambda: aligner.depth_prior)
        if not refit.why_off:  # the docking camera (unless "plane") and the hidden side's symmetry plane
            log(f"      {inst.id}: camera refitted with the learned depth at its keypoints (turned "
                f"{refit.turned_deg:.1f} deg)")
        aligned[inst.id] = aligner.align_views(inst.image, inst.mask, refit.docking_rotation(inst.camera),
                                               test_id=inst.id)
        alignment_figure(aligned[inst.id][0], out / f"alignment_{inst.id}.png", test_image=inst.image, network=net,
                         collection=train)

    summary["reconstructions"], clouds = _reconstruct(out, tests, aligner, aligned, col, log, rec_settings, refits)
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    vio.write_json(out / "summary.json", summary, default=float, nonfinite_as_null=True)
    align_errs = {inst.id: _transfer_errors(aligned[inst.id][0].original, inst, net, by_id) for inst in tests}
    report = demo_report(out, summary, camera_errors=cam_plot, alignment_errors=align_errs, clouds=clouds)
    log(f"done in {summary['seconds']} s: open {report} (pictures in {out}/: collection.png, alignment_*.png, recon_*/)")
    return summary


def _install_depth_prior(net_dir: Path, st: DemoSettings, summary: dict, log) -> ReconstructionSettings:
    """With a fixed ``st.reconstruction.learned_depth`` W > 0: the packaged class prior installed in
    the network (recorded in ``summary["learned_depth"]``), or the settings without the learned depth
    when the class has none or the prior saw this collection's models. The automatic one (the
    default) needs no install (:func:`_auto_depth_summary` records it); 0 is recorded as off."""
    from dataclasses import replace

    from .reconstruct.learned_depth import DepthNet, depth_net_refusal, install_depth_net, packaged_prior

    rs = st.reconstruction
    if rs.learned_depth_auto or rs.learned_depth_share <= 0:
        if not rs.learned_depth_auto:
            summary["learned_depth"] = {"weight": 0.0, "why_off": "--learned-depth 0"}
        return rs
    prior = packaged_prior(st.class_name)
    dn = DepthNet.load(prior) if prior is not None else None
    why = f"no class prior is packaged for {st.class_name!r}" if dn is None else depth_net_refusal(dn, net_dir)
    if why is not None:
        log(f"      learned depth off: {why}")
        summary["learned_depth"] = {"weight": 0.0, "why_off": why}
        return replace(rs, learned_depth=0.0)
    install_depth_net(net_dir, prior, overwrite=True)
    info = dn.info
    summary["learned_depth"] = {"weight": rs.learned_depth, "mirror": rs.learned_depth_mirror, "prior": prior.name,
                                **{k: info.get(k) for k in ("class", "procedural", "procedural_seed", "views", "epochs")}}
    log(f"      learned depth {rs.learned_depth:g}: the packaged prior ({info.get('procedural')} procedural "
        f"{info.get('class')} models of seed {info.get('procedural_seed')}, none of this collection's)")
    return rs


def _auto_depth_summary(net, summary: dict, log) -> None:
    """``summary["learned_depth"]`` of the automatic learned depth: which net, its error on the
    network's images (:func:`vvn.reconstruct.learned_depth.auto_depth_net`); each reconstruction adds
    its weight."""
    from .reconstruct.learned_depth import auto_depth_net

    auto = auto_depth_net(net)
    err = {} if auto.error is None else {"network_error_rms": auto.error["rms"],
                                         "network_error_correlation": auto.error["correlation"]}
    if auto.net is None:
        log(f"      learned depth off: {auto.why_off}")
        summary["learned_depth"] = {"weight": "auto", "why_off": auto.why_off, **err}
        return
    info = auto.net.info
    summary["learned_depth"] = {"weight": "auto", "source": auto.source, **err,
                                **{k: info.get(k) for k in ("class", "procedural", "procedural_seed", "views", "epochs")}}
    log(f"      learned depth auto: the {'packaged prior' if auto.source == 'prior' else 'network net'} "
        f"({info.get('procedural')} procedural {info.get('class')} models of seed {info.get('procedural_seed')}, none "
        f"of this collection's), error {np.sqrt(auto.mse):.3f} box heights on the network's images")


def _transfer_errors(a, inst, net, by_id) -> dict[str, np.ndarray]:
    """Keypoint-transfer error (paper eq. 5) of one test alignment against every original network
    object, with the pair's true viewpoint difference (truth only scores and bins)."""
    kp = (np.asarray(inst.keypoints, float) - a.feature_offset) * a.feature_scale
    vp, err = [], []
    for j, iid in enumerate(net.instance_ids):
        if net.mirrored[j]:
            continue
        vp.append(float(rotation_angle_deg(inst.truth.camera.R @ by_id[iid].truth.camera.R.T)))
        err.append(transfer_error(a.positions, kp, a.location[j], np.asarray(net.keypoints[j])))
    return {"viewpoint_deg": np.array(vp), "error_px": np.array(err)}


def _reconstruct(out: Path, tests, aligner, aligned, col, log,
                 settings: ReconstructionSettings = ReconstructionSettings(),
                 refits: dict | None = None) -> tuple[list[dict[str, Any]], dict[str, tuple]]:
    """Steps 5-6: reconstruction of each held-out object from its one image (the step-4 alignments
    of it and its mirror, docked with the cameras of ``refits``), scored against truth; also returns
    {id: (points, colours, mirror flags)}."""
    log("[5/6] reconstruction by network-centred factorization (image + mirror + virtual views)")
    rows, clouds = [], {}
    for inst in tests:
        alignment, descriptors = aligned[inst.id]
        refit = (refits or {}).get(inst.id)
        rec = reconstruct_from_alignment(aligner.network, alignment, inst.image, settings, descriptors=descriptors,
                                         class_name=col.class_name, mask=inst.mask, camera_refit=refit)
        files = save_reconstruction(rec, out / f"recon_{inst.id}", image=inst.image)
        full = score_reconstruction(rec, inst.truth)
        flat = score_reconstruction(flat_reconstruction(rec), inst.truth)
        rows.append({"instance": inst.id, "points": int(len(rec.points)),
                     "learned_depth_weight": float(rec.learned_depth_weight),
                     "depth_camera": None if refit is None else refit.to_json(),
                     "files": {k: str(v) for k, v in files.items()},
                     "full": full.to_json(), "flat": flat.to_json()})
        clouds[inst.id] = (rec.points, rec.colours, rec.mirror)
    log("[6/6] shape error against the true visible surface (over the bounding-box diagonal)")
    for r in rows:
        log(f"  {r['instance']}: chamfer {r['full']['chamfer']:.4f} (flat {r['flat']['chamfer']:.4f}), "
            f"depth error {r['full']['depth_error']:.4f} (flat {r['flat']['depth_error']:.4f})")
    return rows, clouds
