"""The RLTS learner's fast paths: the same numbers as the plain form, bit for bit, with less
per-operation overhead.

For the small networks of :mod:`hmrcs_marl.agents.dqn` a gradient step is mostly overhead, not
arithmetic. Each piece here replaces a library call by the same kernels in the same order, and
a test pins it against the form it replaces:

* :class:`ExplicitBackward` — the loss (eq 3) and its gradients for a ReLU trunk with the
  backward pass written out (autograd's formulas, no graph recorded); other activations use
  :meth:`DQNAgents._autograd_loss_and_gradients <hmrcs_marl.agents.dqn.DQNAgents>`;
* :class:`Adam` — ``torch.optim.Adam``'s arithmetic without its bookkeeping;
* :func:`clip_per_agent` — per-agent gradient-norm clipping with a cheap exit when no agent
  needs it;
* :func:`update_normalizer` (with the compiled :func:`running_moments`) — rsl_rl's
  ``EmpiricalNormalization.update`` on its buffers, without a dozen torch calls per step;
* :func:`trunk_plan` — the layers of the rsl_rl MLP trunk, for the batched forward;
* :func:`intra_op_threads` / :func:`with_threads` — run with one torch intra-op thread (the
  networks are far too small for intra-op parallelism to pay; the results do not depend on it).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numba
import numpy as np
import torch
from rsl_rl.modules import EmpiricalNormalization
from torch import nn

__all__ = ["intra_op_threads", "with_threads", "trunk_plan", "running_moments",
           "update_normalizer", "Adam", "ExplicitBackward", "clip_per_agent"]


# ---------------------------------------------------------------------- threads
@contextmanager
def intra_op_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads, then restore the caller's setting."""
    old = torch.get_num_threads()
    if n is None or n == old:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def with_threads(n: int | None, fn: Any, *args: Any) -> Any:
    """``fn(*args)`` with ``n`` torch intra-op threads (:func:`intra_op_threads` without a
    generator per call: this runs twice per step)."""
    old = torch.get_num_threads()
    if n is None or n == old:
        return fn(*args)
    torch.set_num_threads(n)
    try:
        return fn(*args)
    finally:
        torch.set_num_threads(old)


# ---------------------------------------------------------------------- the trunk's layers
def trunk_plan(net: nn.Module) -> list[tuple[str, str, nn.Module | None]]:
    """``(weight name, bias name, activation or None)`` per linear layer of the rsl_rl trunk
    of ``net`` (a :class:`~hmrcs_marl.agents.dqn.DuelingQNetwork`)."""
    plan: list[tuple[str, str, nn.Module | None]] = []
    # every child, not named_children(): that skips a module met before, and rsl_rl's MLP
    # repeats one activation module between its hidden layers (from the third layer on)
    for name, module in net.trunk._modules.items():
        if isinstance(module, nn.Linear):
            plan.append((f"trunk.{name}.weight", f"trunk.{name}.bias", None))
        elif plan and plan[-1][2] is None and not any(True for _ in module.parameters()):
            plan[-1] = (plan[-1][0], plan[-1][1], module)  # elementwise activation
        else:
            raise TypeError(f"DQNAgents: unsupported trunk layer {module!r}")
    return plan


# ---------------------------------------------------------------------- the normaliser
@numba.njit(cache=True, nogil=True)
def running_moments(mean_x: np.ndarray, var_x: np.ndarray, n: int, one_row: bool,
                    count: np.ndarray, mean: np.ndarray, var: np.ndarray) -> bool:
    """rsl_rl's ``EmpiricalNormalization.update`` after the batch statistics and before the
    square root, element by element on its flat float32 buffers (``count`` a 1-element int64
    view): the same float32 operations in the same order. ``one_row``: the batch is the
    single row ``mean_x`` and its statistics are torch's for one row (mean ``0 + x``, variance
    ``x − x``). Writes nothing and returns False if any input or buffer is not finite (the
    caller lets rsl_rl do that update)."""
    for i in range(mean.size):
        if not (np.isfinite(mean_x[i]) and np.isfinite(var_x[i]) and np.isfinite(mean[i])
                and np.isfinite(var[i])):
            return False
    count[0] += n
    rate = np.float32(n) / np.float32(count[0])  # count_x / count: int64 → float32
    zero = np.float32(0.0)
    for i in range(mean.size):
        mx = zero + mean_x[i] if one_row else mean_x[i]
        vx = mean_x[i] - mean_x[i] if one_row else var_x[i]
        delta_mean = mx - mean[i]
        mean[i] += rate * delta_mean
        var[i] += rate * (vx - var[i] + delta_mean * (mx - mean[i]))
    return True


def update_normalizer(nz: EmpiricalNormalization, obs: np.ndarray) -> None:
    """``nz.update`` with per-agent observations ``obs [K, n, D]`` (float32): rsl_rl's running
    mean and variance update compiled over its buffers (:func:`running_moments`) — the same
    values bit for bit (tested against rsl_rl's), without a dozen torch calls on ``[1, K, D]``
    tensors per step. A batch of more than one row takes its mean and variance from torch's
    reductions over ``torch.as_tensor(obs).transpose(0, 1)``, as rsl_rl got it (the memory
    layout decides their summation order, so it is kept). Anything else — ``until``, eval
    mode, torch.distributed, a value that is not finite — goes to ``nz.update`` itself. The
    square root is torch's, whose float32 result is not always the correctly rounded one numba
    or numpy give."""
    n = obs.shape[1]
    if (nz.training and nz.until is None
            and not (torch.distributed.is_available() and torch.distributed.is_initialized())):
        if n == 1:
            mean_x = var_x = obs[:, 0].reshape(-1)
        else:
            x = torch.as_tensor(obs).transpose(0, 1)  # [n, K, D]
            var_x = torch.var(x, dim=0, unbiased=False, keepdim=True).numpy().reshape(-1)
            mean_x = torch.mean(x, dim=0, keepdim=True).numpy().reshape(-1)
        if running_moments(mean_x, var_x, n, n == 1, nz.count.numpy().reshape(1),
                           nz._mean.numpy().reshape(-1), nz._var.numpy().reshape(-1)):
            torch.sqrt(nz._var, out=nz._std)  # torch's square root (not IEEE's: MKL's)
            return
    nz.update(torch.as_tensor(obs).transpose(0, 1))


# ---------------------------------------------------------------------- the optimiser
class Adam:
    """``torch.optim.Adam(params, lr, foreach=True)``'s update, on gradients given to ``step``.

    The same kernels in the same order with the same scalars (the bias corrections from the
    step count), so the parameters come out the same bit for bit (tested against torch's
    Adam). Left out is torch.optim's per-step bookkeeping (grouping tensors by device and
    dtype, reading step tensors, hooks, profiler records), which for these small networks
    costs as much as the arithmetic. The steps of one IEEE operation each (``v ← β₂ v``,
    ``√v``, ``/ √(1 − β₂ᵗ)``, ``+ ε``) run once over all parameters' second moments, kept in one
    flat buffer: the same per-element results in one call instead of one per tensor. The
    fused ones (``lerp``, ``addcmul``, ``addcdiv``) stay per tensor: their vectorised and
    scalar code paths may round differently, and which elements take which depends on the
    tensor's size. Elementwise throughout: the stacked ``[K, ...]`` tensors get K independent
    Adams."""

    def __init__(self, params: list[torch.Tensor], lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params, self.lr, self.betas, self.eps = params, lr, betas, eps
        self.exp_avgs = [torch.zeros_like(p, memory_format=torch.contiguous_format)
                         for p in params]
        sizes = [p.numel() for p in params]
        self._exp_avg_sq = torch.zeros(sum(sizes))  # flat; exp_avg_sqs are views into it
        self._denominator = torch.zeros(sum(sizes))
        self.exp_avg_sqs = [v.view(p.shape) for v, p in zip(self._exp_avg_sq.split(sizes),
                                                             params)]
        self._denominators = [v.view(p.shape) for v, p in zip(self._denominator.split(sizes),
                                                              params)]
        self.steps = 0

    @torch.no_grad()
    def step(self, grads: list[torch.Tensor]) -> None:
        """One Adam step of every parameter with its gradient (``grads`` in ``params`` order)."""
        beta1, beta2 = self.betas
        self.steps += 1
        torch._foreach_lerp_(self.exp_avgs, grads, 1 - beta1)
        self._exp_avg_sq.mul_(beta2)
        torch._foreach_addcmul_(self.exp_avg_sqs, grads, grads, 1 - beta2)
        bias_correction1 = 1 - beta1 ** float(self.steps)
        bias_correction2 = 1 - beta2 ** float(self.steps)
        torch.sqrt(self._exp_avg_sq, out=self._denominator)
        self._denominator.div_(bias_correction2 ** 0.5)
        self._denominator.add_(self.eps)
        torch._foreach_addcdiv_(self.params, self.exp_avgs, self._denominators,
                                (self.lr / bias_correction1) * -1)


# ---------------------------------------------------------------------- the backward pass
class ExplicitBackward:
    """The TD errors, the per-agent loss (eq 3) and its gradients of a ReLU trunk with the
    backward pass written out — what ``DQNAgents._autograd_loss_and_gradients`` gets from
    autograd, bit for bit.

    Each line is the formula of the autograd node it replaces (named in the comment), on the
    same tensors in the same order, so the gradients are autograd's (tested, and the shipped
    checkpoint regenerates) — without recording a graph and running autograd's engine, which
    for these small networks cost more than the arithmetic. Gradients come out contiguous, as
    ``.grad`` holds them, in views of one buffer (:attr:`flat`, for the clip's norm)
    overwritten by the next call.

    Args:
        params: the stacked online parameters ``name → [K, ...]``.
        layers: their views ``(Wᵀ, b, activation)`` per trunk layer, then ``(Wᵀ, b)`` of the
            value and of the advantage head (``DQNAgents._layers``).
        plan: ``(weight name, bias name, torch.relu or None)`` per trunk layer.
    """

    def __init__(self, params: dict[str, torch.Tensor], layers: list[tuple[Any, ...]],
                 plan: list[tuple[str, str, Any]]):
        self.params, self.layers, self.plan = params, layers, plan
        sizes = [p.numel() for p in params.values()]
        self.flat = torch.zeros(sum(sizes))
        self.grads = {name: g.view(p.shape) for (name, p), g in
                      zip(params.items(), self.flat.split(sizes))}
        self._mean_gradient: dict[tuple[int, int], torch.Tensor] = {}

    def __call__(self, obs: torch.Tensor, act: torch.Tensor, y: torch.Tensor,
                 weights: torch.Tensor, valid: torch.Tensor | None
                 ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """``(δ [K, n], loss [K], gradients in params order)`` of one minibatch."""
        p = self.params
        *trunk, (value_w, value_b), (adv_w, adv_b) = self.layers
        with torch.no_grad():
            xs = [obs]  # each layer's input, then the trunk's output h
            for weight_t, bias, relu in trunk:
                x = torch.bmm(xs[-1], weight_t) + bias
                xs.append(x if relu is None else torch.relu(x))
            h = xs.pop()
            v = torch.bmm(h, value_w) + value_b
            a = torch.bmm(h, adv_w) + adv_b
            q = v + a - a.mean(dim=-1, keepdim=True)
            index = act[..., None]
            td = y - q.gather(-1, index)[..., 0]
            if valid is not None:
                td = td * valid
            loss_per_agent = (weights * td.pow(2)).mean(dim=1)
            k, n, num_actions = q.shape
            # ∂(Σ_k loss_k) / ∂δ: SumBackward, MeanBackward (1/n), MulBackward (w), PowBackward
            g = self._mean_gradient.get((k, n))
            if g is None:
                g = self._mean_gradient[k, n] = torch.ones(k).unsqueeze(1).expand(k, n) / n
            g = g * weights
            g = g * (2 * td)
            if valid is not None:
                g = g * valid  # MulBackward (valid)
            # SubBackward (y − q: −g), SelectBackward + GatherBackward (into the taken order)
            g_q = torch.zeros_like(q).scatter_add_(-1, index, (-g)[..., None])
            # q = (v + a) − mean_b a: Sub/AddBackward (broadcast dims summed), MeanBackward
            g_v = g_q.sum(-1, keepdim=True)
            g_mean = (-g_q).sum(-1, keepdim=True)
            g_a = g_q + g_mean / num_actions  # (broadcast: the expanded gradient's values)
            grads = self.grads  # written in place, contiguous (as .grad would hold them)
            grads["value.weight"].copy_(torch.bmm(h.mT, g_v).mT)  # BmmBackward
            torch.sum(g_v, 1, out=grads["value.bias"])  # AddBackward (broadcast dims summed)
            grads["advantage.weight"].copy_(torch.bmm(h.mT, g_a).mT)
            torch.sum(g_a, 1, out=grads["advantage.bias"])
            g_x = torch.bmm(g_v, p["value.weight"]) + torch.bmm(g_a, p["advantage.weight"])
            out = h
            for i in range(len(self.plan) - 1, -1, -1):
                weight, bias, relu = self.plan[i]
                # ReluBackward: the gradient where the layer's output is > 0
                g_z = g_x if relu is None else torch.ops.aten.threshold_backward(g_x, out, 0)
                grads[weight].copy_(torch.bmm(xs[i].mT, g_z).mT)
                torch.sum(g_z, 1, out=grads[bias])
                if i > 0:  # the observations need no gradient
                    g_x = torch.bmm(g_z, p[weight])
                    out = xs[i]
        return td, loss_per_agent, [grads[name] for name in p]


# ---------------------------------------------------------------------- the clip
def clip_per_agent(grads: list[torch.Tensor], max_norm: float,
                   flat: torch.Tensor | None = None) -> None:
    """Scale each agent's gradient (all its parameters together) to norm ≤ ``max_norm``
    (``flat``: one tensor the ``grads`` are views of, for the norm over all agents)."""
    # Cheap exit: every agent's norm is at most the norm over all agents; below the
    # threshold (with a margin for rounding) every scale below would be exactly 1. That
    # norm only decides whether to look closer, so its rounding changes no result.
    total = float(torch.linalg.vector_norm(flat) if flat is not None else
                  torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads))))
    if total * (1 + 1e-4) + 1e-6 < max_norm:
        return
    sq = sum(g.reshape(g.shape[0], -1).pow(2).sum(dim=1) for g in grads)  # [K]
    scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
    if bool((scale < 1.0).any()):  # scaling by exactly 1 would change nothing
        torch._foreach_mul_(grads, [scale.reshape(-1, *([1] * (g.dim() - 1)))
                                    for g in grads])
