"""Rotations, viewpoints and pose distances.

Conventions (shared by the whole package)
-----------------------------------------
* Object frame: z up; the class's left/right keypoints are mirror images across x = 0.
* Camera (scaled orthographic): ``x = s * R[:2] @ X + t`` with ``R`` in SO(3) mapping the object
  frame to the camera frame. Camera x is image right, camera y is image down, camera z points away
  from the viewer, so ``depth = (R @ X)[2]`` (larger is farther).
* Viewpoint (azimuth ``a``, elevation ``e``, in-plane ``theta``, degrees), PASCAL3D+-like: the camera
  centre lies in direction ``c = (cos e sin a, -cos e cos a, sin e)`` from the object (so azimuth 0,
  elevation 0 looks along +y, elevation > 0 looks down on the object) and

  ``R(a, e, theta) = Rz(theta) @ R0(a, e)`` where the rows of ``R0`` are
  ``r_x = (cos a, sin a, 0)``, ``r_z = -c``, ``r_y = r_z x r_x`` and
  ``Rz(theta) = [[cos theta, -sin theta, 0], [sin theta, cos theta, 0], [0, 0, 1]]`` turns the image
  clockwise on screen (y is down) by ``theta``.
* Pose distance: ``||log(R_i R_j^T)||_F`` = sqrt(2) * angle(R_i R_j^T).
"""

from __future__ import annotations

import numpy as np

from ..errors import VvnError

__all__ = [
    "viewpoint_to_rotation",
    "rotation_to_viewpoint",
    "rotation_angle",
    "rotation_angle_deg",
    "pose_distance",
    "pairwise_pose_distance",
    "project_to_so3",
    "random_rotations",
    "MIRROR",
    "parse_viewpoint",
    "check_viewpoint",
    "mirror_rotation",
    "check_rotation",
    "rotation_z",
]

#: The class-frame mirror (x -> -x) that maps an object onto its bilateral mirror image.
MIRROR = np.diag([-1.0, 1.0, 1.0])


def viewpoint_to_rotation(azimuth: float, elevation: float, theta: float = 0.0) -> np.ndarray:
    """Rotation (3, 3) object -> camera for a PASCAL3D+-like viewpoint given in degrees.

    >>> R = viewpoint_to_rotation(0.0, 0.0, 0.0)
    >>> np.allclose(R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    True
    """
    a, e, th = np.deg2rad([azimuth, elevation, theta])
    c = np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
    rx = np.array([np.cos(a), np.sin(a), 0.0])
    rz = -c
    ry = np.cross(rz, rx)
    r0 = np.stack([rx, ry, rz])
    return rotation_z(th) @ r0


def rotation_z(angle) -> np.ndarray:
    """(..., 3, 3) rotations ``Rz`` by ``angle`` (radians, a scalar or any array shape) about z.

    >>> np.allclose(rotation_z(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    True
    """
    angle = np.asarray(angle, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def rotation_to_viewpoint(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`viewpoint_to_rotation`: (azimuth in [0, 360), elevation, theta) in degrees.

    At elevation +-90 the azimuth is ambiguous; it is then set to 0 and theta absorbs the rest.
    """
    R = np.asarray(R, dtype=float)
    c = -R[2]  # camera centre direction
    e = np.arcsin(np.clip(c[2], -1.0, 1.0))
    if np.hypot(c[0], c[1]) < 1e-9:
        a = 0.0
    else:
        a = np.arctan2(c[0], -c[1])
    r0 = viewpoint_to_rotation(np.rad2deg(a), np.rad2deg(e), 0.0)
    rz = R @ r0.T  # = Rz(theta)
    th = np.arctan2(rz[1, 0], rz[0, 0])
    return float(np.rad2deg(a) % 360.0), float(np.rad2deg(e)), float(np.rad2deg(th))


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle in radians of rotation(s) R (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle in degrees of rotation(s) R (..., 3, 3)."""
    return np.rad2deg(rotation_angle(R))


def pose_distance(Ri: np.ndarray, Rj: np.ndarray) -> float:
    """Riemannian distance ``||log(Ri Rj^T)||_F`` (= sqrt(2) * relative angle in radians)."""
    return float(np.sqrt(2.0) * rotation_angle(np.asarray(Ri) @ np.asarray(Rj).T))


def pairwise_pose_distance(Ra: np.ndarray, Rb: np.ndarray | None = None) -> np.ndarray:
    """All pairwise pose distances between stacks Ra (N, 3, 3) and Rb (M, 3, 3) -> (N, M)."""
    Ra = np.asarray(Ra, dtype=float)
    Rb = Ra if Rb is None else np.asarray(Rb, dtype=float)
    # trace(Ri Rj^T) = sum of elementwise products
    tr = np.einsum("nab,mab->nm", Ra, Rb)
    return np.sqrt(2.0) * np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius) to a 3x3 matrix M, via SVD with the determinant fixed to +1."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def random_rotations(n: int, seed: int) -> np.ndarray:
    """n uniformly distributed rotations (n, 3, 3), deterministic by seed."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def check_viewpoint(azimuth: float, elevation: float, theta: float = 0.0, what: str = "viewpoint") -> tuple[float, float, float]:
    """Validate a viewpoint in degrees and normalise it: azimuth to [0, 360), theta to (-180, 180].

    Azimuth and theta must lie in [-360, 360], elevation in [-90, 90] (beyond them a number is
    a typo, not an angle); VvnError naming ``what`` and the value otherwise.

    >>> check_viewpoint(-30, 10, 270)
    (330.0, 10.0, -90.0)
    """
    vals = [float(azimuth), float(elevation), float(theta)]
    for name, v, lo, hi in (("azimuth", vals[0], -360, 360), ("elevation", vals[1], -90, 90), ("theta", vals[2], -360, 360)):
        if not np.isfinite(v) or not lo <= v <= hi:
            raise VvnError(f"{what}: {name} {v:g} is outside [{lo}, {hi}] degrees")
    az = vals[0] % 360.0
    th = -((-vals[2] + 180.0) % 360.0 - 180.0)
    return az + 0.0, vals[1] + 0.0, th + 0.0


def parse_viewpoint(text: str, what: str = "--viewpoint") -> tuple[float, float, float]:
    """Parse ``"AZ,EL,THETA"`` (degrees) as given on the command line, checked by :func:`check_viewpoint`.

    >>> parse_viewpoint("30,10,0")
    (30.0, 10.0, 0.0)
    """
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise VvnError(f"{what} must be AZ,EL,THETA in degrees (e.g. 30,10,0), got {text!r}")
    return check_viewpoint(*vals, what=f"{what} {text}")


def mirror_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of the mirrored image of an object seen with rotation R: ``F R M``.

    ``F = diag(-1, 1, 1)`` flips the image x axis and :data:`MIRROR` mirrors the object frame, the
    rule of :func:`vvn.collection.mirror_instance`; in viewpoint terms (azimuth, elevation, theta)
    -> (-azimuth, elevation, -theta).

    >>> np.allclose(mirror_rotation(mirror_rotation(viewpoint_to_rotation(30, 10, 5))), viewpoint_to_rotation(30, 10, 5))
    True
    """
    return np.diag([-1.0, 1.0, 1.0]) @ np.asarray(R, dtype=np.float64) @ MIRROR


def check_rotation(rotation: np.ndarray) -> np.ndarray:
    """The rotation as a (3, 3) float64 array; VvnError unless it is a proper rotation matrix.

    >>> check_rotation(np.eye(3)).dtype
    dtype('float64')
    """
    R = np.asarray(rotation, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
            or np.linalg.det(R) < 0:
        raise VvnError("test rotation must be a proper rotation matrix (3, 3)")
    return R
