"""The knowledge base's LSTM (paper sec 3.3.2, eq 11-15; Table 1's LSTM rows).

A bidirectional LSTM with peephole connections reads a window of ``l_s = 6`` samples of the
data vector Γ = (P_x, P_y, V_x, V_y, U) (eq 16) in the situation frame and outputs the control
(V_x, V_y) for the step that follows the window's last sample. One cell direction, per step t
(σ the logistic function; the peepholes θ_c are diagonal, as in Graves & Schmidhuber 2005)::

    φ_t = σ(θ_lφ l_t + θ_hφ h_{t−1} + θ_cφ ∘ c_{t−1} + b_φ)          # eq 11, input gate
    f_t = σ(θ_lf l_t + θ_hf h_{t−1} + θ_cf ∘ c_{t−1} + b_f)          # eq 12, forget gate
    c_t = f_t ∘ c_{t−1} + φ_t ∘ tanh(θ_lc l_t + θ_hc h_{t−1} + b_c)  # eq 13, cell
    ϰ_t = σ(θ_lϰ l_t + θ_hϰ h_{t−1} + θ_cϰ ∘ c_t + b_ϰ)              # eq 14, output gate
    h_t = ϰ_t ∘ tanh(c_t)                                           # eq 15

(``torch.nn.LSTM`` has no peepholes, hence the cell is written here.) The forward direction
reads the window in order, the backward one reversed; both run as one batched computation
(weights stacked ``[2, ...]``), and their last hidden vectors (``2 × h_b = 200``) feed a linear
output layer. Inputs and outputs are standardised with statistics of the training data, kept
with the weights.

Training (:func:`train_lstm`): mean squared error, Adam with learning rate Ω = 0.001 dropped by
F_dr = 0.2 every T_dp = 125 epochs, 200 epochs (Table 1; the paper's Fig. 11), shuffled
minibatches drawn from an explicit ``torch.Generator``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import numba
import numpy as np
import torch
from torch import nn

__all__ = ["PeepholeBiLSTM", "train_lstm", "NumpyBiLSTM", "numpy_forward", "single_thread",
           "INPUT_SIZE", "OUTPUT_SIZE"]

INPUT_SIZE = 5  # Γ = (P_x, P_y, V_x, V_y, U), eq 16
OUTPUT_SIZE = 2  # the control (V_x, V_y)


class PeepholeBiLSTM(nn.Module):
    """Bidirectional peephole LSTM (eq 11-15) + a linear output layer.

    Args:
        hidden_units: h_b per direction (Table 1: 100).
        generator: the ``torch.Generator`` the initial weights are drawn from.
    """

    def __init__(self, hidden_units: int = 100, generator: torch.Generator | None = None):
        super().__init__()
        H = self.hidden_units = int(hidden_units)
        bound = 1.0 / math.sqrt(H)

        def uniform(*shape: int) -> nn.Parameter:
            return nn.Parameter(torch.empty(shape).uniform_(-bound, bound, generator=generator))

        # gates in the order (φ input, f forget, c cell, ϰ output); [direction, in, 4H]
        self.weight_input = uniform(2, INPUT_SIZE, 4 * H)  # θ_l·
        self.weight_hidden = uniform(2, H, 4 * H)  # θ_h·
        self.bias = uniform(2, 1, 4 * H)  # b_·
        self.peephole = uniform(2, 1, 3 * H)  # θ_cφ, θ_cf, θ_cϰ (diagonal)
        self.output = nn.Linear(2 * H, OUTPUT_SIZE)
        with torch.no_grad():
            self.output.weight.uniform_(-bound, bound, generator=generator)
            self.output.bias.uniform_(-bound, bound, generator=generator)
        # standardisation of Γ and of the control (set from the training data)
        self.register_buffer("input_mean", torch.zeros(INPUT_SIZE))
        self.register_buffer("input_std", torch.ones(INPUT_SIZE))
        self.register_buffer("output_mean", torch.zeros(OUTPUT_SIZE))
        self.register_buffer("output_std", torch.ones(OUTPUT_SIZE))

    def hidden(self, windows: torch.Tensor) -> torch.Tensor:
        """Last hidden vectors ``[2, B, h_b]`` (forward, backward) of ``[B, l_s, 5]`` inputs."""
        B, T, _ = windows.shape
        H = self.hidden_units
        x = torch.stack([windows, windows.flip(1)])  # [2, B, T, 5]: forward, backward
        # input contributions of every step at once: [2, B, T, 4H]
        xw = torch.baddbmm(self.bias, x.reshape(2, B * T, INPUT_SIZE),
                           self.weight_input).view(2, B, T, 4 * H)
        p_in_forget, p_out = self.peephole[..., :2 * H], self.peephole[..., 2 * H:]
        h = c = windows.new_zeros(2, B, H)
        for t in range(T):
            g = torch.baddbmm(xw[:, :, t], h, self.weight_hidden)  # [2, B, 4H]
            # eq 11-12: input and forget gates, with peepholes on c_{t-1}
            gates = torch.sigmoid(g[..., :2 * H] + p_in_forget * torch.cat([c, c], dim=-1))
            # eq 13: c_t = f ∘ c_{t-1} + φ ∘ tanh(·)
            c = torch.addcmul(gates[..., H:] * c, gates[..., :H], torch.tanh(g[..., 2 * H:3 * H]))
            gate_out = torch.sigmoid(torch.addcmul(g[..., 3 * H:], p_out, c))  # eq 14, on c_t
            h = gate_out * torch.tanh(c)  # eq 15
        return h

    def forward_normalized(self, windows: torch.Tensor) -> torch.Tensor:
        """``[B, l_s, 5]`` standardised windows → ``[B, 2]`` standardised controls."""
        h = self.hidden(windows)
        return self.output(torch.cat([h[0], h[1]], dim=-1))  # [B, 2]

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        """``[B, l_s, 5]`` raw Γ windows (situation frame) → ``[B, 2]`` controls (m/s)."""
        z = (windows - self.input_mean) / self.input_std
        return self.forward_normalized(z) * self.output_std + self.output_mean

    def numpy_weights(self) -> dict[str, np.ndarray]:
        """The weights as float64 numpy arrays, for :class:`NumpyBiLSTM` (take them again
        after training or loading)."""
        with torch.no_grad():
            return {name: t.detach().double().numpy().copy()
                    for name, t in [*self.named_parameters(), *self.named_buffers()]}

    def set_normalization(self, windows: torch.Tensor, targets: torch.Tensor) -> None:
        """Standardisation statistics from training data (std floored at 1e-3)."""
        with torch.no_grad():
            flat = windows.reshape(-1, INPUT_SIZE)
            self.input_mean.copy_(flat.mean(0))
            self.input_std.copy_(flat.std(0, unbiased=False).clamp_min(1e-3))
            self.output_mean.copy_(targets.mean(0))
            self.output_std.copy_(targets.std(0, unbiased=False).clamp_min(1e-3))


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one thread inside the block (restored after). The LSTM's tensors are
    small: OpenMP threads cost more than they bring, and on a busy machine their spin-waits
    make training many times slower (measured: 12 s on one thread vs 68 s on two)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train_lstm(
    model: PeepholeBiLSTM,
    windows: torch.Tensor,
    targets: torch.Tensor,
    generator: torch.Generator,
    epochs: int = 200,
    learning_rate: float = 1e-3,
    drop_period: int = 125,
    drop_factor: float = 0.2,
    batch_size: int = 128,
    optimizer_state: dict | None = None,
) -> tuple[list[float], list[float]]:
    """Fit ``model`` to ``windows [N, l_s, 5] → targets [N, 2]``; returns the mean training
    loss (standardised MSE) and the learning rate of every epoch. ``optimizer_state``, if
    given, receives the final Adam state (kept with the weights as the training state)."""
    model.set_normalization(windows, targets)
    x = (windows - model.input_mean) / model.input_std
    y = (targets - model.output_mean) / model.output_std
    # Table 1: Adam, Ω = 0.001, × F_dr = 0.2 every T_dp = 125 epochs
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)
    schedule = torch.optim.lr_scheduler.StepLR(optimizer, step_size=drop_period,
                                               gamma=drop_factor)
    losses, rates = [], []
    n = x.shape[0]
    model.train()
    with single_thread():
        for _ in range(epochs):
            rates.append(optimizer.param_groups[0]["lr"])
            order = torch.randperm(n, generator=generator)
            total = 0.0
            for start in range(0, n, batch_size):
                idx = order[start:start + batch_size]
                loss = torch.mean((model.forward_normalized(x[idx]) - y[idx]) ** 2)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                total += loss.item() * idx.numel()
            losses.append(total / n)
            schedule.step()
    model.eval()
    if optimizer_state is not None:
        optimizer_state.update(optimizer.state_dict())
    return losses, rates


class NumpyBiLSTM:
    """:meth:`PeepholeBiLSTM.forward` on numpy arrays, for the per-step reload: one compiled
    kernel (numba) runs the whole bidirectional recurrence. A torch call costs a few µs of
    dispatch per operation, and so does a numpy call: for one 6-sample window that overhead
    was most of the time (~100 calls, measured 0.15–0.25 ms; the kernel takes ~0.08 ms). Built
    once from :meth:`PeepholeBiLSTM.numpy_weights` (build it again after training or loading);
    a test checks it agrees with the torch forward.

    float32 like the torch model, summed in a fixed order (no fast-math reassociation), so the
    same weights and window give the same control bit for bit on a given machine.
    """

    def __init__(self, weights: dict[str, np.ndarray]):
        w = {k: np.asarray(v, dtype=np.float32) for k, v in weights.items()}
        self.hidden_units = w["weight_hidden"].shape[1]
        self.weight_input = np.ascontiguousarray(w["weight_input"])  # [2, 5, 4H] θ_l·
        self.weight_hidden = np.ascontiguousarray(w["weight_hidden"])  # [2, H, 4H] θ_h·
        self.bias = np.ascontiguousarray(w["bias"][:, 0])  # [2, 4H] b_·
        self.peephole = np.ascontiguousarray(w["peephole"][:, 0])  # [2, 3H] θ_cφ, θ_cf, θ_cϰ
        self.output_weight = np.ascontiguousarray(w["output.weight"])  # [2, 2H]
        self.output_bias = np.ascontiguousarray(w["output.bias"])  # [2]
        self.input_mean, self.input_scale = w["input_mean"], 1.0 / w["input_std"]
        self.output_mean, self.output_std = w["output_mean"], w["output_std"]

    def __call__(self, windows: np.ndarray) -> np.ndarray:
        """``[n, l_s, 5]`` raw Γ windows (situation frame) → ``[n, 2]`` controls (m/s)."""
        z = ((windows - self.input_mean) * self.input_scale).astype(np.float32)  # [n, T, 5]
        y = _bilstm_forward(z, self.weight_input, self.weight_hidden, self.bias,
                            self.peephole, self.output_weight, self.output_bias)  # [n, 2]
        return (y * self.output_std + self.output_mean).astype(np.float64)


@numba.njit(cache=True, nogil=True)
def _sigmoid(x):  # pragma: no cover - compiled
    return np.float32(1.0) / (np.float32(1.0) + np.exp(-x))


@numba.njit(cache=True, nogil=True)
def _tanh(x):  # pragma: no cover - compiled
    # tanh x = 2 σ(2x) − 1: libm's expf is ~3× faster than its tanhf (measured)
    return np.float32(2.0) * _sigmoid(np.float32(2.0) * x) - np.float32(1.0)


@numba.njit(cache=True, nogil=True)
def _bilstm_forward(z, weight_input, weight_hidden, bias, peephole, output_weight,
                    output_bias):  # pragma: no cover - compiled (tested against torch)
    """Standardised windows ``z [n, T, 5]`` → standardised controls ``[n, 2]`` (eq 11-15 per
    direction, then the output layer on the two last hidden vectors)."""
    n, T, L = z.shape
    H = weight_hidden.shape[1]
    y = np.empty((n, 2), dtype=np.float32)
    g = np.empty(4 * H, dtype=np.float32)  # gate pre-activations (φ, f, c̃, ϰ)
    h = np.empty(H, dtype=np.float32)
    c = np.empty(H, dtype=np.float32)
    for i in range(n):
        for j in range(2):
            y[i, j] = output_bias[j]
        for d in range(2):  # 0: forward, 1: backward (the window reversed)
            h[:] = 0.0
            c[:] = 0.0
            for step in range(T):
                t = step if d == 0 else T - 1 - step
                for m in range(4 * H):
                    g[m] = bias[d, m]
                for k in range(L):  # θ_l· l_t
                    x = z[i, t, k]
                    for m in range(4 * H):
                        g[m] += x * weight_input[d, k, m]
                if step > 0:  # θ_h· h_{t−1} (h_0 = 0)
                    for k in range(H):
                        hk = h[k]
                        for m in range(4 * H):
                            g[m] += hk * weight_hidden[d, k, m]
                for u in range(H):
                    c_prev = c[u]
                    phi = _sigmoid(g[u] + peephole[d, u] * c_prev)  # eq 11
                    f = _sigmoid(g[H + u] + peephole[d, H + u] * c_prev)  # eq 12
                    c_new = f * c_prev + phi * _tanh(g[2 * H + u])  # eq 13
                    out = _sigmoid(g[3 * H + u] + peephole[d, 2 * H + u] * c_new)  # eq 14
                    c[u] = c_new
                    h[u] = out * _tanh(c_new)  # eq 15
            for j in range(2):  # the output layer's share of this direction's h_T
                acc = np.float32(0.0)
                for u in range(H):
                    acc += output_weight[j, d * H + u] * h[u]
                y[i, j] += acc
    return y


def numpy_forward(weights: dict[str, np.ndarray], windows: np.ndarray) -> np.ndarray:
    """One-off :class:`NumpyBiLSTM` forward (build the class once where it runs per step)."""
    return NumpyBiLSTM(weights)(windows)
