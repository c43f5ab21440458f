"""Null-space-based behavioral control: fusion of an ordered task stack (paper eq 7-8).

The composite velocity of a stack of elementary tasks, highest priority first, is

    v_d = v_1 + N_1 v_2 + N_{12} v_3 + ...                                    (eq 7)

where ``v_k = J_k⁺ σ_k`` is task k's own reference velocity (eq 18, 20, 22) and ``N_{1..k}`` is
the projector onto the null space of the *augmented* Jacobian ``[J_1; ...; J_k]`` (eq 8). It is
built recursively, exactly:

    N_{1..k} = N_{1..k-1} − (J_k N_{1..k-1})⁺ (J_k N_{1..k-1})

Every array has leading batch axes (``[worlds, robots, ...]``); the only Python loop is over the
stack's depth. An inactive task is a zero Jacobian row: it adds nothing and removes nothing.
Near a singularity the pseudo-inverse and the projector are damped (singular values below
``eps`` are shrunk smoothly to zero), so the output is continuous; away from it both are exact.

This module is the *reference* formula: readable, general (any stack depth, any task
dimension) and used by the tests. The env's step runs the compiled kernel
:func:`hmrcs_marl._kernels.fuse_rows_then_2d` (a stack of 1-D obstacle rows, then one 2-D
task), which ``tests/core/test_kernels.py`` checks bit for bit against :func:`fuse_planar` here
(through :func:`hmrcs_marl.reference.fuse_rows_then_2d`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["damped_pinv", "row_space_projector", "task_velocity", "fuse", "fuse_planar"]

#: Singular values at or above this are treated exactly.
EPS = 1e-3
#: Damping factor applied below EPS.
DAMPING = 1e-2
#: Relative numerical-rank tolerance on s² (eigenvalues of JᵀJ).
RANK_TOL = 1e-12


def _weights(
    eigvals: np.ndarray, eps: float, damping: float, largest: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For eigenvalues s² of JᵀJ: pseudo-inverse weights 1/s² and projector weights (0..1).

    Eigenvalues below ``RANK_TOL·largest`` are numerical zeros (rank deficiency, as numpy's
    ``pinv`` rcond) and get weight 0 exactly; between that and ``eps²`` they are damped.
    """
    s2 = np.maximum(eigvals, 0.0)
    lam2 = (damping * damping) * np.maximum(1.0 - s2 * (1.0 / (eps * eps)), 0.0)  # 0 if s ≥ eps
    inv = 1.0 / (s2 + lam2)  # damped 1/s² (λ² > 0 wherever s² = 0, so never 1/0)
    inv *= s2 > RANK_TOL * largest  # numerical zeros: exactly rank deficient (weight 0)
    return inv, s2 * inv  # projector weight s²/(s²+λ²): 1 when exact, → 0 at a singularity


def _planar_function(a: np.ndarray, b: np.ndarray, c: np.ndarray, which: int, eps: float,
                     damping: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``f(G)`` for symmetric PSD 2×2 ``G = [[a, b], [b, c]]`` given by its components: the
    components ``(f₀₀, f₀₁, f₁₁)`` of the damped inverse (``which`` = 0) or of the damped
    row-space projector (``which`` = 1), see :func:`_gram_function`.

    Closed form, without eigenvectors: with eigenvalues lo ≤ hi,
    ``f(G) = f(lo) I + (f(hi) − f(lo)) (G − lo I)/(hi − lo)``.
    """
    half_tr = 0.5 * (a + c)
    disc = np.sqrt(0.25 * (a - c) ** 2 + b * b)
    lo, hi = half_tr - disc, half_tr + disc  # eigenvalues lo ≤ hi
    f_lo = _weights(lo, eps, damping, hi)[which]
    f_hi = _weights(hi, eps, damping, hi)[which]
    gap = 2.0 * disc  # hi − lo
    k = (f_hi - f_lo) / np.maximum(gap, 1e-300)  # 0 when lo = hi (then f(G) = f(lo) I)
    return f_lo + k * (a - lo), k * b, f_lo + k * (c - lo)


def _gram_function(g: np.ndarray, which: int, eps: float, damping: float) -> np.ndarray:
    """``V diag(f(λ)) Vᵀ`` for symmetric PSD ``g`` ``[..., n, n]``: ``which`` = 0 gives the damped
    inverse (f = 1/λ), 1 the damped row-space projector (f = λ/(λ+δ²)).

    For the planar case (n = 2) this is closed form (:func:`_planar_function`).
    """
    n = g.shape[-1]
    if n != 2:
        vals, vecs = np.linalg.eigh(g)
        f = _weights(vals, eps, damping, vals[..., -1:])[which]
        return (vecs * f[..., None, :]) @ np.swapaxes(vecs, -1, -2)
    f00, f01, f11 = _planar_function(g[..., 0, 0], g[..., 0, 1], g[..., 1, 1], which, eps,
                                     damping)
    out = np.empty(g.shape)
    out[..., 0, 0], out[..., 1, 1] = f00, f11
    out[..., 0, 1] = out[..., 1, 0] = f01
    return out


def damped_pinv(jac: np.ndarray, eps: float = EPS, damping: float = DAMPING) -> np.ndarray:
    """Pseudo-inverse ``J⁺ = (JᵀJ)⁺Jᵀ`` of ``[..., m, n]`` Jacobians, damped near singularity."""
    jt = np.swapaxes(jac, -1, -2)
    return _gram_function(jt @ jac, 0, eps, damping) @ jt


def row_space_projector(m: np.ndarray, eps: float = EPS, damping: float = DAMPING) -> np.ndarray:
    """Projector ``M⁺M`` onto the row space of ``[..., m, n]`` matrices (damped near singular)."""
    return _gram_function(np.swapaxes(m, -1, -2) @ m, 1, eps, damping)


def task_velocity(jac: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """A task's own reference velocity ``v = J⁺ σ`` ([..., m, n], [..., m] → [..., n])."""
    return (damped_pinv(jac) @ sigma[..., None])[..., 0]


def fuse(jacobians: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """Composite velocity of an ordered stack (eq 7), exact null-space projection (eq 8).

    Args:
        jacobians: ``[..., L, m, n]`` task Jacobians, highest priority first (zero rows = inactive).
        velocities: ``[..., L, n]`` each task's own reference velocity ``v_k = J_k⁺ σ_k``.

    Returns:
        ``[..., n]`` the composite reference velocity ``v_d``.
    """
    *batch, depth, m, n = jacobians.shape
    if n == 2:  # planar: on components (see fuse_planar)
        jx, jy = jacobians[..., 0], jacobians[..., 1]  # [..., L, m]
        gram = ((jx * jx).sum(-1), (jx * jy).sum(-1), (jy * jy).sum(-1))  # JₖᵀJₖ, [..., L]
        vx, vy = fuse_planar(gram, (velocities[..., 0], velocities[..., 1]))
        return np.stack([vx, vy], axis=-1)
    # slots whose rows are zero in every batch element add nothing and remove nothing: skip them
    active = np.flatnonzero(jacobians.reshape(-1, depth, m * n).any(axis=(0, 2)))
    gram = np.swapaxes(jacobians, -1, -2) @ jacobians  # JₖᵀJₖ of every slot, [..., L, n, n]
    v = np.zeros((*batch, n))
    null_proj = None  # N_{1..k}; None = identity (nothing above yet)
    for i, k in enumerate(active):
        if null_proj is None:
            v = v + velocities[..., k, :]
        else:
            v += (null_proj @ velocities[..., k, :, None])[..., 0]  # v += N_{1..k-1} v_k
        if i + 1 == len(active):
            break
        g = gram[..., k, :, :]
        if null_proj is not None:  # (J_k N)ᵀ(J_k N) = N J_kᵀJ_k N, N symmetric
            g = null_proj @ g @ null_proj
        proj = row_space_projector_from_gram(g)
        null_proj = (np.eye(n) - proj) if null_proj is None else (null_proj - proj)  # N_{1..k}
        if not null_proj.any():  # no null space left anywhere: lower tasks get nothing
            break
    return v


def fuse_planar(
    gram: tuple[np.ndarray, np.ndarray, np.ndarray], velocities: tuple[np.ndarray, np.ndarray],
    eps: float = EPS, damping: float = DAMPING,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fuse` for planar tasks (n = 2), on component arrays.

    Args:
        gram: ``(a, b, c)``, each ``[..., L]``: every task's ``JₖᵀJₖ = [[a, b], [b, c]]``,
            highest priority first (all zero = inactive).
        velocities: ``(vx, vy)``, each ``[..., L]``: every task's own velocity ``v_k = J_k⁺ σ_k``.

    Returns:
        ``(vx, vy)`` ``[...]``: the composite reference velocity ``v_d`` (eq 7). The null-space
        projector ``N = [[n00, n01], [n01, n11]]`` of eq 8 stays symmetric exactly.
    """
    a, b, c = gram
    vx, vy = velocities
    depth = a.shape[-1]
    # slots zero in every batch element add nothing and remove nothing: skip them
    active = [k for k in range(depth)
              if a[..., k].any() or b[..., k].any() or c[..., k].any()]
    out_x, out_y = np.zeros(a.shape[:-1]), np.zeros(a.shape[:-1])
    n00 = n01 = n11 = None  # N_{1..k}; None = identity (nothing above yet)
    for i, k in enumerate(active):
        wx, wy = vx[..., k], vy[..., k]
        if n00 is None:
            out_x, out_y = out_x + wx, out_y + wy
        else:  # v += N_{1..k-1} v_k
            out_x += n00 * wx + n01 * wy
            out_y += n01 * wx + n11 * wy
        if i + 1 == len(active):
            break
        ga, gb, gc = a[..., k], b[..., k], c[..., k]
        if n00 is not None:  # (J_k N)ᵀ(J_k N) = N J_kᵀJ_k N, N symmetric
            t00, t01 = n00 * ga + n01 * gb, n00 * gb + n01 * gc  # T = N G
            t10, t11 = n01 * ga + n11 * gb, n01 * gb + n11 * gc
            ga, gb, gc = t00 * n00 + t01 * n01, t00 * n01 + t01 * n11, t10 * n01 + t11 * n11
        p00, p01, p11 = _planar_function(ga, gb, gc, 1, eps, damping)  # row-space projector
        if n00 is None:  # N_{1..k} = N_{1..k-1} − (J_k N)⁺(J_k N)
            n00, n01, n11 = 1.0 - p00, -p01, 1.0 - p11
        else:
            n00, n01, n11 = n00 - p00, n01 - p01, n11 - p11
        if not (n00.any() or n01.any() or n11.any()):  # no null space left anywhere
            break
    return out_x, out_y


def row_space_projector_from_gram(g: np.ndarray, eps: float = EPS,
                                  damping: float = DAMPING) -> np.ndarray:
    """``M⁺M`` from the Gram matrix ``g = MᵀM`` ``[..., n, n]``."""
    return _gram_function(g, 1, eps, damping)
