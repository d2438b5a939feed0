"""Alignment evaluation with the paper's protocol (section 5.1, eq. 5, figures 4-6).

``evaluate_alignment`` reproduces the experiment on one collection (with ground truth, or real
photos: then the bins come from the keypoint-estimated cameras) or on a training collection and a
separate test collection (``test=``, see :func:`evaluate_alignment`):

1. Cameras are estimated from keypoints for the whole collection when absent (``vvn cameras``); the
   test objects' keypoint cameras are the paper's "ground-truth camera" setting and the test
   keypoints serve nothing else. True cameras only bin the evaluation.
2. The collection is split by source model (:func:`vvn.evaluate.protocol.split_by_source`).
3. The network is built on the training split (instances and mirrors) with the ESTIMATED cameras.
4. Every test object is matched to every training object (originals; the mirrors are network nodes
   but are not scored) by each method, all on the same grid, features and masks:

   - ``nn``: euclidean nearest neighbour in descriptor space;
   - ``siftflow``: SIFT flow (:mod:`vvn.baselines.siftflow`) on the preprocessed frames (dense SIFT
     per pixel) for ``sift``; on the grid descriptors for deep features; on a sample of pairs
     stratified by bin (``siftflow_pairs`` per bin);
   - ``vvn``: the network, docked with the test object's keypoint-estimated camera;
   - ``vvn_pred_pose``: docked with the top-1 bin of the 24-bin pose classifier learned on the
     training split (labels: the training objects' estimated rotations, the network's frame);
     ``vvn_pred_pose_top2`` / ``_top4``: per test object, the best (lowest mean error over its pairs)
     of the top-2 / top-4 predicted bins, the paper's oracle selection among hypotheses.

5. Errors are means per 30-degree bin of the TRUE viewpoint difference. Pose accuracy is measured
   against the bin of the test object's keypoint-estimated camera (the frame the classifier predicts
   in).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import io as vio
from ..baselines.nn import nearest_neighbor_indices
from ..baselines.siftflow import dense_sift, siftflow_match, siftflow_match_grid
from ..collection import Collection, load_collection
from ..errors import VvnError
from ..features.extract import FeatureConfig
from ..features.grid import preprocess
from ..network.align import Aligner, feature_box
from ..network.build import BuildSettings
from ..network.depth_prior import network_prior_summary
from ..network.dock import DockSettings
from ..pose import POSE_FILE, azimuth_bin, fit_network_pose, load_network_pose, pose_descriptor, topk_accuracy
from ..progress import bar as progress_bar
from ..reconstruct.target_camera import check_depth_camera, refine_target_camera
from ..viz.alignment import alignment_figure
from ..viz.report import alignment_report
from ..parallel import DEFAULT_WORKERS
from .protocol import BINS_DEG, DEFAULT_SPLIT_SEED, DEFAULT_TEST_FRACTION, bin_index, bin_means, transfer_error
from .crosscams import cameras_in_frame, remap_keypoints, rename_keypoints, training_shape
from .setup import prepare_full_network, prepare_network

__all__ = ["METHODS", "AlignEvalSettings", "evaluate_alignment", "plot_alignment_curves"]

METHODS = ("nn", "siftflow", "vvn", "vvn_pred_pose", "vvn_pred_pose_top2", "vvn_pred_pose_top4")


@dataclass(frozen=True)
class AlignEvalSettings:
    """Settings of the alignment evaluation.

    Attributes
    ----------
    build : the network build on the training split (k, features: backend, stride, weights, ...).
    methods : which of :data:`METHODS` to run.
    test_fraction : share of source models held out; seed : split and sampling seed.
    siftflow_pairs : SIFT flow pairs per viewpoint bin (a stratified sample).
    workers : processes for the network precompute.
    examples : test objects drawn as example alignment figures.
    dock_rule : docking rule, "cheapest_incoming" (the paper's) or "all" (see vvn.network.dock).
    dock_objects : docking objects, nearest in pose (default 5 as :class:`vvn.network.dock.DockSettings`;
        the paper's 10 is a setting).
    dock_alpha_scale : the docking prior's weight relative to the network's alpha
        (:class:`vvn.network.dock.DockSettings` ``alpha_scale``; 1 = the paper; None = its default).
    dock_prior : the docking prior, "box" (the paper), "depth" or "auto" (default: the network's kind;
        ``DockSettings.prior``).
    keypoints : score only these keypoint names (e.g. those another collection also has); None: all.
    rename : ``(old, new)`` pairs renaming the separate test collection's keypoints to the training
        collection's names before they are shared (applied at once: ``a=b,b=a`` swaps). The car photos
        name left/right as the car's own sides, the PASCAL3D+ CAD front lights and wheels as seen by
        a viewer facing the car's front: ``--rename`` swaps those names (docs/real-photos.md).
    depth_camera : "off" (default, the paper's protocol) docks each test object with its keypoint
        camera; "auto" with that camera refitted to its keypoints and the learned depth at them where
        the network's automatic learned depth is on (:func:`vvn.reconstruct.target_camera.refine_target_camera`):
        the alignment ``vvn eval recon`` reconstructs from by default ("plane" docks as "off"). On
        the procedural tuning cars the refitted camera transfers keypoints better near the view and
        worse far from it (docs/fidelity.md section 2p).
    """

    build: BuildSettings = BuildSettings()
    methods: tuple[str, ...] = METHODS
    test_fraction: float = DEFAULT_TEST_FRACTION
    seed: int = DEFAULT_SPLIT_SEED
    siftflow_pairs: int = 20
    workers: int = DEFAULT_WORKERS
    examples: int = 2
    dock_rule: str = DockSettings.rule
    dock_objects: int = DockSettings.objects
    dock_alpha_scale: float | None = DockSettings.alpha_scale
    dock_prior: str = DockSettings.prior
    keypoints: tuple[str, ...] | None = None
    rename: tuple[tuple[str, str], ...] | None = None
    depth_camera: str = "off"

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise VvnError(f"unknown method(s) {bad}; known: {', '.join(METHODS)}")
        check_depth_camera(self.depth_camera)


@dataclass
class _Obj:
    """Grid features and keypoints of one object in its features' resized frame."""

    id: str
    positions: np.ndarray  # (M, 2)
    descriptors: np.ndarray  # (M, D)
    keypoints: np.ndarray  # (Z, 2) resized frame
    true_R: np.ndarray  # (3, 3) true rotation (estimated when no truth)
    est_R: np.ndarray | None
    box: np.ndarray = field(default_factory=lambda: np.zeros(4))
    feature: Any = None  # GridFeatures for test objects


def _network_objects(net, by_id: dict, ref_R) -> dict[str, _Obj]:
    """Training objects (originals only) as stored in the network, with the rotations that bin
    the pairs (``ref_R(instance)``: the true ones, or the estimated ones without truth)."""
    out = {}
    for j, oid in enumerate(net.object_ids):
        if net.mirrored[j]:
            continue
        a, b = int(net.offsets[j]), int(net.offsets[j + 1])
        out[oid] = _Obj(oid, np.asarray(net.positions[a:b]), np.asarray(net.descriptors[a:b], np.float32),
                        np.asarray(net.keypoints[j]), ref_R(by_id[oid]), np.asarray(net.rotations[j]),
                        np.asarray(net.boxes[j]))
    return out


def evaluate_alignment(
    collection: str | os.PathLike,
    out: str | os.PathLike,
    settings: AlignEvalSettings = AlignEvalSettings(),
    *,
    test: str | os.PathLike | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Run the alignment experiment; write the report under ``out``.

    Without ``test`` the collection is split by source model (test fraction and seed of the
    settings). With ``test`` (another collection of the same class) the network is built on the
    whole ``collection`` and the test objects are ``test``'s, their cameras resected from their own
    keypoints against the training collection's mean shape (:mod:`vvn.evaluate.crosscams`); only
    the keypoint names both collections have are scored. Pairs are binned by the true viewpoint
    difference when every object involved has truth, else by the estimated cameras' difference
    (``bins_from`` in the report).

    Returns the report dictionary (also written to ``out/report.json``, and as a page with the plot
    and example figures to ``out/report.html``): ``bins_deg``, ``methods``
    (one mean error per bin per method, None for an empty bin; the collection is one class), ``pairs``, ``pose_accuracy`` (top1/top2/top4), the split, counts and timings.
    An existing report is refused unless ``overwrite``; the training split and network in ``out``
    are reused when their settings match (a network of other settings is rebuilt with ``overwrite``,
    else refused). A folder ``out`` made by a failing run is removed again.
    """
    vio.check_output(Path(out) / "report.json", overwrite)
    with vio.work_dir(out):
        return _evaluate_alignment(collection, out, settings, test=test, progress=progress, overwrite=overwrite)


def _evaluate_alignment(collection, out, settings: AlignEvalSettings, *, test=None, progress: bool,
                        overwrite: bool = False) -> dict[str, Any]:
    t0 = time.perf_counter()
    cpath = Path(collection)
    out = Path(out)
    st = settings
    test_info: dict[str, Any] = {}
    if test is None:
        prep = prepare_network(cpath, out, st.build, test_fraction=st.test_fraction, seed=st.seed,
                               workers=st.workers, progress=progress, overwrite=overwrite)
        col, split, train_col, net_dir = prep.collection, prep.split, prep.train, prep.net_dir
        by_id = {i.id: i for i in col.instances}
        test_insts = [by_id[i] for i in split.test]
        bins_from = "truth" if col.has_truth else "estimated cameras"
    else:
        prep = prepare_full_network(cpath, out, st.build, workers=st.workers, progress=progress, overwrite=overwrite)
        col, split, train_col, net_dir = prep.collection, prep.split, prep.train, prep.net_dir
        by_id = {i.id: i for i in col.instances}
        tcol_raw = rename_keypoints(load_collection(test), st.rename)
        shared_names = [n for n in col.keypoint_names if n in set(tcol_raw.keypoint_names)]
        if len(shared_names) < 3:
            raise VvnError(f"{test}: shares {len(shared_names)} keypoint name(s) with {cpath} ({shared_names}); "
                           "cameras in the training frame need >= 3")
        tcol = remap_keypoints(tcol_raw, col.keypoint_names)
        tc = cameras_in_frame(tcol, training_shape(col, seed=st.seed))
        test_insts = [replace(i, camera=tc["cameras"][i.id]) for i in tcol.instances]
        bins_from = "truth" if (col.has_truth and tcol.has_truth) else "estimated cameras"
        rms = [v for v in tc["rms"].values() if np.isfinite(v)]
        test_info = {"test_collection": str(test), "shared_keypoints": shared_names,
                     "renamed": [list(p) for p in st.rename] if st.rename else None,
                     "test_camera_rms_median": float(np.median(rms)) if rms else None,
                     "test_cameras": "resected against the training collection's mean shape (its frame)"}
    if bins_from == "truth":
        def ref_R(inst):
            return inst.truth.camera.R
    else:
        def ref_R(inst):
            return inst.camera.R
    aligner = Aligner(net_dir, DockSettings(objects=st.dock_objects, rule=st.dock_rule,
                                            alpha_scale=st.dock_alpha_scale, prior=st.dock_prior))
    net = aligner.network
    train = _network_objects(net, by_id, ref_R)
    t_build = time.perf_counter() - t0

    # ---- test objects
    tests: list[_Obj] = []
    skipped = []
    for inst in test_insts:
        iid = inst.id
        if inst.camera is None:
            skipped.append(iid)
            continue
        f = aligner.features(inst.image, inst.mask)
        refit = refine_target_camera(net, inst.image, inst.mask, inst.keypoints, inst.camera, mode=st.depth_camera,
                                     class_name=col.class_name, depth_prior=lambda: aligner.depth_prior)
        tests.append(_Obj(iid, f.positions, f.descriptors, f.to_resized(inst.keypoints), ref_R(inst),
                          refit.docking_rotation(inst.camera), feature_box(f, inst.mask), f))
    if not tests:
        raise VvnError(f"{test or cpath}: no test instance with an estimated camera")
    test_by_id = {i.id: i for i in test_insts}
    if st.keypoints is not None:  # score only the named keypoints
        unknown = [n for n in st.keypoints if n not in col.keypoint_names]
        if unknown:
            raise VvnError(f"--keypoints: {unknown} not among {cpath}'s keypoints ({', '.join(col.keypoint_names)})")
        drop = np.array([n not in st.keypoints for n in col.keypoint_names])
        for t in tests:
            t.keypoints = np.where(drop[:, None], np.nan, t.keypoints)

    # ---- pose classifier on the training split
    want_pose = any(m.startswith("vvn_pred_pose") for m in st.methods)
    pose_acc = None
    top_rots = {}
    if want_pose:
        if (Path(net_dir) / POSE_FILE).exists():  # trained by the network build on the same objects
            clf = load_network_pose(net_dir)
        else:
            clf = fit_network_pose(net, [by_id[i].source_id for i in net.instance_ids], seed=st.seed)
        Xt = np.array([pose_descriptor(t.positions, t.descriptors, t.feature.size) for t in tests])
        top, rots = clf.predict_topk(Xt, k=4)
        pose_acc = topk_accuracy(top, np.array([azimuth_bin(t.est_R) for t in tests]))
        top_rots = {t.id: rots[n] for n, t in enumerate(tests)}

    # ---- pairs and bins
    train_list = list(train.values())
    bins = {(t.id, r.id): bin_index(t.true_R, r.true_R) for t in tests for r in train_list}
    errors: dict[str, dict[tuple[str, str], float]] = {m: {} for m in st.methods}
    obj_index = {oid: j for j, oid in enumerate(net.object_ids)}

    def _vvn_errors(t: _Obj, R: np.ndarray) -> dict[tuple[str, str], float]:
        a = aligner.align_features(t.positions, t.descriptors, t.box, R, test_id=t.id)
        res = {}
        for r in train_list:
            j = obj_index[r.id]
            res[(t.id, r.id)] = transfer_error(t.positions, t.keypoints, a.location[j], r.keypoints)
        return res

    t1 = time.perf_counter()
    for t in progress_bar(tests, desc=f"eval {col.class_name}", unit="obj", progress=progress):
        if "nn" in st.methods:
            for r in train_list:
                idx = nearest_neighbor_indices(t.descriptors, r.descriptors)
                errors["nn"][(t.id, r.id)] = transfer_error(t.positions, t.keypoints, r.positions[idx], r.keypoints)
        if "vvn" in st.methods:
            errors["vvn"].update(_vvn_errors(t, t.est_R))
        if want_pose:
            hyp = [_vvn_errors(t, R) for R in top_rots[t.id] if np.all(np.isfinite(R))]
            for m, k in (("vvn_pred_pose", 1), ("vvn_pred_pose_top2", 2), ("vvn_pred_pose_top4", 4)):
                if m not in st.methods:
                    continue
                cand = hyp[:k]
                means = [np.nanmean(list(h.values())) if np.isfinite(list(h.values())).any() else np.inf for h in cand]
                errors[m].update(cand[int(np.argmin(means))])
    t_methods = time.perf_counter() - t1

    sf_pairs = 0
    if "siftflow" in st.methods:
        sample = _stratified_pairs(bins, st.siftflow_pairs, st.seed)
        sf_pairs = len(sample)
        errors["siftflow"] = _siftflow_errors(sample, tests, train, {**by_id, **test_by_id}, aligner.feature_config,
                                              progress)

    keys = list(bins)
    report: dict[str, Any] = {
        "class": col.class_name,
        "collection": str(cpath),
        "backend": aligner.feature_config.backend,
        "stride": aligner.feature_config.stride,
        "bins_deg": [list(b) for b in BINS_DEG],
        "methods": {},
        "pairs": len(keys),
        "pairs_per_bin": [int(sum(1 for k in keys if bins[k] == b)) for b in range(len(BINS_DEG))],
        "siftflow_pairs": sf_pairs,
        "pose_accuracy": pose_acc,
        "bins_from": bins_from,
        "keypoints_scored": list(st.keypoints) if st.keypoints is not None else list(col.keypoint_names),
        **({"test": test_info} if test_info else {}),
        "split": {"train_models": split.train_sources, "test_models": split.test_sources,
                  "train_instances": len(train_col), "test_instances": len(tests), "test_skipped_no_camera": skipped},
        "network": {"objects": net.num_objects, "nodes": net.num_nodes, "k": int(net.settings["k"]),
                    "dock_rule": st.dock_rule, "dock_objects": st.dock_objects,
                    "dock_alpha_scale": st.dock_alpha_scale, "dock_prior": aligner.dock_settings.prior,
                    "dock_weight": aligner.dock_settings.weight,
                    **network_prior_summary(net.settings)},
        "timings_s": {"cameras_network": round(t_build, 2), "methods": round(t_methods, 2)},
    }
    for m in st.methods:
        ks = list(errors[m])
        report["methods"][m] = bin_means(np.array([errors[m][k] for k in ks]), np.array([bins[k] for k in ks]))
    report["timings_s"]["total"] = round(time.perf_counter() - t0, 2)

    # ---- artifacts: per-pair errors, plot, example figures
    vio.write_npz(
        out / "pair_errors.npz",
        compressed=True,
        test=np.array([k[0] for k in keys]), train=np.array([k[1] for k in keys]),
        bin=np.array([bins[k] for k in keys]),
        **{m: np.array([errors[m].get(k, np.nan) for k in keys]) for m in st.methods},
    )
    plot_alignment_curves(report, out / "alignment_error.png")
    _example_figures(aligner, tests[: st.examples], {**by_id, **test_by_id}, train_col, out)
    vio.write_json(out / "report.json", report, default=float, nonfinite_as_null=True)
    alignment_report(out, report, examples=[t.id for t in tests[: st.examples]])
    return report


def _stratified_pairs(bins: dict, per_bin: int, seed: int) -> list[tuple[str, str]]:
    rng = np.random.default_rng(seed)
    keys = sorted(bins)
    out = []
    for b in range(len(BINS_DEG)):
        kb = [k for k in keys if bins[k] == b]
        if kb:
            sel = rng.choice(len(kb), size=min(per_bin, len(kb)), replace=False)
            out.extend(kb[i] for i in sorted(sel))
    return out


def _siftflow_errors(sample, tests, train, by_id, config: FeatureConfig, progress: bool) -> dict:
    tmap = {t.id: t for t in tests}
    out = {}
    dense: dict[str, tuple] = {}
    height = int(tests[0].feature.size[0])

    def frame(iid: str):
        if iid not in dense:
            inst = by_id[iid]
            p = preprocess(inst.image, inst.mask, height)
            dense[iid] = (dense_sift(p.image), p.mask)
        return dense[iid]

    for tid, rid in progress_bar(sample, desc="siftflow", unit="pair", progress=progress):
        t, r = tmap[tid], train[rid]
        if config.backend == "sift":
            da, ma = frame(tid)
            db, mb = frame(rid)
            matched = siftflow_match(da, ma, db, mb, t.positions, normalize=False)
        else:
            idx = siftflow_match_grid(t.positions, t.descriptors, r.positions, r.descriptors, config.stride)
            matched = r.positions[idx]
        out[(tid, rid)] = transfer_error(t.positions, t.keypoints, matched, r.keypoints)
    return out


def plot_alignment_curves(report: dict[str, Any], path: str | os.PathLike, title: str | None = None) -> Path:
    """Mean keypoint-transfer error against viewpoint difference, one line per method (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centers = [(a + b) / 2 for a, b in report["bins_deg"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    styles = {"nn": ("tab:gray", "o"), "siftflow": ("tab:orange", "s"), "vvn": ("tab:blue", "D"),
              "vvn_pred_pose": ("tab:green", "^"), "vvn_pred_pose_top2": ("tab:olive", "v"),
              "vvn_pred_pose_top4": ("tab:cyan", "<")}
    for m, vals in report["methods"].items():
        y = [np.nan if v is None else v for v in vals]
        c, mk = styles.get(m, (None, "x"))
        ax.plot(centers, y, marker=mk, color=c, label=m)
    ax.set_xticks(centers, [f"{a}-{b}" for a, b in report["bins_deg"]])
    ax.set_xlabel("viewpoint difference (degrees)")
    ax.set_ylabel("keypoint transfer error (px, 150-px frame)")
    ax.set_title(title or f"{report.get('class', '')} ({report.get('backend', '')}): alignment error")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    try:
        with vio.atomic_write(path) as f:
            fig.savefig(f, format="png", metadata={"Software": None})
    finally:
        plt.close(fig)
    return path


def _example_figures(aligner, tests: Sequence[_Obj], by_id, train_col: Collection, out: Path) -> None:
    """Alignment figures (test image and its mirror, docked with the keypoint camera) of a few tests."""
    for t in tests:
        inst = by_id[t.id]
        res = aligner.align_image(inst.image, inst.mask, t.est_R, test_id=t.id)
        alignment_figure(res, out / f"alignment_{t.id}.png", test_image=inst.image, network=aligner.network,
                         collection=train_col)
