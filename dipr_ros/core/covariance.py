"""How uncertain a registration is: a 6x6 covariance from its inlier correspondences, carried
through pose composition and frame changes, and written in the ROS message convention (ROS-free).

Model. The transform is the least-squares fit of the kept stage's inlier correspondences
(source p_i -> target q_i), so its covariance is the Gauss-Newton one of that fit: residuals
r_i = q_i - T p_i with independent isotropic noise of variance sigma^2 (estimated from the
residuals, 3n - 6 degrees of freedom, at least MIN_SIGMA_M^2), Jacobian J_i = [I, -[T p_i]x],
covariance sigma^2 (sum_i J_i^T J_i)^-1. It is a lower bound: neighbouring fine points are not
independent, and the correspondences are taken as given, so sliding along a corridor (where other
correspondences would fit as well) does not show; inliers on a line leave the rotation about it
unconstrained, which shows as UNKNOWN_VARIANCE. On 12 simulated LiDAR pairs (2-6 m, yaw <= 20 deg)
the actual errors were a median 2.1x (translation) and 1.5x (rotation) the predicted standard
deviations.

Conventions. 6-vectors are (translation, rotation) in ROS order (x, y, z, rot_x, rot_y, rot_z).
Internally a pose covariance is "left" (a perturbation xi of T acts as Exp(xi) T, in the parent
frame), which composes with adjoints; `ros_pose_covariance` converts it to geometry_msgs'
PoseWithCovariance meaning (position error in the parent frame, orientation error about the pose's
own position). Poses are 4x4 T_parent_child.
"""

from __future__ import annotations

import numpy as np

MIN_SIGMA_M = 1e-3  # residual noise floor (m): no scan is better than a millimetre
UNKNOWN_VARIANCE = 1e6  # diagonal of a covariance that nothing constrains (m^2, rad^2)


def skew(v) -> np.ndarray:
    """[v]x: skew(v) @ w == cross(v, w)."""
    x, y, z = (float(c) for c in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def adjoint(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint of T for (translation, rotation) vectors: Exp(Ad_T xi) = T Exp(xi) T^-1."""
    R, t = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[:3, 3:] = skew(t) @ R
    Ad[3:, 3:] = R
    return Ad


def unknown() -> np.ndarray:
    """The covariance of something nothing constrains."""
    return np.eye(6) * UNKNOWN_VARIANCE


def registration_covariance(transform: np.ndarray, correspondences: dict) -> np.ndarray:
    """Left covariance (target frame) of `transform` = T_target_source, from a Result's
    correspondences (numpy `source`, `target` (L, 3) and boolean `inliers` (L,)); `unknown()`
    with fewer than 3 inliers."""
    inl = np.asarray(correspondences["inliers"], dtype=bool)
    src = np.asarray(correspondences["source"], dtype=np.float64)[inl]
    tgt = np.asarray(correspondences["target"], dtype=np.float64)[inl]
    n = len(src)
    if n < 3:
        return unknown()
    T = np.asarray(transform, dtype=np.float64)
    y = src @ T[:3, :3].T + T[:3, 3]  # (n, 3) source in the target frame
    sigma2 = max(float(((tgt - y) ** 2).sum()) / (3 * n - 6), MIN_SIGMA_M**2)
    s = skew(y.sum(0))
    H = np.zeros((6, 6))
    H[:3, :3] = n * np.eye(3)
    H[:3, 3:] = -s
    H[3:, :3] = s
    H[3:, 3:] = float((y**2).sum()) * np.eye(3) - y.T @ y
    return _scaled_inverse(H, sigma2)


def point_to_plane_covariance(information: np.ndarray, rms_residual: float) -> np.ndarray:
    """Left covariance (odom frame) of a point-to-plane ICP pose (local_map.Refinement) from its
    Gauss-Newton information (6, 6), unknowns (omega, v), and the RMS residual of its matches
    (the noise, at least MIN_SIGMA_M); `unknown()` without information."""
    if information is None or not np.isfinite(rms_residual):
        return unknown()
    order = [3, 4, 5, 0, 1, 2]  # (omega, v) -> (translation, rotation)
    H = np.asarray(information, dtype=np.float64)[np.ix_(order, order)]
    return _scaled_inverse(H, max(float(rms_residual) ** 2, MIN_SIGMA_M**2))


def prediction_covariance(motion: np.ndarray, floor_m: float, floor_deg: float) -> np.ndarray:
    """Left covariance of a pose extrapolated by the constant-velocity model over a gap in which
    nothing was registered: the extrapolated `motion` (4, 4) is taken as wrong by as much as it
    moves (1 sigma = its translation / its rotation angle: the motion was not observed), and by
    at least floor_m / floor_deg (the step the odometry resolves: a keyframe spacing)."""
    t = max(float(np.linalg.norm(motion[:3, 3])), floor_m)
    cos = np.clip((np.trace(motion[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    r = max(float(np.arccos(cos)), np.radians(floor_deg))
    return np.diag([t * t] * 3 + [r * r] * 3)


def _scaled_inverse(H: np.ndarray, scale: float) -> np.ndarray:
    """scale * H^-1 of a symmetric positive semi-definite H, with UNKNOWN_VARIANCE (not
    infinity) along directions that carry (nearly) no information."""
    w, V = np.linalg.eigh((H + H.T) / 2)
    var = np.full(6, UNKNOWN_VARIANCE)
    informed = w > 1e-9 * max(float(w.max()), 0.0)
    var[informed] = np.minimum(scale / w[informed], UNKNOWN_VARIANCE)
    return (V * var) @ V.T


def compose(cov_a: np.ndarray, T_a: np.ndarray, cov_b: np.ndarray) -> np.ndarray:
    """Left covariance of T_a @ T_b from those of T_a and T_b (independent)."""
    Ad = adjoint(T_a)
    return cov_a + Ad @ cov_b @ Ad.T


def change_frame(cov: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Left covariance of E T E^-1 from that of T (the same motion seen from frame E)."""
    Ad = adjoint(E)
    return Ad @ cov @ Ad.T


def body_covariance(cov: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The left covariance of T as a perturbation in T's own (child) frame: T Exp(eta)."""
    Ad = adjoint(np.linalg.inv(T))
    return Ad @ cov @ Ad.T


def ros_pose_covariance(cov: np.ndarray, T: np.ndarray) -> np.ndarray:
    """PoseWithCovariance's 6x6 of pose T from its left covariance."""
    M = np.eye(6)
    M[:3, 3:] = -skew(T[:3, 3])
    return M @ cov @ M.T


def twist_covariance(rel_cov: np.ndarray, rel: np.ndarray, dt: float) -> np.ndarray:
    """Covariance of a twist (child frame) estimated as the motion `rel` (left covariance
    `rel_cov`) over dt seconds: the registration's uncertainty in the scan's frame / dt^2."""
    if not dt > 0:
        return unknown()
    return body_covariance(rel_cov, rel) / (dt * dt)


def std_devs(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation std (3,) m, rotation std (3,) rad) of a 6x6 covariance's diagonal."""
    d = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return d[:3], d[3:]


class OdometryCovariance:
    """Covariance of odom_T_sensor built up from scan-to-keyframe registrations: each pose is the
    keyframe's pose composed with an independent registration; the first keyframe (the odom
    origin) is exact. The recoveries of a rejected step (core.odometry) compose with the previous
    pose's covariance (`update_from_last`), add a map refinement's to the keyframe's
    (`update_on_map`), or re-anchor on an extrapolated pose (`reanchor`)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        """A new trajectory: the next keyframe is the origin."""
        self.keyframe = np.zeros((6, 6))
        self.last = np.zeros((6, 6))  # of the last pose

    def update(self, keyframe_pose: np.ndarray, rel_cov: np.ndarray, new_keyframe: bool) -> np.ndarray:
        """The covariance of keyframe_pose @ rel; it becomes the keyframe's when `new_keyframe`."""
        cov = compose(self.keyframe, keyframe_pose, rel_cov)
        return self._set(cov, new_keyframe)

    def update_from_last(self, last_pose: np.ndarray, rel_cov: np.ndarray, new_keyframe: bool) -> np.ndarray:
        """The covariance of last_pose @ rel (registered against the previous scan)."""
        return self._set(compose(self.last, last_pose, rel_cov), new_keyframe)

    def update_on_map(self, map_cov: np.ndarray, new_keyframe: bool) -> np.ndarray:
        """The covariance of a pose registered to the local map (`map_cov`, odom frame): the map
        is as uncertain as the keyframe that placed it last."""
        return self._set(self.keyframe + map_cov, new_keyframe)

    def reanchor(self, last_pose: np.ndarray, gap_cov: np.ndarray) -> np.ndarray:
        """The covariance of last_pose @ gap, a pose extrapolated over a gap in tracking
        (`prediction_covariance`); the new keyframe's, which every later pose inherits."""
        return self._set(compose(self.last, last_pose, gap_cov), True)

    def _set(self, cov: np.ndarray, new_keyframe: bool) -> np.ndarray:
        self.last = cov
        if new_keyframe:
            self.keyframe = cov
        return cov


def pose_std_values(cov: np.ndarray | None, T: np.ndarray) -> dict:
    """The pose's standard deviations as diagnostic key / values ({} without a covariance)."""
    if cov is None:
        return {}
    st, sr = std_devs(ros_pose_covariance(cov, T))
    return {
        "pose_std.xyz_m": " ".join(f"{x:.4f}" for x in st),
        "pose_std.rpy_deg": " ".join(f"{x:.3f}" for x in np.degrees(sr)),
    }
