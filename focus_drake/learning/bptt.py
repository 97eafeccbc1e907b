"""Trajectory training's rollout, forward and backward by hand (pure torch, no Drake).

Trajectory training (``TrainConfig(examples="trajectories")``) rolls a batch of examples out
open loop (:func:`~focus_drake.learning.rollouts.ragged_rollout`) and back-propagates through
every step. Each step is a batch of at most 32 rows, so under autograd its cost is the per-op
overhead of the gripper frame (about 40 small recorded operations forward and as many backward)
and one small weight-gradient product per layer per step, not the arithmetic
(``benchmarks/finetune_speed.py --backward both`` measures the two side by side).

:class:`ManualRollout` computes the same thing for the model the online loop fine-tunes (an MLP
with ReLU in the gripper frame, :func:`supports`):

* ``forward`` runs the model's own operations (its ``_frame_features``, then the layers one by
  one to keep their activations) without recording a graph, so
  the predictions are the model's bit for bit, and keeps what the backward pass needs;
* ``backward(g)`` takes the loss's gradient with respect to the predictions (B, T, S) and
  back-propagates it through time by the chain rule written out below, then forms each layer's
  weight gradient as one matrix product over all the steps of the batch, and adds the results
  to the parameters' ``.grad``.

The gradients equal autograd's up to float rounding (the sums run in another order; the tests
compare them in float64 to 1e-9). Models it does not support train with autograd.

Per step, with rows b (the examples still running), s the state, a the action, the gripper frame
origin o = (l + r) / 2 and yaw theta = atan2(d_y, d_x), d = r - l (``DynamicsModel._gripper_frame``):

    F = Rot(-theta) [s - o, a - s_ref]            (every (x, y, z) triple rotated about z)
    X = (F - mu_in) / sigma_in,  H1 = relu(X W1' + b1),  H2 = relu(H1 W2' + b2),  Y = H2 W3' + b3
    P = Rot(theta) (Y sigma_out + mu_out),  s_next = s + P

and for the gradient G of s_next: G_P = G; d/dtheta Rot(theta) v = Rot(theta) (-v_y, v_x), so
theta collects sum(G_y P_x - G_x P_y) from the output and sum(G_Fx F_y - G_Fy F_x) from the
input rotation; atan2's gradient (-d_y, d_x) / |d_xy|^2 takes it to the grippers.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from focus_drake.domains.base import Domain
from focus_drake.learning.dynamics import _rotate_xy


def supports(model) -> bool:
    """True for the models :class:`ManualRollout` differentiates by hand: an MLP with ReLU in the
    gripper frame, without absolute inputs, on a state and action of (x, y, z) triples whose
    action references are the six contiguous gripper coordinates."""
    cfg = model.config
    if cfg.architecture != "mlp" or cfg.frame != "gripper" or cfg.activation != "relu":
        return False
    if model.absolute_layer is not None:
        return False
    if model.state_dim % 3 or model.action_dim != 6:
        return False
    ref = [int(i) for i in model.domain.action_reference_indices]
    if ref != list(range(ref[0], ref[0] + 6)):
        return False
    if type(model.domain).action_delta is not Domain.action_delta:  # backward assumes a - s_ref
        return False
    layers = list(model.net)
    linears = layers[0::2]
    return (all(isinstance(m, nn.Linear) for m in linears)
            and all(isinstance(m, nn.ReLU) for m in layers[1::2])
            and len(layers) % 2 == 1)


# v @ _J = (v_y, -v_x, 0) and v @ _J.T = (-v_y, v_x, 0) for row triples v
_J = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


class ManualRollout:
    """One batch's rollout of ``model`` with its backward pass by hand (module docstring).

    ``forward(states0, actions, lengths)`` -> predictions (B, T, S) as ``ragged_rollout`` gives
    them (zeros past each length; the rows must be sorted longest first, as the trainer's
    batches are). ``backward(grad)`` adds the parameters' gradients for the loss whose gradient
    with respect to those predictions is ``grad``. One forward, then at most one backward.
    """

    def __init__(self, model):
        if not supports(model):
            raise ValueError("ManualRollout: the model is not an MLP with ReLU in the gripper frame")
        self.model = model
        self.linears = list(model.net)[0::2]
        self.ref0 = int(model.domain.action_reference_indices[0])
        self.points = model.state_dim // 3
        self._steps = None

    @torch.no_grad()
    def forward(self, states0: torch.Tensor, actions: torch.Tensor, lengths) -> torch.Tensor:
        m = self.model
        lengths = torch.as_tensor(lengths, dtype=torch.long)
        b, t_max = actions.shape[0], actions.shape[1]
        if b and bool((lengths[1:] > lengths[:-1]).any()):
            raise ValueError("ManualRollout.forward: rows must be sorted longest first")
        running = (lengths[None, :] > torch.arange(t_max)[:, None]).sum(dim=1).tolist()
        inorm, onorm = m.input_normalizer, m.output_normalizer
        pred = actions.new_zeros((b, t_max, m.state_dim))
        steps = []
        s = states0
        for t in range(t_max):
            n = running[t]
            if n == 0:
                break
            s = s[:n]
            # the model's own frame code: [Rot(-theta)(s - o), Rot(-theta)(a - s_ref)]
            feats, (_, c, sn) = m._frame_features(s, actions[:n, t])
            h = x = inorm.normalize(feats)
            hidden = []
            for i, lin in enumerate(self.linears):
                h = F.linear(h, lin.weight, lin.bias)
                if i < len(self.linears) - 1:
                    h = torch.relu(h)
                    hidden.append(h)
            out = _rotate_xy(onorm.denormalize(h), c, sn)
            steps.append((n, s, c, sn, feats, x, hidden, out))  # s: this step's input state
            s = s + out
            pred[:n, t] = s
        self._steps = steps
        return pred

    @torch.no_grad()
    def backward(self, grad: torch.Tensor) -> None:
        if self._steps is None:
            raise RuntimeError("ManualRollout.backward: call forward first (once per backward)")
        m = self.model
        steps, self._steps = self._steps, None
        if not steps:  # an empty batch: nothing to add
            return
        dtype = grad.dtype
        j = _J.to(dtype)
        sign = torch.tensor([[-1.0], [1.0]], dtype=dtype)  # left, right gripper
        r0, k = self.ref0, self.points
        std_out = m.output_normalizer.std
        # d input / d features folded into the first layer: (g W1) / sigma_in = g (W1 / sigma_in)
        weights = [lin.weight for lin in self.linears]
        first = weights[0] / m.input_normalizer.std
        layer_in = [[] for _ in self.linears]   # each layer's input, every step
        layer_grad = [[] for _ in self.linears]  # the gradient of each layer's output
        carry = None
        for t in range(len(steps) - 1, -1, -1):
            n, s, c, sn, feats, x, hidden, out = steps[t]
            d = s[:, r0 + 3:r0 + 6] - s[:, r0:r0 + 3]  # right - left gripper, as the model's frame
            g = grad[:n, t].clone()
            if carry is not None:
                g[:carry.shape[0]] += carry
            g3 = g.view(n, k, 3)
            zero, one = torch.zeros_like(c), torch.ones_like(c)
            # rows (x, y, z) @ rot = Rot(-theta) applied: (c x + s y, -s x + c y, z)
            rot = torch.stack([c, -sn, zero, sn, c, zero, zero, zero, one], dim=-1).view(n, 3, 3)
            # s_next = s + Rot(theta) D: d/dD = Rot(-theta) g; d/dtheta = sum g . (-P_y, P_x, 0)
            g_theta = torch.bmm(g.view(n, 1, -1), (out.view(n, k, 3) @ j.T).view(n, -1, 1)).view(n)
            g_h = torch.bmm(g3, rot).view(n, -1) * std_out
            ins = [x, *hidden]
            for i in range(len(self.linears) - 1, -1, -1):
                layer_in[i].append(ins[i])
                layer_grad[i].append(g_h)
                g_h = g_h @ (weights[i] if i else first)
                if i:
                    g_h = torch.ops.aten.threshold_backward(g_h, hidden[i - 1], 0)
            g_f = g_h.view(n, -1, 3)  # d loss / d features
            # F = Rot(-theta) V: d/dV = Rot(theta) g_F; d/dtheta = sum g_F . (F_y, -F_x, 0)
            g_theta = g_theta + torch.bmm(g_h.view(n, 1, -1), (feats.view(n, -1, 3) @ j).view(n, -1, 1)).view(n)
            g_v = torch.bmm(g_f, rot.transpose(1, 2))
            g_s = g + g_v[:, :k].reshape(n, -1)
            # v = [s - o, a - s_ref]; o = (l + r) / 2; theta = atan2(d_y, d_x), d = r - l
            origin_share = g_v[:, :k].sum(dim=1) * -0.5  # (n, 3), to each gripper
            g_yaw = (g_theta / (d[:, 0] ** 2 + d[:, 1] ** 2))[:, None] * (d @ j.T)  # (-d_y, d_x, 0)
            g_s[:, r0:r0 + 6] += (origin_share[:, None, :] + sign * g_yaw[:, None, :]
                                  - g_v[:, k:]).reshape(n, 6)
            carry = g_s
        for i, lin in enumerate(self.linears):
            inputs = torch.cat(layer_in[i])
            grads = torch.cat(layer_grad[i])
            for p, value in ((lin.weight, grads.T @ inputs), (lin.bias, grads.sum(dim=0))):
                if not p.requires_grad:
                    continue
                if p.grad is None:
                    p.grad = value
                else:
                    p.grad += value
