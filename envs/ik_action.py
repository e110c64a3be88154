"""The paper's action space as a TorchRL transform: relative hand motion -> joint targets.

:class:`RelativeEEAction` is an inverse transform on ``"action"``: outside the env the action is
``float32 [7]`` = (dx, dy, dz, droll, dpitch, dyaw) of the hand in the robot's base frame plus a
gripper command in [-1 (close), 1 (open)]; inside, :class:`~mmil.envs.env.HsrEnv` receives the
``[9]`` joint targets that :class:`~mmil.envs.ik.WholeBodyIK` solved for. It keeps the IK's state
(the commanded hand pose) per episode and resynchronises it from the physics on reset.

Out-of-range commands are clipped to the action bounds, infeasible ones are held by the IK's
limits and anti-windup; both set ``("info", "ik_clipped")``. A NaN/inf action, a wrong shape or
a dtype other than the spec's float32 (float64, int, bool...: it would otherwise come back in the
output tensordict) raises :class:`~mmil.errors.ActionError`.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

from mmil import keys
from mmil.errors import ActionError

from .env import check_action_dtype
from .ik import WholeBodyIK
from .robot import GRIPPER_OPEN

#: Meaning of each entry of the 7-D action (hand motion in the base frame, gripper command).
ACTION_NAMES: tuple[str, ...] = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
#: Per-step bounds of the relative action: translation (m) and rotation (rad) at 10 Hz.
MAX_TRANSLATION, MAX_ROTATION = 0.05, 0.25


class RelativeEEAction(Transform):
    """Inverts the 7-D relative end-effector action into the base env's joint targets.

    The base env must be an :class:`~mmil.envs.env.HsrEnv` (the transform reads its ``sim`` on
    reset). The IK model is built on first use from the base env's variant.

    Args:
        n_iterations: IK iterations per step.
        max_lead: anti-windup bound (m, rad) of the target ahead of the reached pose.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from mmil.envs.env import HsrEnv
        >>> from mmil.envs.variants import get_variant
        >>> env = TransformedEnv(HsrEnv(get_variant("pick_bottle_from_shelf", "id")), RelativeEEAction())
        >>> env.action_spec.shape
        torch.Size([7])
    """

    def __init__(self, n_iterations: int = 3, max_lead: tuple[float, float] = (0.05, 0.3)) -> None:
        super().__init__(
            in_keys=[], out_keys=[], in_keys_inv=[keys.ACTION], out_keys_inv=[keys.ACTION]
        )
        self.n_iterations, self.max_lead = n_iterations, max_lead
        self.ik: WholeBodyIK | None = None
        self.clipped = False

    @property
    def _sim(self):
        return self.parent.base_env.sim

    def _ensure_ik(self) -> WholeBodyIK:
        if self.ik is None:
            self.ik = WholeBodyIK(
                self.parent.base_env.variant, n_iterations=self.n_iterations, max_lead=self.max_lead
            )
        return self.ik

    # ------------------------------------------------------------------ specs
    def transform_input_spec(self, input_spec: Composite) -> Composite:
        device = input_spec.device
        low = torch.tensor([-MAX_TRANSLATION] * 3 + [-MAX_ROTATION] * 3 + [-1.0])
        input_spec["full_action_spec", keys.ACTION] = Bounded(
            low, -low, (keys.ACTION_DIM,), dtype=torch.float32, device=device
        )
        return input_spec

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[keys.IK_CLIPPED] = Bounded(
            0, 1, (), dtype=torch.bool, device=observation_spec.device
        )
        return observation_spec

    # ------------------------------------------------------------------ episode
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        ik = self._ensure_ik()
        base = self.parent.base_env
        ik.reset(self._sim.robot_qpos(), base.episode.head)
        self.clipped = False
        tensordict_reset.set(keys.IK_CLIPPED, torch.tensor(False, device=tensordict_reset.device))
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION)
        check_action_dtype(action, f"float32 [{keys.ACTION_DIM}]")
        if tuple(action.shape) != (keys.ACTION_DIM,):
            raise ActionError(
                f"action of shape {tuple(action.shape)}: need ({keys.ACTION_DIM},) = dx, dy, dz, "
                "droll, dpitch, dyaw, gripper (wrap the env in SerialEnv for a batch)"
            )
        a = action.detach().cpu().numpy().astype(float)
        if not np.isfinite(a).all():
            raise ActionError(f"action {a} contains NaN or inf")
        bound = np.array([MAX_TRANSLATION] * 3 + [MAX_ROTATION] * 3 + [1.0])
        clipped = np.clip(a, -bound, bound)
        ik = self._ensure_ik()
        ik.move_target(clipped[:3], clipped[3:6])
        q, held = ik.solve()
        self.clipped = bool(held or not np.array_equal(clipped, a))
        fingers = 0.5 * (clipped[6] + 1.0) * GRIPPER_OPEN
        target = torch.as_tensor(np.r_[q, fingers], dtype=torch.float32, device=action.device)
        tensordict.set(keys.ACTION, target)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(
            keys.IK_CLIPPED, torch.tensor(self.clipped, device=next_tensordict.device)
        )
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict
