"""Algorithm 2 under the joint method: state-dependent rows and the rank by held-out eq. (10).

For rows ``A(x)`` of rank ``k`` (eq. 13 angles on RBFs) and ``u_ns = W^T beta(x)``, eq. (10)
is ``sum_n ||N(x_n) u_n - u_ns(x_n)||^2`` (``N`` an orthogonal projector, ``A``'s rows its
complement); its minimum over ``W`` is the residual of the regression of ``N u`` on ``beta``.
Held out (leave-one-out, or leave-one-group-out for trajectories) that residual is small only
where ``N u`` is a function of the state, i.e. where ``N`` removes every task motion, which
differs between observations at one state; null-space motion a smooth ``N`` passes on is
predictable whatever ``u_ns`` is. So the rows are fitted by minimising the held-out share
``E_k = sum ||R(N u)||^2 / sum ||u||^2`` over the row weights (``torch.optim.LBFGS``, ``u_ns``
eliminated), and the rank is read as Algorithm 1's subsets
(:func:`~torch_constraints.learn.subsets.read_shares`): the first ``k`` whose share drops by
``DROP``. ``u_ns`` is then the least-squares fit of ``N u``, eq. (10)'s minimiser.

Why: step 1's ``u_ns`` is not determined by eq. (6) for a null space of two or more dimensions,
and where the task motion is small eq. (6) prefers ``u_ns = u``; rows fitted on it by eq. (8)
then take the wrong rank or follow its error (design notes, "State-dependent rows by held-out
eq. (10)"). Rotating a row by ``delta(x)`` changes ``N u`` by a smooth field (predictable, so
free) plus ``delta`` times the task motion: the fit is as sharp as the task motion is large
against the regression's own held-out error.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .._cancel import checkpoint
from ..basis import RBFBasis
from ..spherical import append_row, unit_to_angles
from .constant import TASK_MIN
from .predict import GRID_SIZES, KMEANS_SIZES, candidate_bases, padded_groups
from .refine import hat_basis, lstsq_weights
from .subsets import read_shares

__all__ = ["HeldOutFit", "HeldOutRows", "HeldOutResiduals", "HELDOUT_WIDTHS"]

#: RBF width factors of the held-out regressions (times the mean distance between centres)
HELDOUT_WIDTHS = (0.5, 0.7, 1.0, 1.4, 2.0)
#: local starts of new rows: at most this many anchor points, the kernel width the distance to
#: the ``LOCAL_NEIGHBOURS``-th nearest point
LOCAL_ANCHORS, LOCAL_NEIGHBOURS = 2000, 8
#: state-dependent rows replace a constant closed form only where they leave at most this share
#: of what its rows leave
STATE_RATIO = 0.01
#: LBFGS iterations of the screen from the constant rows (a fit that does not reach
#: ``sqrt(STATE_RATIO)`` of their share in these is not pursued)
SCREEN_ITER = 15


class HeldOutResiduals:
    """The held-out residuals of the least-squares fit of ``Y (N, Q)`` on ``beta (N, M)`` (one
    problem), as a linear map built once: ``r_n / (1 - h_nn)`` (leave-one-out) or, with
    ``groups``, ``(I - H_gg)^+ r_g`` per group (``H_gg`` the group's block of the hat matrix;
    leave-one-group-out;
    :func:`~torch_constraints.learn.predict.loo_residuals` computes the same per call).
    Differentiable in ``Y``."""

    def __init__(self, beta: Tensor, groups: Tensor | None):
        N, M = beta.shape
        self.Ub = torch.linalg.qr(beta)[0]
        self.N = N
        if groups is None:
            self.inv = 1 / (1 - self.Ub.square().sum(-1)).clamp_min(1e-12)
            self.idx = None
            return
        # groups padded to one length with index N (a zero row appended to r)
        idx, pos = padded_groups(groups.to(beta.device), beta.device)
        n = idx.shape[1]
        Ubp = torch.cat([self.Ub, self.Ub.new_zeros(1, M)])[idx]  # (G, n, M)
        # (I - H_gg)^+, the group's n x n block of the hat matrix: the same map as
        # I + Ub_g (I - Ub_g^T Ub_g)^+ Ub_g^T where invertible, and groups are small next to M
        eye = torch.eye(n, dtype=beta.dtype, device=beta.device)
        self.T = torch.linalg.pinv(eye - Ubp @ Ubp.transpose(1, 2), hermitian=True)  # (G, n, n)
        self.idx, self.valid = idx, pos

    def __call__(self, Y: Tensor) -> Tensor:
        r = Y - self.Ub @ (self.Ub.transpose(0, 1) @ Y)
        if self.idx is None:
            return r * self.inv[:, None]
        rp = torch.cat([r, r.new_zeros(1, r.shape[1])])
        Rg = self.T @ rp[self.idx]  # (G, n, Q)
        return r.new_zeros(r.shape).index_copy(0, self.idx[self.valid], Rg[self.valid])


@dataclass
class HeldOutFit:
    """The held-out reading of ``B`` problems.

    Attributes:
        rank, clear: ``(B,)``: the rank read and whether the reading is clear.
        E: ``(B, S_max + 1)`` held-out shares per rank (NaN where not computed: the reading
            stops at the first clear drop).
        weights: ``(B, M_c, Q - 1)`` row weights, ``rank`` of them per problem (the rest zero).
        ns: per problem ``(basis, W)`` of ``u_ns`` (normalised units), ``None`` where the
            reading is not clear.
        tried: ``(B,)`` the problems read (``clear`` is False for the others).
        varies: ``(B,)`` the rows at the rank read leave at most :data:`STATE_RATIO` of the
            share that constant rows along the closed form's directions leave: the constraint
            varies with the state.
    """

    rank: Tensor
    clear: Tensor
    E: Tensor
    weights: list[Tensor]
    ns: list[tuple[RBFBasis, Tensor] | None]
    tried: Tensor
    varies: Tensor
    constant_share: Tensor


@dataclass(frozen=True)
class HeldOutRows:
    """Reads the rank and fits state-dependent rows of Algorithm 2 by held-out eq. (10)
    (module docstring). Options: ``centres`` and ``seed`` as step 1's, ``max_iter`` the LBFGS
    iterations of each rank's fit."""

    centres: str = "auto"
    seed: int = 0
    max_iter: int = 100

    def fit(
        self,
        X: Tensor,
        Un: Tensor,
        row_basis: RBFBasis,
        start: list[Tensor],
        start_rank: Tensor,
        constant_rows: Tensor,
        groups: Tensor | None,
        S_max: int,
        todo: Tensor,
        force: Tensor,
        fixed: Tensor,
        sub: Tensor | None = None,
    ) -> HeldOutFit:
        """Read the problems ``todo (B,)`` of ``X (B, N, P)``, ``Un (B, N, Q)`` (normalised)
        where step 1's ``u_ns`` is in doubt: the start's null space has two or more dimensions,
        or the task motion is small (``E_0 < TASK_MIN``), or ``force (B,)``. Where
        ``fixed (B,)`` is positive only that rank is fitted (and taken as read); elsewhere ranks
        ``1 .. start_rank + 1`` are read (stopping at the first clear drop).

        Row weights ``(B, M_c, Q - 1)`` on ``row_basis`` start from ``start`` (the first
        ``start_rank`` of them per problem, e.g. the paper's rows), then from the constant
        directions ``constant_rows (B, Q, Q)`` (most unpredictable first: the closed form's).
        With ``sub`` (point indices, :func:`~torch_constraints.learn.splits.selection_points`)
        the reading runs on those points only, ``u_ns`` included."""
        if sub is not None:
            X, Un = X[:, sub], Un[:, sub]
            groups = None if groups is None else groups[sub.cpu()]
        B, N, Q = Un.shape
        M_c = row_basis.num_basis
        E = Un.new_full((B, S_max + 1), math.nan)
        rank = torch.zeros(B, dtype=torch.long, device=Un.device)
        clear = torch.zeros(B, dtype=torch.bool, device=Un.device)
        weights = [Un.new_zeros(B, M_c, Q - 1) for _ in range(S_max)]
        ns: list = [None] * B
        tried = torch.zeros(B, dtype=torch.bool, device=Un.device)
        Ec = Un.new_full((B, S_max + 1), math.nan)  # E of the constant directions, unpolished
        for b in todo.nonzero().squeeze(1).tolist():
            # one problem's features alone: a batched evaluation may round differently
            beta_c = row_basis.select(slice(b, b + 1))(X[b : b + 1])[0]
            r = _Problem(self, X[b], Un[b], beta_c, groups)
            given = [start[s][b] for s in range(int(start_rank[b]))]
            const = [_constant_angles(constant_rows[b, s], M_c) for s in range(Q)]
            Eb, Wb = [r.share0()], [[]]
            if not (int(start_rank[b]) <= Q - 2 or Eb[0] < TASK_MIN or bool(force[b])):
                continue  # eq. (6) determines u_ns here: a one-dimensional null space, a large task
            tried[b] = True
            # up to one row more than the start: the reading confirms or corrects its rank
            top = min(S_max, int(start_rank[b]) + 1)
            ranks = [int(fixed[b])] if int(fixed[b]) > 0 else range(1, top + 1)
            for k in ranks:
                checkpoint()
                if int(fixed[b]) <= 0 and bool(read_shares(torch.tensor([Eb], dtype=Un.dtype), Q, Q)[1][0]):
                    break  # clear: a higher rank cannot change the reading
                if k < Q:
                    Ec[b, k] = r.share_at(const[:k])
                    if int(fixed[b]) > 0:  # against a closed form: a short screen first
                        e, W = r.polish(const[:k], SCREEN_ITER)
                        if not e <= math.sqrt(STATE_RATIO) * float(Ec[b, k]):
                            Eb += [math.nan] * (k - len(Eb)) + [e]
                            Wb += [[]] * (k - len(Wb)) + [W]
                            continue
                    # local directions; the given rows, then constant (or local) directions
                    local = r.local_starts
                    tries = [local[:k], const[:k]]
                    if given:
                        tries += [(given + local)[:k], (given + const)[:k]]
                    e, W = min((r.polish(t) for t in tries), key=lambda ew: ew[0])
                else:  # all Q rows: N = 0, nothing is left to predict
                    e, W = 0.0, Wb[-1]
                Eb += [math.nan] * (k - len(Eb)) + [e]
                Wb += [[]] * (k - len(Wb)) + [W]
            if int(fixed[b]) > 0:
                kk, ok = torch.tensor([int(fixed[b])]), torch.tensor([True])
            else:
                kk, ok = read_shares(torch.tensor([Eb], dtype=Un.dtype), Q, Q)
            E[b, : len(Eb)] = torch.tensor(Eb, dtype=Un.dtype)
            rank[b], clear[b] = kk[0], ok[0]
            if bool(ok[0]):
                for s, w in enumerate(Wb[int(kk[0])][: min(int(kk[0]), Q - 1)]):
                    weights[s][b] = w
                ns[b] = r.null_space(Wb[int(kk[0])], int(kk[0]))
        Ec[:, 0] = E[:, 0]
        at = rank[:, None].clamp_max(S_max)
        varies = E.gather(1, at)[:, 0] <= STATE_RATIO * Ec.gather(1, at)[:, 0]
        return HeldOutFit(rank, clear, E, weights, ns, tried, varies & (rank > 0), Ec)


def _constant_angles(v: Tensor, M: int) -> Tensor:
    """The weights ``(M, Q - 1)`` of a constant unit row ``v`` (the normalised basis sums to one)."""
    return unit_to_angles(v)[None].expand(M, -1).clone()


class _Problem:
    """One problem's held-out regressions: the candidate bases and their residual maps."""

    def __init__(self, opts: HeldOutRows, X: Tensor, Un: Tensor, beta_c: Tensor, groups):
        N, Q = Un.shape
        P = X.shape[-1]
        sizes = tuple(m for m in (GRID_SIZES if P <= 2 else KMEANS_SIZES) if m <= max(1, N // 3))
        sizes = sizes or (max(1, min(N // 3, 16)),)
        self.cands = [
            (cand, HeldOutResiduals(beta[0], groups))
            for cand, beta in candidate_bases(X[None], sizes, opts.centres, opts.seed, HELDOUT_WIDTHS)
        ]  # built once: every fit of the problem chooses among them
        self.X, self.Un, self.beta_c, self.opts = X, Un, beta_c, opts
        self.total = Un.square().sum().clamp_min(torch.finfo(Un.dtype).tiny)

    def projected(self, weights: list[Tensor]) -> Tensor:
        """``N(x) u`` for the rows of ``weights``."""
        rows = self.Un.new_zeros(1, self.Un.shape[0], 0, self.Un.shape[1])
        for W in weights:
            rows = append_row(rows, (self.beta_c @ W)[None])
        A = rows[0]  # (N, k, Q)
        return self.Un - (A.transpose(1, 2) @ (A @ self.Un[..., None]))[..., 0]

    @functools.cached_property
    def local_starts(self) -> list[Tensor]:
        """Row weights ``Q x (M, Q - 1)`` from local spectra: at each anchor point, the
        eigenvectors (ascending) of the kernel-weighted covariance of the *predicted* motion
        ``F = u - R`` (``R`` the held-out residuals): the directions the state-predictable
        motion avoids near it, which a task row is. Kernel: Gaussian in states standardised per
        column, its width the distance to the :data:`LOCAL_NEIGHBOURS`-th nearest point; the
        angles fitted on the row basis."""
        with torch.no_grad():
            F = self.Un - self.cands[self.best(self.Un)][1](self.Un)  # (N, Q)
            Z = self.X / self.X.std(0).clamp_min(torch.finfo(self.X.dtype).tiny)
            N = Z.shape[0]
            gen = torch.Generator().manual_seed(self.opts.seed)
            anchors = None
            if N > LOCAL_ANCHORS:
                anchors = torch.randperm(N, generator=gen)[:LOCAL_ANCHORS].to(Z.device)
            Za = Z if anchors is None else Z[anchors]
            d2 = torch.cdist(Za, Z).square()  # (n_a, N)
            h2 = d2.kthvalue(min(LOCAL_NEIGHBOURS, N), dim=1).values.clamp_min(torch.finfo(Z.dtype).tiny)
            K = torch.exp(-0.5 * d2 / h2[:, None])
            V = torch.linalg.eigh(torch.einsum("an,nq,nr->aqr", K, F, F))[1]  # (n_a, Q, Q)
            # one sign per direction s: that of its principal axis over the anchors (angles of
            # vectors with mixed signs would average to nothing)
            axis = torch.linalg.eigh(torch.einsum("aqs,ars->sqr", V, V))[1][..., -1]  # (Q, Q)
            sign = torch.sign((V * axis.transpose(0, 1)[None]).sum(1, keepdim=True))
            V = V * torch.where(sign == 0, 1.0, sign)
            beta = self.beta_c if anchors is None else self.beta_c[anchors]
            theta = torch.stack([unit_to_angles(V[:, :, s]) for s in range(V.shape[-1])])
            # gelsd (SVD): the CPU default gelsy gives different bits from call to call
            driver = "gelsd" if beta.device.type == "cpu" else None
            W = torch.linalg.lstsq(beta.expand(len(theta), -1, -1), theta, driver=driver).solution
        return list(W)

    def share_at(self, weights: list[Tensor]) -> float:
        """The held-out share of ``N u`` for the rows ``weights`` (the best basis)."""
        with torch.no_grad():
            Y = self.projected(weights)
            return float(self.share(Y, self.best(Y)))

    def share(self, Y: Tensor, c: int) -> Tensor:
        return self.cands[c][1](Y).square().sum() / self.total

    def best(self, Y: Tensor) -> int:
        with torch.no_grad():
            s = torch.stack([self.share(Y, c) for c in range(len(self.cands))])
        return int(torch.nan_to_num(s, nan=math.inf).argmin())

    def share0(self) -> float:
        return float(self.share(self.Un, self.best(self.Un)))

    def polish(self, starts: list[Tensor], max_iter: int | None = None) -> tuple[float, list[Tensor]]:
        """The least held-out share at rank ``len(starts)`` from ``starts``, and its weights
        (the basis of the held-out regression: the best at the start)."""
        params = [torch.nn.Parameter(w.detach().clone().contiguous()) for w in starts]
        with torch.no_grad():
            c = self.best(self.projected(params))
        opt = torch.optim.LBFGS(
            params,
            lr=1,
            max_iter=max_iter or self.opts.max_iter,
            tolerance_grad=1e-12,
            tolerance_change=1e-15,
            history_size=20,
            line_search_fn="strong_wolfe",
        )

        def closure():
            opt.zero_grad()
            f = self.share(self.projected(params), c)
            f.backward()
            return f

        with torch.enable_grad():
            opt.step(closure)
        with torch.no_grad():
            W = [p.detach() for p in params]
        return self.share_at(W), W

    def null_space(self, weights: list[Tensor], k: int) -> tuple[RBFBasis, Tensor]:
        """``u_ns``'s basis (the best held-out regression of ``N u``) and least-squares weights."""
        with torch.no_grad():
            Q = self.Un.shape[1]
            Y = self.projected(weights[: min(k, Q - 1)]) if k < Q else 0 * self.Un
            cand = self.cands[self.best(Y)][0]
            W = lstsq_weights(hat_basis(cand(self.X[None])), Y[None])
        return cand, W
