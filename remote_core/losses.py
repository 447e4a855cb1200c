"""Training losses: the REMOTE geometric pose loss and FastFlowNet's multi-scale flow loss."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from remote_core.geometry_torch import quat_log

FASTFLOWNET_LEVEL_WEIGHTS = (0.32, 0.08, 0.02, 0.01, 0.005)  # levels 6 (coarsest) .. 2


def _check_pose_vectors(prediction: Tensor, target: Tensor, who: str) -> None:
    """ValueError unless both are [B, 7] of one batch size."""
    for name, x in (("prediction", prediction), ("target", target)):
        if x.ndim != 2 or x.shape[1] != 7:
            raise ValueError(f"{who}: {name} must have shape [B, 7], got {tuple(x.shape)}")
    if prediction.shape != target.shape:
        raise ValueError(
            f"{who}: prediction {tuple(prediction.shape)} and target "
            f"{tuple(target.shape)} differ in batch size"
        )


class GeometricLoss(nn.Module):
    """Pose loss with learnable homoscedastic weights (paper; NOTES §2):

    ``L = |t - t^|_1 exp(-l_t) + l_t + |log q - log q^|_1 exp(-l_r) + l_r``

    on pose vectors [B, 7] ``[tx, ty, tz, qw, qx, qy, qz]`` (metres, any non-zero quaternion
    length; both quaternions are normalised to w >= 0 before the log, so q and -q give the same
    loss). ``|.|_1`` is the mean absolute error over batch and the three components, as the
    authors' predecessor code (``nn.L1Loss``, mean reduction) computes it. ``l_t`` and ``l_r`` are
    parameters (initially 0 and -3): give them to the optimiser with the network's parameters.
    """

    def __init__(self, init_translation_log_var: float = 0.0, init_rotation_log_var: float = -3.0):
        super().__init__()
        self.translation_log_var = nn.Parameter(torch.tensor(float(init_translation_log_var)))
        self.rotation_log_var = nn.Parameter(torch.tensor(float(init_rotation_log_var)))

    def errors(self, prediction: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """Unweighted terms: translation L1 (metres) and quaternion-log L1 (radians)."""
        _check_pose_vectors(prediction, target, "GeometricLoss")
        translation = (prediction[:, :3] - target[:, :3]).abs().mean()
        rotation = (quat_log(prediction[:, 3:]) - quat_log(target[:, 3:])).abs().mean()
        return translation, rotation

    def forward(self, prediction: Tensor, target: Tensor) -> Tensor:
        """Scalar loss of predictions [B, 7] against targets [B, 7]."""
        translation, rotation = self.errors(prediction, target)
        l_t, l_r = self.translation_log_var, self.rotation_log_var
        return translation * torch.exp(-l_t) + l_t + rotation * torch.exp(-l_r) + l_r

    def weights(self) -> dict[str, float]:
        """Current learnable log-variances, for logging."""
        return {
            "translation_log_var": float(self.translation_log_var.detach()),
            "rotation_log_var": float(self.rotation_log_var.detach()),
        }


def pose_residuals(prediction: Tensor, target: Tensor) -> Tensor:
    """Per-component residuals [B, 6] of pose vectors [B, 7]: ``t - t^`` (metres) and
    ``log q - log q^`` (radians, half the rotation angle), the terms of `GeometricLoss`."""
    _check_pose_vectors(prediction, target, "pose_residuals")
    return torch.cat(
        [
            prediction[:, :3] - target[:, :3],
            quat_log(prediction[:, 3:]) - quat_log(target[:, 3:]),
        ],
        dim=1,
    )


class LaplaceNLL(nn.Module):
    """The negative log-likelihood that matches `GeometricLoss`'s L1 terms, per pose component:

    ``NLL = mean over batch and the 6 components of |e| / b + log b``  (+ log 2, dropped)

    with ``e`` the residuals of `pose_residuals` (translation m, log q rad) and ``log b`` [B, 6]
    the predicted Laplace log-scales (``PoseNet.forward_uncertain``). Minimised over b at
    ``b = |e|``: a head trained with it predicts the expected absolute error of each component
    (its standard deviation is ``sqrt(2) b``).
    """

    def forward(self, prediction: Tensor, target: Tensor, log_scale: Tensor) -> Tensor:
        """Scalar NLL of predictions [B, 7] with log-scales [B, 6] against targets [B, 7]."""
        residual = pose_residuals(prediction, target)
        if log_scale.shape != residual.shape:
            raise ValueError(
                f"LaplaceNLL: log_scale must have shape {tuple(residual.shape)}, "
                f"got {tuple(log_scale.shape)}"
            )
        return (residual.abs() * torch.exp(-log_scale) + log_scale).mean()


class MultiScaleFlowLoss(nn.Module):
    """FastFlowNet's fine-tuning loss (paper Eq. 1, after PWC-Net / IRR-PWC):

    ``L = sum_l w_l * sum_pixels (|f_l - g_l|_2 + epsilon)^q``, averaged over the batch,

    where ``f_l`` [B, 2, h_l, w_l] is the network's level-l output (pixels / ``flow_scale``),
    listed coarse to fine (levels 6..2), and ``g_l`` the target flow [B, 2, H, W] (pixels, input
    resolution) divided by ``flow_scale`` and area-averaged to level l's size. Flow values are not
    rescaled with resolution (the network's convention). With a ``valid`` mask [B, H, W] or
    [B, 1, H, W], pooling averages valid pixels only and a level pixel counts if any of its
    input pixels is valid.
    """

    def __init__(
        self,
        level_weights: Sequence[float] = FASTFLOWNET_LEVEL_WEIGHTS,
        epsilon: float = 0.01,
        q: float = 0.4,
        flow_scale: float = 20.0,
    ):
        super().__init__()
        self.level_weights = tuple(float(w) for w in level_weights)
        self.epsilon = float(epsilon)
        self.q = float(q)
        self.flow_scale = float(flow_scale)

    def forward(
        self, predictions: Sequence[Tensor], target_flow: Tensor, valid: Tensor | None = None
    ) -> Tensor:
        """Scalar loss; see the class docstring for shapes and units."""
        if len(predictions) != len(self.level_weights):
            raise ValueError(
                f"MultiScaleFlowLoss: {len(predictions)} predictions for "
                f"{len(self.level_weights)} level weights"
            )
        if target_flow.ndim != 4 or target_flow.shape[1] != 2:
            raise ValueError(
                f"MultiScaleFlowLoss: target_flow must be [B, 2, H, W], "
                f"got {tuple(target_flow.shape)}"
            )
        batch = target_flow.shape[0]
        mask = self._mask(valid, target_flow)
        target = target_flow / self.flow_scale
        total = target_flow.new_zeros(())
        for weight, prediction in zip(self.level_weights, predictions, strict=True):
            if prediction.ndim != 4 or prediction.shape[:2] != (batch, 2):
                raise ValueError(
                    f"MultiScaleFlowLoss: prediction must be [{batch}, 2, h, w], "
                    f"got {tuple(prediction.shape)}"
                )
            size = (prediction.shape[-2], prediction.shape[-1])
            mask_l = F.adaptive_avg_pool2d(mask, size)
            target_l = F.adaptive_avg_pool2d(target * mask, size) / mask_l.clamp_min(1e-12)
            # vector_norm's gradient at a zero residual is 0 (sqrt would give NaN there).
            residual = torch.linalg.vector_norm(prediction - target_l, dim=1, keepdim=True)
            robust = (residual + self.epsilon) ** self.q
            total = total + weight * (robust * (mask_l > 0)).sum()
        return total / batch

    @staticmethod
    def _mask(valid: Tensor | None, target_flow: Tensor) -> Tensor:
        """Float mask [B, 1, H, W] (all ones without ``valid``)."""
        b, _, h, w = target_flow.shape
        if valid is None:
            return target_flow.new_ones((b, 1, h, w))
        if valid.ndim == 3:
            valid = valid.unsqueeze(1)
        if tuple(valid.shape) != (b, 1, h, w):
            raise ValueError(
                f"MultiScaleFlowLoss: valid must be [{b}, {h}, {w}] or "
                f"[{b}, 1, {h}, {w}], got {tuple(valid.shape)}"
            )
        return valid.to(target_flow.dtype)
