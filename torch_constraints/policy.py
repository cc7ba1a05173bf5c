"""Learning the null-space policy π from data (constraint-consistent learning, Howard et al.
2009), given a learnt projection Ñ(x).

The paper replays new task policies through the learnt Ã, Ñ but reuses the *true* π; with
π̃ learnt as well, a behaviour is reproduced from recordings alone. π̃ is fitted by

    min_π̃  Σ_n ‖ũ_ns,n − Ñ_n π̃(x_n)‖² + ridge,

which only sees π̃ through Ñ: the part of π̃ in the row space of Ã is not identified by the data,
and the ridge keeps it small (the minimum-norm solution). Two models:

* :class:`RBFPolicy` — ``π̃ = W_πᵀ β(x)`` with normalised RBFs; the objective is linear in
  ``W_π``, so the fit is one batched linear solve (normal equations assembled in chunks);
* :class:`MLPPolicy` — a small tanh network per problem, fitted by ``torch.optim.LBFGS``
  one problem at a time (a shared line search would couple the problems).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ._ops import linear_solve
from .basis import RBFBasis
from .choices import POLICY_MODELS, check_choice

__all__ = ["RBFPolicy", "MLPPolicy", "fit_policy", "POLICY_MODELS"]
_CHUNK = 16384


class RBFPolicy(nn.Module):
    """``π̃(x) = W_πᵀ β(x)``; ``weight (B, M, Q)``."""

    def __init__(self, basis: RBFBasis, weight: Tensor):
        super().__init__()
        self.basis = basis
        self.weight = nn.Parameter(weight)

    def forward(self, X: Tensor) -> Tensor:
        """``π̃ (B, N, Q)`` at ``X (B, N, P)``."""
        return self.basis(X) @ self.weight

    def select(self, idx: Tensor | slice) -> RBFPolicy:
        """The problems ``idx`` of the batch (copies)."""
        return RBFPolicy(self.basis.select(idx), self.weight.detach()[idx].clone())


class MLPPolicy(nn.Module):
    """A ``P → H → H → Q`` tanh network per problem (weights batched, ``(B, ·, ·)``), on inputs
    standardised by the training mean and spread."""

    def __init__(self, params: dict[str, Tensor], mean: Tensor, std: Tensor):
        super().__init__()
        self.w = nn.ParameterDict({k: nn.Parameter(v) for k, v in params.items()})
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)

    @staticmethod
    def init(B: int, P: int, Q: int, hidden: int, seed: int, like: Tensor) -> dict[str, Tensor]:
        g = torch.Generator().manual_seed(seed)

        def rnd(*shape, fan_in):
            return (torch.randn(*shape, generator=g, dtype=like.dtype) / math.sqrt(fan_in)).to(like.device)

        return {
            "W1": rnd(B, P, hidden, fan_in=P),
            "b1": like.new_zeros(B, 1, hidden),
            "W2": rnd(B, hidden, hidden, fan_in=hidden),
            "b2": like.new_zeros(B, 1, hidden),
            "W3": rnd(B, hidden, Q, fan_in=hidden) * 0.1,
            "b3": like.new_zeros(B, 1, Q),
        }

    def forward(self, X: Tensor) -> Tensor:
        """``π~ (B, N, Q)`` at ``X (B, N, P)``."""
        return self.apply_params(X, self.w, self.mean, self.std)

    def select(self, idx: Tensor | slice) -> MLPPolicy:
        """The problems ``idx`` of the batch (copies)."""
        params = {k: v.detach()[idx].clone() for k, v in self.w.items()}
        return MLPPolicy(params, self.mean[idx].clone(), self.std[idx].clone())

    @staticmethod
    def apply_params(X: Tensor, p, mean: Tensor, std: Tensor) -> Tensor:
        h = (X - mean) / std
        h = torch.tanh(h @ p["W1"] + p["b1"])
        h = torch.tanh(h @ p["W2"] + p["b2"])
        return h @ p["W3"] + p["b3"]


def _chunks(N: int):
    for s in range(0, N, _CHUNK):
        yield slice(s, min(N, s + _CHUNK))


def _fit_rbf(X, U_ns, Nproj, basis_size, centres, seed, ridge) -> RBFPolicy:
    B, N, Q = U_ns.shape
    basis = RBFBasis.fit(X, basis_size, centres, seed=seed)
    M = basis.num_basis
    H = U_ns.new_zeros(B, M * Q, M * Q)
    g = U_ns.new_zeros(B, M * Q)
    free = U_ns.new_zeros(B)  # mean diagonal of the normal matrix with N = I
    for sl in _chunks(N):
        beta = basis(X[:, sl])  # (B, n, M)
        free += beta.square().sum((1, 2)) / M
        Nn = Nproj[:, sl]  # (B, n, Q, Q): residual u - N W^T beta, Jacobian rows N_iq beta_m
        J = (Nn[..., :, None, :] * beta[..., None, :, None]).reshape(B, -1, M * Q)
        H += J.transpose(1, 2) @ J
        g += (J * U_ns[:, sl].reshape(B, -1, 1)).sum(1)
    # Ridge relative to the unconstrained (N = I) normal matrix: scale-free, the minimum-norm
    # answer in the unidentified directions, and pi~ -> 0 (not huge) where N~ ~ 0 (a full-rank
    # A~: relative to H itself the weights grow without bound; design notes, "Null-space
    # policy ridge").
    lam = ridge * free.clamp_min(torch.finfo(H.dtype).tiny)
    H = H + lam[:, None, None] * torch.eye(M * Q, dtype=H.dtype, device=H.device)
    W = linear_solve(H, g[..., None])[..., 0].view(B, M, Q)
    return RBFPolicy(basis, W)


def _fit_mlp(X, U_ns, Nproj, hidden, seed, ridge, max_iter) -> MLPPolicy:
    B, N, P = X.shape
    Q = U_ns.shape[-1]
    mean = X.mean(1, keepdim=True)
    std = X.std(1, keepdim=True).clamp_min(1e-12)
    model = MLPPolicy(MLPPolicy.init(B, P, Q, hidden, seed, X), mean, std)
    energy = U_ns.square().sum((-1, -2)).clamp_min(torch.finfo(X.dtype).tiny)  # (B,)
    for b in range(B):
        params = {k: v.detach()[b : b + 1].clone().requires_grad_(True) for k, v in model.w.items()}
        Xb, Ub, Nb = X[b : b + 1], U_ns[b : b + 1], Nproj[b : b + 1]
        opt = torch.optim.LBFGS(
            list(params.values()),
            lr=1.0,
            max_iter=max_iter,
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-10,
            tolerance_change=1e-14,
        )
        mb, sb = model.mean[b : b + 1], model.std[b : b + 1]

        def closure(opt=opt, params=params, mb=mb, sb=sb, Xb=Xb, Ub=Ub, Nb=Nb, e=energy[b]):
            opt.zero_grad()
            pi = MLPPolicy.apply_params(Xb, params, mb, sb)
            r = Ub - torch.einsum("bnij,bnj->bni", Nb, pi)
            loss = r.square().sum() / e + ridge * sum(p.square().sum() for k, p in params.items() if "W" in k)
            loss.backward()
            return loss

        opt.step(closure)
        with torch.no_grad():
            for k, v in params.items():
                model.w[k][b] = v[0]
    return model


def fit_policy(
    X: Tensor,
    U_ns: Tensor,
    Nproj: Tensor,
    kind: str = "rbf",
    basis: int = 16,
    centres: str = "auto",
    ridge: float | None = None,
    hidden: int = 32,
    max_iter: int = 500,
    seed: int = 0,
) -> nn.Module:
    """Fit π̃ to ``U_ns (B, N, Q)`` through the projections ``Nproj (B, N, Q, Q)`` at ``X (B, N, P)``
    (module docstring). ``ridge``: relative to the mean diagonal of the normal matrix for
    ``"rbf"`` (default 1e-6), the weight-decay weight for ``"mlp"`` (default 1e-6)."""
    check_choice("policy", kind, POLICY_MODELS)
    ridge = 1e-6 if ridge is None else float(ridge)
    if not ridge >= 0:
        raise ValueError(f"policy_ridge must be >= 0, got {ridge}")
    with torch.no_grad():
        if kind == "rbf":
            return _fit_rbf(X, U_ns, Nproj, basis, centres, seed, ridge)
    with torch.enable_grad():
        return _fit_mlp(X, U_ns, Nproj, hidden, seed, ridge, max_iter)
