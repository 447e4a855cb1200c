"""The chained pose's covariance, with pair errors that persist from pair to pair.

Each pair's fused motion has a variance (`remote_core.fusion`), but its errors are not
independent from pair to pair: the filter's velocity carries its error into the next pairs, and
the network errs alike on pairs of one scene. Summed as if independent, the chained pose's
variance came out up to 10x too small on held-out simulator seeds (docs/results.md, "The fused
covariance, calibrated"). So the pair error is modelled as its standard deviation times a
unit-variance error ``b`` that decays over ``correlation_frames`` frame periods (a first-order
autoregression: ``b_t = phi b_{t-1} + sqrt(1 - phi^2) eps_t``, ``phi = exp(-span / tau)``
for a pair of ``span`` frame periods; one ``tau`` per component), and the covariance is
carried jointly over the pose's body-frame perturbation and ``b`` (12 x 12):

    [d_t]   [Ad  phi D] [d_{t-1}]   [D sqrt(1 - phi^2) eps_t]
    [b_t] = [0   phi I] [b_{t-1}] + [  sqrt(1 - phi^2) eps_t]

with ``Ad`` the adjoint of the pair's inverse (it carries the previous frame's perturbation into
the new frame) and ``D`` the diagonal of the pair's standard deviations. Each pair alone still
has its own variance ``D^2``; ``tau = 0`` is independent pairs (the sum of the carried
variances). ``tau`` is fitted per checkpoint with the variance scale
(`remote_core.covariance_calibration`).

Perturbations are [translation m, rotation vector rad] in the current camera frame,
``T_true = T_est @ exp(d)``, as `remote_core.tracked_pose.TrackedPose.covariance`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.geometry import invert_pose


def adjoint(T: ArrayLike) -> NDArray[np.float64]:
    """The 6x6 adjoint of pose ``T`` [4, 4] over [t, rotation vector] perturbations:
    ``T @ exp(delta) = exp(adjoint(T) @ delta) @ T``."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    skew = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[:3, 3:] = skew @ R
    out[3:, 3:] = R
    return out


def persistence(span: float, correlation_frames: ArrayLike) -> NDArray[np.float64]:
    """``phi`` [..., 6]: how much of a pair's normalised error carries to a pair ``span`` frame
    periods later, per component (``correlation_frames`` [..., 6], or one for all; 0: none)."""
    tau = np.asarray(correlation_frames, dtype=np.float64)
    tau = np.broadcast_to(tau, (6,)) if tau.ndim == 0 else tau
    decay = np.exp(-max(float(span), 0.0) / np.where(tau > 0, tau, 1.0))
    return np.where(tau > 0, decay, 0.0)


@dataclass(frozen=True, eq=False)
class PoseCovariance:
    """The joint covariance [12, 12] of the chained pose's perturbation and the persisting pair
    error (module docstring); immutable: each step returns a new one."""

    joint: NDArray[np.float64]
    correlation_frames: tuple[float, ...] = (0.0,) * 6
    """``tau`` [6] per component (tx, ty, tz, rx, ry, rz): frame periods over which a pair's
    normalised error decays (0: independent)."""

    @classmethod
    def start(cls, correlation_frames: ArrayLike = 0.0) -> PoseCovariance:
        """At the initial pose: no pose error, the pair error at its stationary unit variance;
        ``correlation_frames``: ``tau`` [6], or one for every component."""
        tau = np.broadcast_to(np.asarray(correlation_frames, dtype=np.float64), (6,))
        if not np.all(np.isfinite(tau) & (tau >= 0)):
            raise ValueError(f"correlation_frames: expected >= 0, got {tau.tolist()}")
        joint = np.zeros((12, 12))
        joint[6:, 6:] = np.eye(6)
        return cls(joint, tuple(float(v) for v in tau))

    @property
    def pose(self) -> NDArray[np.float64]:
        """The pose's covariance [6, 6] in the current camera frame (a copy)."""
        return self.joint[:6, :6].copy()

    def after_pair(self, relative: ArrayLike, variance: ArrayLike, span: float) -> PoseCovariance:
        """After chaining one pair: ``relative`` [4, 4] (T_prev_cur), its per-component
        ``variance`` [6] (m^2, rad^2), ``span`` frame periods."""
        phi = persistence(span, self.correlation_frames)
        joint = carry_joint(self.joint, relative, variance, phi)
        return PoseCovariance(joint, self.correlation_frames)

    def after_gap(self, variance: ArrayLike) -> PoseCovariance:
        """After a gap of unknown motion: ``variance`` [6] added to the pose's."""
        joint = self.joint.copy()
        joint[:6, :6] += np.diag(np.asarray(variance, dtype=np.float64))
        return PoseCovariance(joint, self.correlation_frames)


def carry_joint(
    joint: ArrayLike, relative: ArrayLike, variance: ArrayLike, phi: ArrayLike
) -> NDArray[np.float64]:
    """One pair's step of the joint covariance (module docstring) for a batch: ``joint``
    [..., 12, 12] and ``phi`` [..., 6] (the persistence per component), one ``relative``
    [4, 4] and ``variance`` [6]."""
    joint = np.asarray(joint, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    std = np.sqrt(np.asarray(variance, dtype=np.float64))
    fresh = 1.0 - phi * phi
    kept = phi * std
    carry = adjoint(invert_pose(relative))
    P, C, B = joint[..., :6, :6], joint[..., :6, 6:], joint[..., 6:, 6:]
    # The block form of F J F^T + G (1 - Phi^2) G^T, D = diag(std), Phi = diag(phi).
    carried = carry @ C
    correlated = carried * kept[..., None, :]
    out = np.empty(np.broadcast_shapes(joint.shape, (*phi.shape[:-1], 12, 12)))
    pose = (
        carry @ P @ carry.T
        + correlated
        + np.swapaxes(correlated, -1, -2)
        + kept[..., :, None] * B * kept[..., None, :]
        + _diagonal(fresh * std * std)
    )
    out[..., :6, :6] = 0.5 * (pose + np.swapaxes(pose, -1, -2))
    out[..., :6, 6:] = (
        carried * phi[..., None, :]
        + kept[..., :, None] * B * phi[..., None, :]
        + _diagonal(fresh * std)
    )
    out[..., 6:, :6] = np.swapaxes(out[..., :6, 6:], -1, -2)
    out[..., 6:, 6:] = phi[..., :, None] * B * phi[..., None, :] + _diagonal(fresh)
    return out


_IDENTITY = np.eye(6)


def _diagonal(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Diagonal matrices [..., 6, 6] of ``values`` [..., 6]."""
    return values[..., :, None] * _IDENTITY


def world_covariance(
    covariance: ArrayLike, T_world_cam: ArrayLike, T_base_cam: ArrayLike | None = None
) -> NDArray[np.float64]:
    """The pose covariance as ROS odometry reads it: position and rotation errors of the
    tracked frame B (``T_world_B = T_world_cam @ inv(T_base_cam)``; None: B is the camera)
    along the world axes, from the tracker's camera-frame ``covariance`` [6, 6]."""
    X = np.eye(4) if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
    in_base = adjoint(X) @ np.asarray(covariance, dtype=np.float64) @ adjoint(X).T
    T_world_B = np.asarray(T_world_cam, dtype=np.float64) @ np.linalg.inv(X)
    rotate = np.kron(np.eye(2), T_world_B[:3, :3])
    return rotate @ in_base @ rotate.T
