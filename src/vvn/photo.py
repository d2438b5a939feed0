"""Photo-only test time: a photo, nothing else, through segmentation, pose, alignment and reconstruction.

``vvn reconstruct NET --image photo.jpg`` and ``vvn align NET --image photo.jpg`` run this stage:

1. **Mask** (:func:`load_photo`): the given ``--mask``; else GrabCut inside ``--box`` X,Y,W,H; else
   GrabCut on the whole image with a border prior (:mod:`vvn.segment`). A box outside the image, an
   empty GrabCut result or an image without a distinct object (one flat colour, or GrabCut keeping
   nearly the whole image) is a :class:`vvn.errors.VvnError`.
2. **Pose hypotheses** (:func:`pose_hypotheses`): the given ``--viewpoint``; else the top
   ``hypotheses`` bins of the network's 24-bin pose classifier (``NET/pose.npz``, trained by
   ``vvn network build``: :func:`vvn.pose.train_network_pose`), each with its bin's mean training
   rotation.
3. **Alignment** of the photo and its mirror for each hypothesis (grid features computed once), and
   **reconstruction** from each; the hypothesis with the highest score of the :class:`ChoiceRule`
   is kept (:func:`run_photo`). A rule weighs three measures of each hypothesis ``k``: the
   classifier's probability ``p_k``, the reconstruction residual ``r_k`` (RMS reprojection error
   of the factorization, pixels of the 150-px frames) and the docking cost ``c_k`` (mean cost of
   the docking edges of the photo and its mirror: how much the docking objects of that pose look
   like the photo)::

       score_k = prior * log p_k - residual * (r_k / min r - 1) - docking * (c_k / min c - 1)

   :data:`CHOICE_RULES` names the rules (``"combined"``, the default, chosen on training photos:
   the classifier's log probability minus 8 times the relative residual excess; ``"classifier"``:
   the top bin; ``"lowest_residual"``: the residual alone, the issue's first rule). The report says
   which hypothesis was kept, by which rule, and lists every hypothesis's measures and score.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .collection import read_image
from .errors import VvnError
from .segment import GrabCutSettings, check_box, grabcut_in_box, grabcut_whole_image

__all__ = ["Photo", "PoseHypothesis", "PhotoResult", "ChoiceRule", "CHOICE_RULES", "DEFAULT_CHOICE", "load_photo",
           "photo_from_arrays", "pose_hypotheses", "run_photo", "parse_box"]


@dataclass(frozen=True)
class Photo:
    """A test photo and its mask.

    Attributes
    ----------
    image : (H, W, 3) uint8 RGB; mask : (H, W) bool foreground.
    mask_source : "given", "grabcut-box" or "grabcut-border".
    box : (x, y, w, h) the box given, or None.
    name : the photo's name (file stem).
    """

    image: np.ndarray
    mask: np.ndarray
    mask_source: str
    box: tuple[float, float, float, float] | None = None
    name: str = "photo"


@dataclass(frozen=True)
class PoseHypothesis:
    """One viewpoint tried for a photo.

    Attributes
    ----------
    rotation : (3, 3) object -> camera.
    source : "given" (--viewpoint) or "classifier".
    bin : the classifier's azimuth bin (None when given); probability : its probability (None when given).
    """

    rotation: np.ndarray
    source: str
    bin: int | None = None
    probability: float | None = None

    def to_json(self) -> dict[str, Any]:
        from .geometry.rotations import rotation_to_viewpoint

        az, el, th = rotation_to_viewpoint(self.rotation)
        return {"source": self.source, "bin": self.bin, "probability": self.probability,
                "viewpoint": [round(float(az), 2), round(float(el), 2), round(float(th), 2)]}


@dataclass(frozen=True)
class ChoiceRule:
    """How the kept pose hypothesis is chosen: the highest ``score`` (module docstring).

    Attributes
    ----------
    name : the rule's name (reports); prior : weight of ``log p_k``; residual : weight of the
    relative residual excess ``r_k / min r - 1``; docking : weight of the relative docking-cost
    excess ``c_k / min c - 1``. All >= 0, not all 0.
    """

    name: str
    prior: float = 0.0
    residual: float = 0.0
    docking: float = 0.0

    def __post_init__(self) -> None:
        w = (self.prior, self.residual, self.docking)
        if not all(np.isfinite(w)) or min(w) < 0 or max(w) == 0:
            raise VvnError(f"pose choice rule {self.name!r}: weights must be >= 0 and not all 0, got {w}")

    def scores(self, probability: np.ndarray, residual: np.ndarray, docking: np.ndarray) -> np.ndarray:
        """(K,) score of each hypothesis (-inf where a used measure is not finite: a failed one).

        Parameters
        ----------
        probability, residual, docking : (K,) the hypotheses' classifier probabilities, residuals
            and docking costs (NaN where unknown).
        """
        p, r, c = (np.asarray(a, np.float64) for a in (probability, residual, docking))
        out = np.zeros(len(p))
        with np.errstate(divide="ignore", invalid="ignore"):
            for w, term in ((self.prior, np.log(p)), (self.residual, -_excess(r)), (self.docking, -_excess(c))):
                if w:
                    out = out + w * term
        return np.where(np.isfinite(out), out, -np.inf)

    def describe(self) -> str:
        """One line: the rule's name and score, e.g. ``combined: highest 1 log p - 2 (r / min r - 1)``."""
        terms = [(self.prior, "log p"), (-self.residual, "(r / min r - 1)"), (-self.docking, "(c / min c - 1)")]
        text = ""
        for w, t in terms:
            if w:
                sign = "-" if w < 0 else "+"
                text += (f"{'-' if w < 0 else ''}" if not text else f" {sign} ") + f"{abs(w):g} {t}"
        return f"{self.name}: highest {text}"


def _excess(x: np.ndarray) -> np.ndarray:
    """(K,) ``x / min(x) - 1`` over the finite entries (NaN elsewhere)."""
    ok = np.isfinite(x)
    if not ok.any():
        return np.full(len(x), np.nan)
    return x / max(float(x[ok].min()), 1e-12) - 1.0


#: The named rules (``benchmarks/photo_pose_choice.py`` measures them on the car photos). The
#: default, ``"combined"`` (``log p - 8 (r / min r - 1)``), is the rule the grid search chose on
#: TRAINING photos only (the car photos' training side split again by image, 19 photos): it kept the
#: right bin in 9 of them, the classifier's top bin in 8 and the lowest residual alone in 7; the
#: docking cost got no weight (docs/real-photos.md, "Choosing among the pose hypotheses").
CHOICE_RULES: dict[str, ChoiceRule] = {
    "combined": ChoiceRule("combined", prior=1.0, residual=8.0),
    "classifier": ChoiceRule("classifier", prior=1.0),
    "lowest_residual": ChoiceRule("lowest_residual", residual=1.0),
}
DEFAULT_CHOICE = "combined"


@dataclass(frozen=True)
class PhotoResult:
    """What :func:`run_photo` returns.

    Attributes
    ----------
    photo : the input; hypotheses : the viewpoints tried, in order.
    residuals : (len(hypotheses),) reconstruction residual of each (NaN where it failed).
    chosen : index of the kept hypothesis.
    docking_costs : (len(hypotheses),) mean docking-edge cost of each (photo and mirror).
    scores : (len(hypotheses),) each one's score under ``rule`` (-inf where it failed).
    rule : the :class:`ChoiceRule` that chose.
    alignment : the kept hypothesis's :class:`vvn.network.align.AlignmentResult`.
    reconstruction : its :class:`vvn.reconstruct.pipeline.Reconstruction`.
    """

    photo: Photo
    hypotheses: list[PoseHypothesis]
    residuals: np.ndarray
    chosen: int
    alignment: Any
    reconstruction: Any
    failures: dict[int, str] = field(default_factory=dict)
    docking_costs: np.ndarray | None = None
    scores: np.ndarray | None = None
    rule: ChoiceRule | None = None

    def report(self) -> dict[str, Any]:
        """JSON-able account: mask source, every hypothesis with its residual, which was kept."""
        hyp = []
        for k, h in enumerate(self.hypotheses):
            d = h.to_json()
            d["residual_px"] = None if not np.isfinite(self.residuals[k]) else float(self.residuals[k])
            if self.docking_costs is not None:
                d["docking_cost"] = None if not np.isfinite(self.docking_costs[k]) else float(self.docking_costs[k])
            if self.scores is not None:
                d["score"] = None if not np.isfinite(self.scores[k]) else float(self.scores[k])
            if k in self.failures:
                d["failed"] = self.failures[k]
            hyp.append(d)
        return {"photo": self.photo.name, "mask_source": self.photo.mask_source,
                "mask_pixels": int(self.photo.mask.sum()), "box": self.photo.box,
                "pose": {"chosen": self.chosen,
                         "rule": (self.rule.describe() if self.rule is not None else "") if len(hyp) > 1 else "only one",
                         "rule_name": (self.rule.name if self.rule is not None else None) if len(hyp) > 1 else None,
                         "hypotheses": hyp}}


def parse_box(text: str | None) -> tuple[float, float, float, float] | None:
    """``"X,Y,W,H"`` -> a 4-tuple of floats (None stays None); VvnError naming the setting otherwise."""
    if text is None:
        return None
    try:
        v = tuple(float(p) for p in str(text).split(","))
    except ValueError:
        v = ()
    if len(v) != 4 or not all(np.isfinite(v)):
        raise VvnError(f"--box: expected X,Y,W,H (four numbers), got {text!r}")
    return v  # type: ignore[return-value]


def photo_from_arrays(image: np.ndarray, mask: np.ndarray | None = None, box=None,
                      grabcut: GrabCutSettings = GrabCutSettings(), name: str = "photo") -> Photo:
    """A :class:`Photo` from arrays: ``mask`` used as is (restricted to ``box`` when both are given),
    else GrabCut in ``box``, else GrabCut on the whole image with a border prior."""
    image = np.ascontiguousarray(np.asarray(image))
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise VvnError(f"{name}: image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    H, W = image.shape[:2]
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != (H, W):
            raise VvnError(f"{name}: mask is {mask.shape[1]}x{mask.shape[0]}, the image {W}x{H}")
        if box is not None:
            x0, y0, x1, y1 = check_box(box, (H, W), "--box")
            inside = np.zeros_like(mask)
            inside[y0:y1, x0:x1] = True
            mask = mask & inside
        if not mask.any():
            raise VvnError(f"{name}: the mask is empty" + (" inside the box" if box is not None else ""))
        return Photo(image, mask, "given", None if box is None else tuple(box), name)
    if box is not None:
        return Photo(image, grabcut_in_box(image, box, grabcut, what="--box"), "grabcut-box", tuple(box), name)
    return Photo(image, grabcut_whole_image(image, grabcut, what=name), "grabcut-border", None, name)


def load_photo(image_path: str | os.PathLike, mask_path: str | os.PathLike | None = None, box=None,
               grabcut: GrabCutSettings = GrabCutSettings()) -> Photo:
    """Read a photo (and its mask, grey > 127 = object) and segment it when no mask is given
    (see :func:`photo_from_arrays`)."""
    image = read_image(image_path, "RGB")
    mask = None
    if mask_path is not None:
        mask = read_image(mask_path, "L") > 127
        if mask.shape != image.shape[:2]:
            raise VvnError(f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]}, the image "
                           f"{image.shape[1]}x{image.shape[0]}")
        if not mask.any():
            raise VvnError(f"{mask_path}: mask is empty (no pixel > 127)")
    return photo_from_arrays(image, mask, box, grabcut, name=Path(image_path).stem)


def pose_hypotheses(net_dir: str | os.PathLike, positions: np.ndarray, descriptors: np.ndarray,
                    size: tuple[int, int], k: int = 4, classifier=None) -> list[PoseHypothesis]:
    """The top ``k`` bins of the network's pose classifier for a photo's grid features.

    Parameters
    ----------
    net_dir : the NET directory holding ``pose.npz``; positions (M, 2), descriptors (M, D), size
        (H', W') : the photo's grid features; classifier : a loaded classifier to reuse.
    """
    from .pose import load_network_pose, pose_descriptor

    clf = classifier if classifier is not None else load_network_pose(net_dir)
    x = pose_descriptor(positions, descriptors, tuple(size))
    p = clf.predict_proba(x[None])[0]
    top, rots = clf.predict_topk(x[None], k=k)
    out = []
    for b, R in zip(top[0], rots[0]):
        if np.all(np.isfinite(R)) and p[b] > 0:
            out.append(PoseHypothesis(np.asarray(R), "classifier", int(b), float(p[b])))
    if not out:
        raise VvnError(f"{net_dir}: the pose classifier gave no usable bin")
    return out


def run_photo(aligner, photo: Photo, *, viewpoint=None, hypotheses: int = 4, settings=None,
              classifier=None, reconstruct: bool = True, class_name: str | None = None,
              choice: ChoiceRule | str = DEFAULT_CHOICE, threads: int | None = None) -> PhotoResult:
    """Align (and reconstruct) a photo with an open :class:`vvn.network.align.Aligner`.

    ``viewpoint`` (az, el, theta) degrees overrides the pose classifier; otherwise its top
    ``hypotheses`` bins are tried and the highest score of the ``choice`` rule (a
    :class:`ChoiceRule` or a name in :data:`CHOICE_RULES`) wins (module docstring). With
    ``reconstruct=False`` and one hypothesis only the alignment is made.

    The hypotheses' reconstructions run in ``threads`` threads (default: the CPU count, at most
    the number of hypotheses) while the next hypothesis is docked and aligned in this one; BLAS is
    held to one thread meanwhile (every product is thin). Each reconstruction depends only on its
    own alignment, so the result is the same for any number of threads.
    """
    if isinstance(choice, str):
        if choice not in CHOICE_RULES:
            raise VvnError(f"pose choice rule must be one of {sorted(CHOICE_RULES)}, got {choice!r}")
        choice = CHOICE_RULES[choice]
    if threads is not None and threads < 1:
        raise VvnError(f"threads must be >= 1, got {threads}")
    from .reconstruct.recon import _single_thread_blas

    with _single_thread_blas():
        return _run_photo(aligner, photo, viewpoint, hypotheses, settings, classifier, reconstruct, class_name,
                          choice, threads)


def _run_photo(aligner, photo, viewpoint, hypotheses, settings, classifier, reconstruct, class_name, choice,
               threads) -> PhotoResult:
    from concurrent.futures import ThreadPoolExecutor
    from .collection import mirror_id
    from .geometry.rotations import check_rotation, mirror_rotation, viewpoint_to_rotation
    from .network.align import AlignmentResult, feature_box
    from .reconstruct.pipeline import reconstruct_from_alignment
    from .reconstruct.recon import ReconstructionSettings

    st = settings if settings is not None else ReconstructionSettings()
    img, mask = photo.image, photo.mask
    f = aligner.features(img, mask)
    if len(f.positions) < 3:
        raise VvnError(f"{photo.name}: the object is too small ({len(f.positions)} grid points)")
    fm = None
    if st.mirror:
        fm = aligner.features(np.ascontiguousarray(img[:, ::-1]), np.ascontiguousarray(mask[:, ::-1]))
    if viewpoint is not None:
        hyps = [PoseHypothesis(check_rotation(viewpoint_to_rotation(*viewpoint)), "given")]
    else:
        hyps = pose_hypotheses(aligner.path, f.positions, f.descriptors, f.size, k=hypotheses, classifier=classifier)
    res, failures = np.full(len(hyps), np.nan), {}
    dcost = np.full(len(hyps), np.nan)
    als, jobs = [], []
    descs = [f.descriptors] + ([fm.descriptors] if fm is not None else [])
    nthreads = min(len(hyps), threads if threads is not None else (os.cpu_count() or 1))

    def rebuild(al):
        return reconstruct_from_alignment(aligner.network, al, img, st, descriptors=descs, class_name=class_name,
                                          mask=mask)

    pool = ThreadPoolExecutor(nthreads) if nthreads > 1 and (reconstruct or len(hyps) > 1) else None
    try:
        for n, h in enumerate(hyps):
            a0 = aligner.align_features(f.positions, f.descriptors, feature_box(f, mask), h.rotation, test_id=photo.name,
                                        feature_scale=f.scale, feature_offset=f.offset, size=f.size)
            a1 = None
            if fm is not None:
                a1 = aligner.align_features(fm.positions, fm.descriptors, feature_box(fm, mask[:, ::-1]),
                                            mirror_rotation(h.rotation), test_id=mirror_id(photo.name), mirrored=True,
                                            feature_scale=fm.scale, feature_offset=fm.offset, size=fm.size)
            al = AlignmentResult(a0, a1, str(aligner.path))
            dcost[n] = float(np.mean(np.concatenate([a.docking.cost for a in (a0, a1) if a is not None])))
            als.append(al)
            if reconstruct or len(hyps) > 1:
                jobs.append(pool.submit(rebuild, al) if pool is not None else al)
        recs: list = [None] * len(hyps)
        for n, job in enumerate(jobs):
            try:
                recs[n] = job.result() if pool is not None else rebuild(job)
                res[n] = recs[n].residual
            except VvnError as exc:
                failures[n] = str(exc)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    results = list(zip(als, recs))
    if len(hyps) > 1 and not np.isfinite(res).any():
        raise VvnError(f"{photo.name}: no pose hypothesis could be reconstructed ({failures.get(0, '')})")
    prob = np.array([np.nan if h.probability is None else h.probability for h in hyps])
    scores = choice.scores(prob, res, dcost)
    if len(hyps) > 1:
        scores[~np.isfinite(res)] = -np.inf  # a hypothesis whose reconstruction failed is never kept
    if len(hyps) > 1 and not np.isfinite(scores).any():
        raise VvnError(f"{photo.name}: no pose hypothesis has a finite score under the {choice.name!r} rule")
    chosen = int(np.argmax(scores)) if len(hyps) > 1 else 0  # ties: the classifier's higher bin (first)
    al, rec = results[chosen]
    if reconstruct and rec is None:
        raise VvnError(f"{photo.name}: reconstruction failed ({failures.get(chosen, '')})")
    return PhotoResult(photo, hyps, res, chosen, al, rec, failures, dcost, scores, choice)
