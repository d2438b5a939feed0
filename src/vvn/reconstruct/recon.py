"""Network-centered factorization of the target views (paper sections 4.2-4.3).

Pipeline of :func:`solve_views`, on plain arrays:

1. the observation matrix (:mod:`vvn.reconstruct.observation`) with the synthetic inliers of the
   network images (:mod:`vvn.reconstruct.inliers`);
2. rigid scaled-orthographic factorization with missing data and row weights, the weights
   expressing the *resampling* of :func:`resampling_weights`. Two solvers (``settings.solver``):

   * ``"factorize"``: the paper's plain Marques & Costeira factorization
     (:func:`vvn.geometry.factorization.factorize`), every camera free. Affine structure from motion
     cannot tell a shape from its mirror image in depth (``S -> diag(1, 1, -1) S`` with the cameras
     changed accordingly gives the same projections), nor the global orientation of its object
     frame. Both are fixed against the network images' *estimated* cameras, passed as reference
     rotations: the solution is rotated into the collection's object frame and the depth sign that
     agrees with them is kept;
   * ``"anchored"`` (default): the network images' rotations are held at their estimated cameras
     (the keypoint cameras the network was built with, paper section 3) and the rest -- the target
     views' cameras, the network images' scales and translations, every 3D point -- is fitted to the
     same observation matrix and weights by :func:`anchored_factorization`, with a robust (Cauchy)
     loss. No reversal or frame ambiguity is left. Why: test-time alignments are noisy (tens of
     pixels, gross errors included), and a rigid fit with free cameras then trades correct cameras
     for a lower residual: started AT the true cameras, a free fit drifted 39 degrees (median) away
     while its residual dropped. Measured with :func:`vvn.evaluate.reconstruction.evaluate_reconstruction`
     (procedural cars, seed 0: 48 training objects with true cameras, k = 10, the 12 test objects
     docked with their true pose; errors over the bounding-box diagonal): Chamfer / depth error
     0.022 / 0.040 anchored (robust_scale 10 px, picked on 6 of these objects), 0.051 / 0.059
     anchored with least squares, 0.112 / 0.051 with ``"factorize"`` (its shapes tilt by 62 degrees),
     against 0.088 / 0.087 for the flat baseline (with keypoint-estimated cameras throughout, as in
     the paper: 0.026 / 0.046 anchored, 0.086 / 0.058 ``"factorize"``, 0.088 / 0.087 flat). The
     target views' own rows keep least squares: their entries are exact;
3. reading back the 3D points of every target view's block (the synthetic inliers are only
   regularisation and are dropped);
4. xy-snapping (:func:`xy_snap`).

Frames
------
Each target view's rows are in that view's own pixel frame (the features' resized frame, 150 px tall,
so that target and network rows have comparable residual scales). The factorization's object frame
is the collection's (z up, mirror across x = 0) up to the accuracy of the reference rotations. A
target view's *camera frame* is ``(x, y, z) = (s R[:2] X + t, s (R X)_z)``: x, y are its image
pixels and z its depth in the same pixel units (larger is farther), see :meth:`vvn.collection.Camera.to_camera_frame`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..collection import Camera
from ..errors import VvnError
from ..geometry.factorization import Factorization, complete_rotations, factorize, project_scaled_stiefel
from ..geometry.rotations import mirror_rotation, pairwise_pose_distance, rotation_z
from .inliers import inlier_layout, synthetic_inliers
from .observation import ObservationMatrix, TargetView, observation_matrix
from .target_camera import check_depth_camera

__all__ = [
    "NO_SNAPPING_CLASSES",
    "METHODS",
    "SOLVERS",
    "LEARNED_DEPTH_MIRROR",
    "LEARNED_DEPTH_AUTO",
    "parse_learned_depth",
    "ReconstructionSettings",
    "method_settings",
    "snapping_default",
    "Resampling",
    "resampling_weights",
    "appearance_descriptor",
    "ViewReconstruction",
    "solve_views",
    "anchored_factorization",
    "xy_snap",
    "mirror_rotation",
]

#: Classes whose reconstruction is not xy-snapped by default (paper 5.2: thin wings and handles suffer).
NO_SNAPPING_CLASSES = ("aeroplane", "bicycle")

#: Solvers of :func:`solve_views`.
SOLVERS = ("anchored", "factorize")
LEARNED_DEPTH_MIRROR = ("auto", "solved", "follow", "reflect")  # ReconstructionSettings.learned_depth_mirror
LEARNED_DEPTH_AUTO = "auto"  # ReconstructionSettings.learned_depth: the share chosen per target


def parse_learned_depth(text: str) -> float | str:
    """``ReconstructionSettings.learned_depth`` from text (a command line): ``auto`` (any case) or a
    number in [0, 1]; VvnError otherwise."""
    if str(text).strip().lower() == LEARNED_DEPTH_AUTO:
        return LEARNED_DEPTH_AUTO
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise VvnError(f"{text!r} is neither 'auto' nor a number in [0, 1]") from None
    if not 0 <= v <= 1:
        raise VvnError(f"{text!r} is not in [0, 1]")
    return v

#: The ablation methods of the evaluation; "flat" puts the target's points on one depth plane;
#: "snapping" forces xy-snapping on (differs from "full" only for aeroplane and bicycle).
METHODS = ("full", "no_inliers", "no_resampling", "no_snapping", "no_mirror", "flat", "snapping")


def snapping_default(class_name: str | None) -> bool:
    """xy-snapping is on except for aeroplane and bicycle (paper section 5.2)."""
    return (class_name or "").lower() not in NO_SNAPPING_CLASSES


@dataclass(frozen=True)
class ReconstructionSettings:
    """Settings of a reconstruction (defaults: the paper's).

    Attributes
    ----------
    inliers : add the synthetic inlier columns (section 4.1).
    inliers_per_pair : new points per keypoint pair, strictly between the two keypoints (paper: 10).
    resampling : weight the target rows and their neighbours' rows (section 4.3).
    target_weight : target and mirror rows weigh ``max(1, target_weight * N)`` (paper: 0.05).
    neighbour_weight : neighbour rows weigh ``max(1, neighbour_weight * N)`` (paper: 0.02);
        N = number of training images (network images that are not mirrors).
    neighbours : nearest training neighbours by appearance per target view (paper: 4).
    neighbour_angles : (lo, hi) degrees of viewpoint difference the neighbours are chosen in (30, 60).
    snapping : xy-snapping; None = the class default (:func:`snapping_default`).
    max_view_angle : beyond the paper: a target view's matches in network images whose (estimated)
        viewpoint differs from the view's by more than this many degrees are left out (NaN); None =
        every network image (the paper). Far views see little of what the target shows, so most of
        their matches land on other surface (``vvn eval dense``: hidden share and error by bin).
    min_view_angle : beyond the paper: a target view's matches in network images whose (estimated)
        viewpoint differs from the view's by less than this many degrees are left out (NaN); None =
        every network image (the paper). Near views add little parallax (depth moves a point by
        ``sin(theta)`` of itself) and their matches follow the 2D warp most (``vvn eval dense``:
        warp coefficient 0.4-0.55 at 0-30 degrees), so they pull depth towards the warp's.
    symmetric_hidden : beyond the paper: after the factorization, each mirror-view point is replaced
        by the mirror image, about the object's symmetry plane, of the target point it came from
        (:func:`vvn.reconstruct.pipeline.symmetric_hidden_side`); the mirror view still takes part
        in the factorization and locates the plane. False = the mirror view's own points (the paper).
    match_quantile : beyond the paper: keep only the cheapest share (0, 1] of a target view's matches
        by geodesic cost (over all its points and network images); None = all (the paper). Default
        0.75, chosen with ``robust_scale`` on the tuning collections (docs/fidelity.md section 2f).
    cycle_tol : beyond the paper: drop the matches that disagree with the network's stored edges
        (:func:`vvn.reconstruct.matches.cycle_filter`): an edge from a match in image j to image k
        agrees when it lands within this many pixels (150-px frames) of the point's match in k; a
        match with fewer than ``cycle_min_share`` of its checkable edges agreeing is dropped. None =
        no check (the paper).
    cycle_min_share : see ``cycle_tol``.
    warp_debias : beyond the paper: the warp coefficient c0 of
        :func:`vvn.reconstruct.matches.warp_debias`, in [0, 1): every match is moved away from the
        2D warp's prediction by ``c / (1 - c)`` of its offset from it, ``c = c0 (1 - theta / 180)``.
        0 = the matches as aligned (the paper).
    anchor_targets : beyond the paper: hold the target views' rotations at the rotations they were
        docked with (the target's estimated camera and its mirror), as the network images' are.
        Default True (issue 13), chosen on the tuning collections (procedural car and chair, seed
        7): the residual rotation fell from 10.4 to 7.0 and 8.5 to 6.5 degrees and the Chamfer
        distance slightly, the depth scale from 1.04 to 0.85 and 0.60 to 0.56 (docs/fidelity.md,
        "Consistency and test-time levers", with the acceptance runs). False = fitted with the
        shape (the default before). Only the "anchored" solver reads it (the paper's "factorize"
        fits every camera), and only when the caller gives the docking rotations (:func:`solve_views`).
    anisotropic_network : beyond the paper: the network images' frames get separate x and y scales
        in the "anchored" solver, so that a view whose matches are squeezed along one image axis
        (a per-view systematic error) is absorbed by its camera instead of the shape. False = one
        scale per frame (scaled orthography, the paper's camera model).
    target_yaw : beyond the paper (session 15, opt-in): a bound in degrees; the "anchored" solver first
        turns each target view by one yaw about the object's up axis and its mirror view by the
        opposite one (``M Rz(psi) M = Rz(-psi)``), fitted by resecting them against the shape the
        network images alone give their points, then solves as usual with the turned rotations
        held (:func:`anchored_factorization`'s ``yaw_frames``). The keypoint camera errs mostly in
        azimuth; but the matches were docked with it and partly follow it, so the fitted yaw
        recovers about 0.4 of a large error per docking (docked again with the turned camera, it
        converged on one tuning car object: -13.2 degrees found in three rounds) and adds 1-3 degrees of
        noise where the camera was right (CAD tuning car: mean yaw error 1.5 -> 2.1 degrees); on the
        sofa and the aeroplane it runs away. Chamfer on seven tuning sets -1.6% to +7.9% (docked
        again once: -2.5% to +14.8%; docs/fidelity.md section 2o). None = the target views held at
        their docking rotations (default).
    silhouette : beyond the paper: every point whose image in the (first) target view falls outside
        the target's mask is moved, within the image plane and keeping its depth, to the nearest mask
        pixel (:func:`vvn.reconstruct.pipeline.hold_in_silhouette`): the mask is the projection of the
        whole object, hidden side included, yet 4-12% of the points (mostly the mirror's) left it on
        the tuning collections (``Reconstruction.held``). Only when the caller gives the mask
        (:func:`vvn.reconstruct.pipeline.reconstruct_from_alignment`). Default True (session 9),
        chosen on the three tuning collections: Chamfer -1.4% (procedural car), -1.5% (chair), -0.9%
        (CAD aeroplane) (docs/fidelity.md section 2i). False = the points as the factorization leaves
        them (the paper).
    depth_transfer : beyond the paper: the share in [0, 1] of the way each target point moves, along
        the target camera's axis, towards the depth transferred from the network's most similar
        training objects (their TRUE depth, stored with the network; :mod:`vvn.reconstruct.depth_transfer`),
        its mirror point following. Needs ``NET/depth_bank.npz`` (networks built from a rendered
        collection) and the target's mask. 0 = off (default, the paper). 0.5 with
        ``depth_transfer_k`` 5 and ``depth_transfer_pose`` 30 on the tuning collections
        (docs/fidelity.md section 2j): Chamfer -8% (procedural car), -14% (CAD aeroplane), +22%
        (procedural chair): not a default.
    depth_transfer_k : exemplars (network objects) the depth is transferred from.
    depth_transfer_pose : degrees; exemplars are chosen among the network objects within this
        viewpoint difference of the target (the nearest ``depth_transfer_k`` when fewer are).
    learned_depth : beyond the paper: the share in [0, 1] of the way each target point moves, along
        the target camera's axis, towards the depth a U-Net trained on renders of procedural or of the
        network's TRAINING models predicts from the target's image and mask (:mod:`vvn.reconstruct.learned_depth`;
        the mirror points as ``learned_depth_mirror`` says), or ``"auto"`` (default, session 13): the
        share chosen per target by the two estimates' errors, ``1 - n / var(gap)``, with n the net's
        error on the network's own images (:func:`vvn.reconstruct.learned_depth.auto_weight`), from
        ``NET/depth_net.npz`` when it saw none of the network's models, else the packaged class
        prior (cars); off without one, without truth in the network's collection, without the
        target's mask, or when the net's depth correlates less than 0.9 with the truth of the
        network's images (``Reconstruction.learned_depth_source`` says). A fixed share > 0 needs
        ``NET/depth_net.npz`` (``vvn network learn-depth``: PyTorch to train, inference is NumPy) and the
        mask; 0 = off. On the procedural tuning cars (docs/fidelity.md section 2m) auto lowers Chamfer
        by 24% and 10% (a fixed 1: 27%, 16%); on the CAD tuning car the prior's correlation (0.76)
        keeps it off (its per-target share would raise Chamfer by 4%).
        Applied after ``depth_transfer`` when both are set.
    learned_depth_mirror : what the mirror points do under ``learned_depth``: "solved" (they stay as
        the factorization left them), "follow" (each moves as the target point nearest its source
        pixel, mirrored, as under ``depth_transfer``), "reflect" (each is replaced by the mirror image
        of that target point about the object's symmetry plane,
        :func:`vvn.reconstruct.pipeline.symmetric_hidden_side`, after the target points moved) or
        "auto" (default, session 16): "reflect" about the symmetry plane of the refitted camera when the
        target camera was refitted with the learned depth (``depth_camera``), else "solved". On the
        procedural tuning car with the packaged prior (session 12, docs/fidelity.md section 2l):
        Chamfer 0.0163 solved, 0.0164 reflected with the keypoint camera (0.0146 reflected about the
        plane of the TRUE camera's yaw, an oracle); about the refitted camera's plane (session 16,
        section 2p) 0.0159.
    depth_camera : beyond the paper (session 16): "auto" (default) refits the target camera to its
        keypoints and the learned depth at them (:func:`vvn.reconstruct.target_camera.refine_target_camera`)
        where the automatic learned depth is on and the target's keypoints are known (``vvn eval
        recon``, ``vvn demo``) and docks the target with it; the hidden side is then the visible side
        reflected about its symmetry plane (``learned_depth_mirror="auto"``); "plane" docks with the
        keypoint camera and uses the refit for the reflection only; "off" does not refit. Procedural
        tuning cars (docs/fidelity.md section 2p): the test cameras' yaw error 3.9 -> 0.9 and 4.4 ->
        1.7 degrees; Chamfer 0.0173 -> 0.0156 and 0.0198 -> 0.0191 ("plane": 0.0159, 0.0189).
    mirror : use the mirrored target image as a second view.
    solver : "anchored" (default) or "factorize", see :func:`solve_views`.
    robust_scale : "anchored" only: scale (pixels of the 150-px frames) of the Cauchy reweighting of
        the observations; None = plain least squares. Default 2 (10 before session 6), chosen with
        ``match_quantile`` on the three tuning collections (procedural car and chair seed 7, CAD
        aeroplane): Chamfer -2.2%, -2.6% and -12.3% (docs/fidelity.md section 2f).
    seed : seed of the factorization's initialisation ("factorize").
    max_iter, tol : sweeps and relative-decrease stopping tolerance of the solver. For "factorize"
        the defaults (200, 1e-6) stop well within a pixel of the fully converged solution
        (tests/reconstruct) at a fraction of the cost; None = its own defaults.
    """

    inliers: bool = True
    inliers_per_pair: int = 10
    resampling: bool = True
    target_weight: float = 0.05
    neighbour_weight: float = 0.02
    neighbours: int = 4
    neighbour_angles: tuple[float, float] = (30.0, 60.0)
    snapping: bool | None = None
    max_view_angle: float | None = None
    min_view_angle: float | None = None
    match_quantile: float | None = 0.75
    symmetric_hidden: bool = False
    cycle_tol: float | None = None
    cycle_min_share: float = 0.5
    warp_debias: float = 0.0
    anchor_targets: bool = True
    anisotropic_network: bool = False
    target_yaw: float | None = None
    silhouette: bool = True
    depth_transfer: float = 0.0
    depth_transfer_k: int = 5
    depth_transfer_pose: float = 30.0
    learned_depth: float | str = "auto"
    learned_depth_mirror: str = "auto"
    depth_camera: str = "auto"
    mirror: bool = True
    solver: str = "anchored"
    robust_scale: float | None = 2.0
    seed: int = 0
    max_iter: int | None = 200
    tol: float | None = 1e-6

    def __post_init__(self) -> None:
        if int(self.inliers_per_pair) != self.inliers_per_pair or self.inliers_per_pair < 1:
            raise VvnError(f"inliers_per_pair setting must be an integer >= 1, got {self.inliers_per_pair!r}")
        for name in ("target_weight", "neighbour_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise VvnError(f"{name} setting must be >= 0, got {v!r}")
        if int(self.neighbours) != self.neighbours or self.neighbours < 0:
            raise VvnError(f"neighbours setting must be an integer >= 0, got {self.neighbours!r}")
        lo, hi = self.neighbour_angles
        if not (0 <= lo <= hi <= 180):
            raise VvnError(f"neighbour_angles setting must be 0 <= lo <= hi <= 180 degrees, got {self.neighbour_angles!r}")
        object.__setattr__(self, "neighbour_angles", (float(lo), float(hi)))
        if self.max_view_angle is not None and not (0 < self.max_view_angle <= 180):
            raise VvnError(f"max_view_angle setting must be in (0, 180] degrees or None, got {self.max_view_angle!r}")
        if self.min_view_angle is not None and not (0 < self.min_view_angle < 180):
            raise VvnError(f"min_view_angle setting must be in (0, 180) degrees or None, got {self.min_view_angle!r}")
        if self.match_quantile is not None and not (0 < self.match_quantile <= 1):
            raise VvnError(f"match_quantile setting must be in (0, 1] or None, got {self.match_quantile!r}")
        if self.cycle_tol is not None and not (np.isfinite(self.cycle_tol) and self.cycle_tol > 0):
            raise VvnError(f"cycle_tol setting must be > 0 pixels or None, got {self.cycle_tol!r}")
        if not (0 <= self.cycle_min_share <= 1):
            raise VvnError(f"cycle_min_share setting must be in [0, 1], got {self.cycle_min_share!r}")
        if not (np.isfinite(self.warp_debias) and 0 <= self.warp_debias < 1):
            raise VvnError(f"warp_debias setting must be in [0, 1), got {self.warp_debias!r}")
        if not (np.isfinite(self.depth_transfer) and 0 <= self.depth_transfer <= 1):
            raise VvnError(f"depth_transfer setting must be in [0, 1], got {self.depth_transfer!r}")
        if int(self.depth_transfer_k) != self.depth_transfer_k or self.depth_transfer_k < 1:
            raise VvnError(f"depth_transfer_k setting must be an integer >= 1, got {self.depth_transfer_k!r}")
        if not (0 < self.depth_transfer_pose <= 180):
            raise VvnError(f"depth_transfer_pose setting must be in (0, 180] degrees, got {self.depth_transfer_pose!r}")
        if self.learned_depth != LEARNED_DEPTH_AUTO:
            try:
                ok = not isinstance(self.learned_depth, (bool, str)) and 0 <= float(self.learned_depth) <= 1
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise VvnError(f"learned_depth setting must be 'auto' or in [0, 1], got {self.learned_depth!r}")
            object.__setattr__(self, "learned_depth", float(self.learned_depth))
        if self.learned_depth_mirror not in LEARNED_DEPTH_MIRROR:
            raise VvnError(f"learned_depth_mirror setting must be one of {', '.join(LEARNED_DEPTH_MIRROR)}, "
                           f"got {self.learned_depth_mirror!r}")
        check_depth_camera(self.depth_camera)
        if self.anisotropic_network and self.solver != "anchored":
            raise VvnError("anisotropic_network setting needs the anchored solver")
        if self.target_yaw is not None and not (np.isfinite(self.target_yaw) and 0 < self.target_yaw <= 90):
            raise VvnError(f"target_yaw setting must be in (0, 90] degrees or None, got {self.target_yaw!r}")
        if self.solver not in SOLVERS:
            raise VvnError(f"solver setting must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if self.robust_scale is not None and not (np.isfinite(self.robust_scale) and self.robust_scale > 0):
            raise VvnError(f"robust_scale setting must be > 0 or None, got {self.robust_scale!r}")

    @property
    def learned_depth_auto(self) -> bool:
        """Whether the learned depth's share is chosen per target (``learned_depth == "auto"``)."""
        return self.learned_depth == LEARNED_DEPTH_AUTO

    @property
    def learned_depth_share(self) -> float:
        """The fixed share of the learned depth (0 when off or automatic)."""
        return 0.0 if self.learned_depth_auto else float(self.learned_depth)

    def snap(self, class_name: str | None) -> bool:
        """Whether to xy-snap for this class."""
        return snapping_default(class_name) if self.snapping is None else bool(self.snapping)


def method_settings(method: str, base: ReconstructionSettings = ReconstructionSettings()) -> ReconstructionSettings:
    """Settings of an ablation method of :data:`METHODS` ("flat" uses the full settings' views).

    >>> method_settings("no_inliers").inliers
    False
    """
    if method not in METHODS:
        raise VvnError(f"unknown reconstruction method {method!r} (choose from {', '.join(METHODS)})")
    if method == "no_inliers":
        return replace(base, inliers=False)
    if method == "no_resampling":
        return replace(base, resampling=False)
    if method == "no_snapping":
        return replace(base, snapping=False)
    if method == "snapping":
        return replace(base, snapping=True)
    if method == "no_mirror":
        return replace(base, mirror=False)
    return base


# ----------------------------------------------------------------------------------------------
# resampling


@lru_cache(maxsize=8)
def _triu(D: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(D)


def appearance_descriptor(descriptors: np.ndarray) -> np.ndarray:
    """Orderless appearance descriptor (A,) of an image's grid descriptors (M, D).

    The paper selects neighbours with second-order pooling (Carreira et al. 2012) of CNN features,
    "to discard the spatial information ... to better cope with viewpoint variation". Here: each
    descriptor is L2-normalised, ``G = mean_m d_m d_m^T`` (second-order average pooling), then the
    upper triangle of G is power-normalised (signed square root) and L2-normalised. The matrix
    logarithm of O2P is left out (it costs an eigendecomposition per image and only reshapes
    distances). For D > 256 the (D^2 / 2)-dimensional G is too large and the mean and standard
    deviation of the normalised descriptors (2 D values) are used instead, with the same
    normalisation.
    """
    d = np.asarray(descriptors, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] == 0:
        raise VvnError(f"appearance descriptor needs (M >= 1, D) descriptors, got {d.shape}")
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    D = d.shape[1]
    if D <= 256:
        G = d.T @ d / d.shape[0]
        v = G[_triu(D)]
    else:
        v = np.concatenate([d.mean(0), d.std(0)])
    v = np.sign(v) * np.sqrt(np.abs(v))
    return v / max(float(np.linalg.norm(v)), 1e-12)


@dataclass(frozen=True)
class Resampling:
    """Row weights of the factorization (resampling as weights, paper section 4.3).

    Attributes
    ----------
    weights : (T + N,) float64 frame weights: target views first, then the network images.
    neighbours : T tuples of network image indices chosen as each target view's neighbours.
    n_train : N used for the weights (training images, mirrors not counted).
    """

    weights: np.ndarray
    neighbours: tuple[tuple[int, ...], ...]
    n_train: int


def resampling_weights(
    target_rotations: np.ndarray,
    network_rotations: np.ndarray,
    n_train: int,
    settings: ReconstructionSettings = ReconstructionSettings(),
    target_appearance: np.ndarray | None = None,
    network_appearance: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None,
) -> Resampling:
    """Row weights: target views ``max(1, 0.05 N)``, their neighbours ``max(1, 0.02 N)``, others 1.

    Parameters
    ----------
    target_rotations : (T, 3, 3) rotations of the target views (given viewpoint; mirror: F R M).
    network_rotations : (N_net, 3, 3) estimated rotations of the network images.
    n_train : N, the number of training images.
    settings : weights, number of neighbours and their viewpoint range.
    target_appearance : (T, A) :func:`appearance_descriptor` of each target view.
    network_appearance : (N_net, A) network descriptors, or a function mapping network image indices
        (k,) to their (k, A) descriptors (so only the candidates are computed).

    Notes
    -----
    The candidates of target view t are the network images whose viewpoint differs from view t's by
    ``neighbour_angles`` (30-60 degrees: close enough to share most points, far enough to add depth
    information); the ``neighbours`` nearest by appearance (Euclidean distance of the appearance
    descriptors) are chosen. Without appearance descriptors the candidates nearest to the middle of
    the range in viewpoint are chosen. When fewer candidates lie in the range, the images closest to
    the range (in viewpoint) fill up. An image that is a neighbour of several target views keeps the
    neighbour weight once.
    """
    Rt = np.asarray(target_rotations, dtype=np.float64).reshape(-1, 3, 3)
    Rn = np.asarray(network_rotations, dtype=np.float64).reshape(-1, 3, 3)
    T, N = len(Rt), len(Rn)
    w = np.ones(T + N)
    if not settings.resampling:
        return Resampling(w, tuple(() for _ in range(T)), int(n_train))
    w[:T] = max(1.0, settings.target_weight * n_train)
    wn = max(1.0, settings.neighbour_weight * n_train)
    lo, hi = settings.neighbour_angles
    ang = np.rad2deg(pairwise_pose_distance(Rt, Rn) / np.sqrt(2.0))  # (T, N) degrees
    chosen: list[tuple[int, ...]] = []
    k = min(int(settings.neighbours), N)
    for t in range(T):
        if k == 0:
            chosen.append(())
            continue
        a = ang[t]
        outside = np.maximum(lo - a, 0.0) + np.maximum(a - hi, 0.0)
        cand = np.flatnonzero(outside == 0)
        if len(cand) < k:  # fill up with the images closest to the range
            rest = np.setdiff1d(np.arange(N), cand)
            rest = rest[np.argsort(outside[rest], kind="stable")][: k - len(cand)]
            cand = np.concatenate([cand, rest])
        if target_appearance is not None and network_appearance is not None:
            na = network_appearance(cand) if callable(network_appearance) else np.asarray(network_appearance)[cand]
            ta = np.asarray(target_appearance, dtype=np.float64)[t]
            score = np.linalg.norm(np.asarray(na, np.float64) - ta[None], axis=1)
        else:
            score = np.abs(a[cand] - 0.5 * (lo + hi)) + outside[cand]
        sel = cand[np.argsort(score, kind="stable")[:k]]
        chosen.append(tuple(int(i) for i in sel))
        w[T + sel] = np.maximum(w[T + sel], wn)
    return Resampling(w, tuple(chosen), int(n_train))


# ----------------------------------------------------------------------------------------------
# factorization and read-back


@dataclass(frozen=True)
class ViewReconstruction:
    """3D points of the target views' grid points from one factorization.

    Attributes
    ----------
    object_points : (P, 3) float64 points in the factorization's object frame (the collection's
        frame, see the module docstring), after xy-snapping when ``snapped``.
    view : (P,) int64 target view of each point.
    index : (P,) int64 index of the point among its view's grid points.
    cameras : T cameras of the target views (object frame -> each view's pixel frame).
    network_rotations : (N, 3, 3) factorized rotations of the network images.
    residual : RMS reprojection error (pixels) of the factorization over observed entries.
    iterations : factorization iterations.
    snapped : whether xy-snapping was applied.
    observation : the observation matrix that was factorized.
    weights : (T + N,) the frame weights used.
    """

    object_points: np.ndarray
    view: np.ndarray
    index: np.ndarray
    cameras: tuple[Camera, ...]
    network_rotations: np.ndarray
    residual: float
    iterations: int
    snapped: bool
    observation: ObservationMatrix = field(repr=False)
    weights: np.ndarray = field(repr=False)

    def in_camera_frame(self, t: int = 0) -> np.ndarray:
        """(P, 3) the points in target view t's camera frame (:meth:`Camera.to_camera_frame`)."""
        return self.cameras[t].to_camera_frame(self.object_points)


def _single_thread_blas():
    """Context limiting BLAS to one thread: the solvers' products are thin (inner size 3 to 9, or
    one SVD), where BLAS threads only contend (measured: 0.67 s single-threaded, 4.5 s with the
    default two threads on the shared 2-core machine, benchmarks/bench_reconstruct.py). threadpoolctl
    ships with scikit-learn; without it this does nothing."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        from contextlib import nullcontext

        return nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _factorize(W, weights, reference, settings: ReconstructionSettings):
    kw = {"seed": settings.seed, "reference_rotations": reference}
    if settings.max_iter is not None:
        kw["max_iter"] = settings.max_iter
    if settings.tol is not None:
        kw["tol"] = settings.tol
    return factorize(W, weights, **kw)


def _shared_yaw(R0: np.ndarray, signs: np.ndarray, Gx: np.ndarray, Cx: np.ndarray, w: np.ndarray,
                grid: np.ndarray) -> float:
    """The yaw (radians) of the frames ``R0 Rz(sign psi)`` (K, 3, 3) that best fits the shape, each
    frame's scale at its optimum: the weighted least-squares cost of a frame falls by ``w num^2 / den``
    (``num = <R2, Gx>``, ``den = <R2 Cx R2^T>``, :func:`anchored_factorization`'s resection
    statistics, Gx (K, 2, 3), Cx (K, 3, 3), weight sums w (K,)), so the grid value of largest total
    fall, refined by the parabola through it and its neighbours."""
    R2 = (R0[None] @ rotation_z(signs[None, :] * grid[:, None]))[:, :, :2]  # (G, K, 2, 3)
    num = np.einsum("gkij,kij->gk", R2, Gx)
    den = np.einsum("gkij,kjl,gkil->gk", R2, Cx, R2)
    gain = (w[None] * num * num / np.maximum(den, 1e-300)).sum(1)  # (G,)
    i = int(np.argmax(gain))
    if 0 < i < len(grid) - 1:
        a, b, c = gain[i - 1], gain[i], gain[i + 1]
        d = a - 2.0 * b + c
        if d < 0:
            return float(grid[i] + 0.5 * (a - c) / d * (grid[1] - grid[0]))
    return float(grid[i])


def anchored_factorization(
    W: np.ndarray,
    weights: np.ndarray,
    fixed_rotations: np.ndarray,
    *,
    robust_scale: float | None = 10.0,
    robust_frames: np.ndarray | None = None,
    anisotropic_frames: np.ndarray | None = None,
    yaw_frames: np.ndarray | None = None,
    yaw_groups: np.ndarray | None = None,
    max_yaw: float = 20.0,
    max_iter: int = 200,
    tol: float = 1e-6,
):
    """Scaled-orthographic factorization with some frames' rotations known (anchored).

    Minimises ``sum_f w_f sum_{p observed in f} rho(||x_fp - s_f R_f[:2] X_p - t_f||)`` over the
    shape X, every frame's scale s_f and translation t_f, and the rotations of the frames whose
    ``fixed_rotations`` row is NaN; the other rotations stay as given. ``rho`` is the Cauchy loss
    ``c^2 / 2 log(1 + r^2 / c^2)`` with ``c = robust_scale`` (None: least squares, ``r^2 / 2``) on the
    ``robust_frames``, least squares on the others.

    Alternating (weighted, iteratively reweighted) least squares over the observed entries only:
    each point's X_p from its observing frames (3 x 3 normal equations), then each frame's camera by
    resection (free rotations: affine least squares projected onto the scaled Stiefel manifold,
    :func:`vvn.geometry.factorization.project_scaled_stiefel`; then the optimal scale and
    translation), then the Cauchy weights ``1 / (1 + r^2 / c^2)`` of the residuals. It starts by
    triangulating with the anchored frames only (free frames weight 0, scales and translations from
    the spread and mean of each frame's observations). With anchored rotations there is no global
    rotation or depth-reversal ambiguity left: the result is in the anchors' object frame.

    Parameters
    ----------
    W : (2F, P) measurements, NaN = missing; every point observed in >= 2 frames, every frame >= 3
        points (see :func:`vvn.geometry.factorization.factorize`).
    weights : (F,) >= 0 frame weights (row resampling).
    fixed_rotations : (F, 3, 3), NaN rows for free frames; at least one anchored frame.
    robust_scale : Cauchy scale in pixels, or None.
    robust_frames : (F,) bool frames whose observations get the robust loss (default all); the others
        keep least squares (the target views: their entries are their own grid positions, exact).
    anisotropic_frames : (F,) bool frames (anchored ones) whose image x and y get separate scales,
        ``x = diag(kx, ky) s R[:2] X + t`` (beyond the paper, see ``ReconstructionSettings``); None =
        none (every frame one scale).
    yaw_frames : (F,) signs in {-1, 0, +1}: the anchored frames with a nonzero sign share one yaw
        ``psi`` about the object's up axis z, ``R_f = R0_f Rz(sign_f psi)`` (``R0_f`` their
        ``fixed_rotations`` row), fitted with the cameras in every sweep (a grid of 0.25 degrees
        within ``+-max_yaw``, refined by a parabola through the best three): a target view (+1)
        and its mirror image (-1, since ``M Rz(psi) M = Rz(-psi)``) turned together (beyond the
        paper, ``ReconstructionSettings.target_yaw``). The yaw frames do not shape the points
        (weight 0 in the shape step): they are resected against the shape the other frames give
        their points, so a point they see needs two other observing frames. None = every
        anchored rotation as given.
    yaw_groups : (F,) ints: frames of one group share a yaw, each group its own (default: one group).
    max_yaw : degrees, the bound of that yaw.
    max_iter, tol : stop after ``max_iter`` sweeps or when the objective decreases by less than
        ``tol`` times its value.

    Returns
    -------
    vvn.geometry.factorization.Factorization (``residual``: unweighted RMS reprojection error over
    the observed entries, pixels).
    """
    W = np.asarray(W, dtype=np.float64)
    F, P = W.shape[0] // 2, W.shape[1]
    x, y = W[0::2], W[1::2]
    obs = np.isfinite(x) & np.isfinite(y)
    x = np.where(obs, x, 0.0)
    y = np.where(obs, y, 0.0)
    w = np.asarray(weights, dtype=np.float64)
    Rf = np.asarray(fixed_rotations, dtype=np.float64)
    free = ~np.isfinite(Rf).all(axis=(1, 2))
    if free.all():
        raise VvnError("anchored factorization needs at least one frame with a known rotation")
    if ((obs & (w[:, None] > 0)).sum(0) < 2).any() or (obs.sum(1) < 3).any():
        raise VvnError("anchored factorization: every point needs 2 observing frames and every frame 3 points")
    R = np.where(free[:, None, None], np.eye(3), Rf)
    rf = np.ones(F, bool) if robust_frames is None else np.asarray(robust_frames, bool).reshape(F)
    an = np.zeros(F, bool) if anisotropic_frames is None else np.asarray(anisotropic_frames, bool).reshape(F) & ~free
    kx, ky = np.ones(F), np.ones(F)  # per-row scale factors of the anisotropic frames (exactly 1 elsewhere)
    ys = np.zeros(F) if yaw_frames is None else np.sign(np.asarray(yaw_frames, np.float64).reshape(F)) * ~free
    yf = np.flatnonzero(ys)
    yg = np.zeros(F, np.int64) if yaw_groups is None else np.asarray(yaw_groups, np.int64).reshape(F)
    groups = [yf[yg[yf] == g] for g in np.unique(yg[yf])]
    grid = np.deg2rad(np.arange(-float(max_yaw), float(max_yaw) + 1e-9, 0.25))
    base = obs * w[:, None]
    c = base.copy()
    cs = np.maximum(c.sum(1), 1e-300)
    xm, ym = (c * x).sum(1) / cs, (c * y).sum(1) / cs
    s = np.sqrt((c * ((x - xm[:, None]) ** 2 + (y - ym[:, None]) ** 2)).sum(1) / cs)
    s = np.maximum(s, 1e-6)
    t = np.stack([xm, ym], 1)
    prev = np.inf
    it = 0
    converged = False
    eye9 = np.eye(3).reshape(9)
    for it in range(1, int(max_iter) + 1):
        # --- shape: per point weighted least squares (the first sweep triangulates from the anchors)
        cc = c
        if it == 1 or len(yf):
            cc = c.copy()
            cc[yf] = 0.0  # the yaw frames are resected against the others' shape, not fitted into it
            if it == 1:
                cc[free] = 0.0
        cx, cy = cc * x, cc * y
        if an.any():
            sr0, sr1 = (s * kx)[:, None] * R[:, 0], (s * ky)[:, None] * R[:, 1]
            G = (sr0[:, :, None] * sr0[:, None, :] + sr1[:, :, None] * sr1[:, None, :]).reshape(F, 9)
            A = cc.T @ G
        else:
            G = np.einsum("fai,faj->fij", R[:, :2], R[:, :2]).reshape(F, 9)
            A = cc.T @ (G * (s * s)[:, None])  # (P, 9)
            sr0, sr1 = s[:, None] * R[:, 0], s[:, None] * R[:, 1]
        b = cx.T @ sr0 + cy.T @ sr1 - cc.T @ (t[:, :1] * sr0 + t[:, 1:] * sr1)
        A = A + 1e-9 * (A[:, [0, 4, 8]].sum(1, keepdims=True) + 1e-300) * eye9
        X = np.linalg.solve(A.reshape(P, 3, 3), b[:, :, None])[:, :, 0]
        X -= X.mean(0)
        nrm = float(np.sqrt((X * X).sum(1).mean())) or 1.0
        X /= nrm
        s = s * nrm
        # --- cameras: resection of every frame
        if cc is not c:  # the shape step's weights left frames out; the resection sees them all
            cx, cy = c * x, c * y
        cs = np.maximum(c.sum(1), 1e-300)
        xm, ym = cx.sum(1) / cs, cy.sum(1) / cs
        Xm = (c @ X) / cs[:, None]
        XX = (X[:, :, None] * X[:, None, :]).reshape(P, 9)
        Cx = ((c @ XX) / cs[:, None]).reshape(F, 3, 3) - Xm[:, :, None] * Xm[:, None, :]
        Gx = np.stack([cx @ X / cs[:, None] - xm[:, None] * Xm, cy @ X / cs[:, None] - ym[:, None] * Xm], 1)
        if free.any():
            Af = Gx[free] @ np.linalg.pinv(Cx[free])
            Q, _ = project_scaled_stiefel(Af)
            R[free] = complete_rotations(Q)
        for g in groups:
            R[g] = Rf[g] @ rotation_z(ys[g] * _shared_yaw(Rf[g], ys[g], Gx[g], Cx[g], cs[g], grid))
        R2 = R[:, :2]
        num = np.einsum("fij,fij->f", R2, Gx)
        den = np.einsum("fij,fjk,fik->f", R2, Cx, R2)
        s = np.maximum(num / np.maximum(den, 1e-300), 1e-9 * np.median(np.abs(s)))
        if an.any():  # each row its own scale: s kx, s ky, with s their mean
            nr = np.einsum("fij,fij->fi", R2, Gx)[an]
            dr = np.einsum("fij,fjk,fik->fi", R2, Cx, R2)[an]
            sxy = np.maximum(nr / np.maximum(dr, 1e-300), 1e-9 * np.median(np.abs(s)))
            s[an] = sxy.mean(1)
            kx[an], ky[an] = sxy[:, 0] / s[an], sxy[:, 1] / s[an]
        t = np.stack([xm, ym], 1) - np.stack([s * kx, s * ky], 1) * np.einsum("fij,fj->fi", R2, Xm)
        # --- residuals, robust weights, objective
        ex = ((s * kx)[:, None] * R[:, 0]) @ X.T
        ex += t[:, :1]
        ex -= x
        ey = ((s * ky)[:, None] * R[:, 1]) @ X.T
        ey += t[:, 1:]
        ey -= y
        ex *= ex
        ey *= ey
        r2 = ex + ey
        r2[~obs] = 0.0
        if robust_scale is None:
            f = float((base * r2).sum())
        else:
            k2 = float(robust_scale) ** 2
            q = r2 / k2
            q += 1.0  # 1 + r^2 / c^2
            f = float((base[rf] * np.log(q[rf])).sum()) * k2 + 0.5 * float((base[~rf] * r2[~rf]).sum())
            q[~rf] = 1.0
            c = base / q
        if it > 2 and prev - f <= tol * abs(f):
            converged = True
            break
        prev = f
    residual = float(np.sqrt(r2[obs].mean()))
    return Factorization(R, s, t, X.T.copy(), it, residual, converged)


def solve_views(
    targets: Sequence[TargetView],
    network_keypoints: np.ndarray | None,
    network_rotations: np.ndarray,
    weights: np.ndarray | None = None,
    settings: ReconstructionSettings = ReconstructionSettings(),
    *,
    snapping: bool = True,
    target_rotations: np.ndarray | None = None,
) -> ViewReconstruction:
    """Factorize the observation matrix of the target views and read back their 3D points.

    Parameters
    ----------
    targets : T target views aligned to the N network images (:class:`TargetView`).
    network_keypoints : (N, Z, 2) keypoints of the network images, in the frames of the views'
        ``matches``; used for the synthetic inliers when ``settings.inliers`` (may be None otherwise).
    network_rotations : (N, 3, 3) estimated rotations of the network images: held fixed by the
        "anchored" solver; the reference of the depth-reversal fix and of the object frame for
        "factorize" (see the module docstring).
    weights : (T + N,) frame weights (:func:`resampling_weights`); None = all 1.
    settings : reconstruction settings (solver, inliers, iterations, seed).
    snapping : apply :func:`xy_snap` (callers resolve the class default).
    target_rotations : (T, 3, 3) rotations the target views were docked with; held fixed by the
        "anchored" solver when ``settings.anchor_targets``. None: the target views' rotations are
        fitted (there is nothing to hold them at).

    Columns seen by fewer than 2 frames of positive weight (a target point matched nowhere, an
    inlier whose pair is visible in one training image only) and frames with fewer than 3 points are
    left out of the factorization; such target points are absent from the result (see ``index``).
    """
    T = len(targets)
    if T == 0:
        raise VvnError("reconstruction needs at least one target view")
    N = targets[0].matches.shape[0]
    Rn = np.asarray(network_rotations, dtype=np.float64)
    if Rn.shape != (N, 3, 3):
        raise VvnError(f"network rotations must have shape ({N}, 3, 3), got {Rn.shape}")
    inl = None
    if settings.inliers:
        if network_keypoints is None:
            raise VvnError("synthetic inliers need the network images' keypoints")
        kp = np.asarray(network_keypoints, dtype=np.float64)
        if kp.ndim != 3 or kp.shape[0] != N or kp.shape[2] != 2:
            raise VvnError(f"network keypoints must have shape ({N}, Z, 2), got {kp.shape}")
        inl = synthetic_inliers(kp, layout=inlier_layout(kp.shape[1], settings.inliers_per_pair))
    obs = observation_matrix(targets, inl)
    w = np.ones(T + N) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (T + N,):
        raise VvnError(f"frame weights must have shape ({T + N},), got {w.shape}")
    if not np.all(np.isfinite(w)) or (w < 0).any():
        raise VvnError("frame weights must be finite and >= 0")
    ref = np.full((T + N, 3, 3), np.nan)
    ref[T:] = Rn
    if settings.anchor_targets and settings.solver == "anchored" and target_rotations is not None:
        Rt = np.asarray(target_rotations, dtype=np.float64)
        if Rt.shape != (T, 3, 3):
            raise VvnError(f"target rotations must have shape ({T}, 3, 3), got {Rt.shape}")
        ref[:T] = Rt
    rows, cols = _solvable(obs, w)
    P = int(obs.blocks[-1])
    keep_pts = cols[cols < P]
    W = obs.W.reshape(T + N, 2, -1)[rows][:, :, cols].reshape(2 * len(rows), len(cols))
    with _single_thread_blas():
        if settings.solver == "anchored":
            yaw_kw = {}
            if settings.target_yaw is not None and np.isfinite(ref[:T]).all():
                sign = np.array([1.0 if t.mirror_of is None else -1.0 for t in targets] + [0.0] * N)
                group = np.array([t if v.mirror_of is None else v.mirror_of for t, v in enumerate(targets)] + [-1] * N)
                yaw_kw = {"yaw_frames": sign[rows], "yaw_groups": group[rows], "max_yaw": settings.target_yaw}
                ok = (np.isfinite(W[0::2]) & (w[rows][:, None] > 0) & (sign[rows][:, None] == 0)).sum(0) >= 2
                yfac = anchored_factorization(W[:, ok], w[rows], ref[rows], robust_scale=settings.robust_scale,
                                              robust_frames=rows >= T, max_iter=settings.max_iter or 200,
                                              tol=settings.tol or 1e-6, **yaw_kw)
                ref = ref.copy()
                ref[rows[rows < T]] = yfac.rotations[rows < T]
            fac = anchored_factorization(W, w[rows], ref[rows], robust_scale=settings.robust_scale,
                                         robust_frames=rows >= T,
                                         anisotropic_frames=(rows >= T) if settings.anisotropic_network else None,
                                         max_iter=settings.max_iter or 200,
                                         tol=settings.tol or 1e-6)
        else:
            fac = _factorize(W, w[rows], ref[rows], settings)
    X = np.asarray(fac.shape, dtype=np.float64)[:, : len(keep_pts)].T.copy()
    all_view = np.repeat(np.arange(T, dtype=np.int64), np.diff(obs.blocks))
    all_index = np.concatenate([np.arange(t.n_points, dtype=np.int64) for t in targets])
    view, index = all_view[keep_pts], all_index[keep_pts]
    cams = tuple(
        Camera(np.asarray(fac.rotations[t]), float(fac.scales[t]), np.asarray(fac.translations[t])) for t in range(T)
    )
    net_rot = np.full((N, 3, 3), np.nan)
    net_rot[rows[T:] - T] = fac.rotations[T:]
    if snapping:
        X = xy_snap(X, view, index, targets, cams)
    return ViewReconstruction(
        object_points=X,
        view=view,
        index=index,
        cameras=cams,
        network_rotations=net_rot,
        residual=float(fac.residual),
        iterations=int(fac.iterations),
        snapped=bool(snapping),
        observation=obs,
        weights=w,
    )


def _solvable(obs: ObservationMatrix, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frames and columns the factorization can use: (rows (F',), cols (P',)) sorted indices.

    A column needs >= 2 observing frames of positive weight (a synthetic inlier whose pair is visible
    in one training image only, a target point no network image matched); a frame needs >= 3 observed
    columns. Dropping one can invalidate the other, so both are pruned until stable. Target frames
    are never dropped: a target view left with < 3 points is an error.
    """
    seen = obs.observed()  # (F, P)
    T = obs.n_targets
    frames = np.ones(seen.shape[0], bool)
    cols = np.ones(seen.shape[1], bool)
    while True:
        s = seen & frames[:, None] & cols[None, :]
        new_cols = cols & ((s & (w[:, None] > 0)).sum(0) >= 2)
        new_frames = frames & ((seen & new_cols[None, :]).sum(1) >= 3)
        if (new_cols == cols).all() and (new_frames == frames).all():
            break
        cols, frames = new_cols, new_frames
    if not frames[:T].all():
        t = int(np.flatnonzero(~frames[:T])[0])
        raise VvnError(f"target view {obs.names[t]!r}: fewer than 3 of its points are matched in the network")
    return np.flatnonzero(frames), np.flatnonzero(cols)


def xy_snap(
    object_points: np.ndarray,
    view: np.ndarray,
    index: np.ndarray,
    targets: Sequence[TargetView],
    cameras: Sequence[Camera],
) -> np.ndarray:
    """xy-snapping (paper section 4.3) of reconstructed points, in the object frame.

    The target's own points are the only ones to trust blindly, so after factorization:

    * each point p of a (non-mirror) target view t is moved within view t's image plane so that it
      projects exactly onto its grid position: ``X_p += R_t[:2]^T (x_p - P_t X_p) / s_t``, with
      ``P_t`` view t's camera. Its depth along view t is kept. For the first target view this is
      replacing the point's x, y in the target camera frame by its image coordinates;
    * each point q of a mirror view of view t is moved by *the same image-plane offset as its
      original*: mirroring maps q back to the location ``sources[q]`` in view t (``x -> W - 1 - x``);
      the original is the grid point p of view t nearest that location (the grids coincide up to the
      grid phase), and ``X_q += R_t[:2]^T (x_p - P_t X_p) / s_t``, the offset of p before snapping.
      The mirror point is not snapped to anything of its own: its image coordinates in view t are
      unknown (it is on the hidden side), only the correction of its symmetric partner is known.

    Parameters
    ----------
    object_points : (P, 3) reconstructed points; view, index : (P,) their target view and point index.
    targets : the T target views; cameras : their T factorized cameras.

    Returns
    -------
    (P, 3) snapped object-frame points.
    """
    X = np.array(object_points, dtype=np.float64, copy=True)
    view = np.asarray(view)
    index = np.asarray(index)
    offsets: dict[int, np.ndarray] = {}
    for t, tv in enumerate(targets):
        if tv.mirror_of is not None:
            continue
        sel = np.flatnonzero(view == t)
        cam = cameras[t]
        d = tv.positions[index[sel]] - cam.project(X[sel])  # (M, 2) image-plane offsets
        full = np.zeros((tv.n_points, 2))
        full[index[sel]] = d
        offsets[t] = full
    for t, tv in enumerate(targets):
        sel = np.flatnonzero(view == t)
        if tv.mirror_of is None:
            src_view, d = t, offsets[t][index[sel]]
        else:
            src_view = int(tv.mirror_of)
            if targets[src_view].mirror_of is not None:
                raise VvnError(f"target view {tv.name!r} mirrors view {src_view}, itself a mirror")
            orig = cKDTree(targets[src_view].positions).query(tv.sources[index[sel]])[1]
            d = offsets[src_view][orig]
        cam = cameras[src_view]
        X[sel] += d @ cam.R[:2] / cam.s
    return X
