"""Scaled conjugate gradient (Moller 1993) as a ``torch.optim.Optimizer``, as MATLAB's trainscg.

M. F. Moller, "A scaled conjugate gradient algorithm for fast supervised learning",
Neural Networks 6(4), 525-533, 1993. The iteration below follows MATLAB's ``trainscg``
(Neural Network Toolbox, the version the paper's R2020a uses) line by line, including its
bookkeeping, which differs from the paper's pseudo-code in two small ways noted below.

MATLAB defaults used: ``sigma = 5e-5`` (finite-difference step for the Hessian-vector
product, divided by ``|p_k|``), ``lambda = 5e-7`` (initial scale parameter). MATLAB's other
trainscg parameters (``epochs = 1000``, ``max_fail = 6``, ``min_grad = 1e-6``, ``goal = 0``)
are stopping rules of the training loop and live in :mod:`planner.training`.

One :meth:`SCG.step` is one MATLAB epoch (one SCG iteration, successful or not):

1. if the previous iteration succeeded: ``sigma_k = sigma / |p|``,
   ``s = (E'(w + sigma_k p) - E'(w)) / sigma_k``, ``delta = p . s``;
2. scale: ``delta += (lambda - lambda_bar) |p|^2``;
3. if ``delta <= 0`` (Hessian not positive definite along p):
   ``lambda_bar = 2 (lambda - delta / |p|^2)``, ``delta = -delta + lambda |p|^2``,
   ``lambda = lambda_bar``;
4. ``mu = -p . E'(w)``, ``alpha = mu / delta``;
5. comparison parameter ``Delta = 2 delta (E(w) - E(w + alpha p)) / mu^2``;
6. if ``Delta >= 0`` (success): ``w += alpha p``, ``lambda_bar = 0``; restart ``p = -E'(w)``
   when ``rem(epoch, n_params) == 0`` (``epoch`` counted from 0 as in trainscg, so the
   first successful step restarts too), otherwise Polak-Ribiere-like
   ``beta = (|g|^2 - g . g_old) / mu``, ``p = -g + beta p``; if ``Delta >= 0.75``,
   ``lambda /= 4``. Otherwise (failure): ``w`` is kept, ``lambda_bar = lambda``;
7. if ``Delta < 0.25`` and ``|p|^2 != 0``: ``lambda += delta (1 - Delta) / |p|^2``.

Two MATLAB details differ from the paper and are kept: step 7 uses the *new* ``|p|^2``
after a successful step, and the restart counter counts failed iterations too. One
guard is added: a non-finite trial loss counts as ``Delta = -1`` (a failure that raises
lambda) instead of MATLAB's NaN comparison, which would repeat the same step forever.

Cost per step: two closure calls after a success (gradient at ``w + sigma_k p`` and
loss + gradient at ``w + alpha p``, the latter reused as the new gradient), one after a
failure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import torch
from torch.optim import Optimizer

__all__ = ["SCG"]


class SCG(Optimizer):
    """Full-batch scaled conjugate gradient; ``step(closure)`` is one trainscg epoch.

    ``closure()`` must zero the gradients, compute the (full-batch) loss, call
    ``loss.backward()`` and return the loss; :meth:`step` calls it with gradients
    enabled. Only one parameter group; parameters may have any shape (they are treated
    as one flat vector of ``n_params`` values). After :meth:`step` the parameters and
    their ``.grad`` are those of the current (accepted) point and the return value is
    its loss.

    State (``self.state[first param]``, also exposed as :attr:`info`): ``epoch``,
    ``successes``, ``failures``, ``lambda_k``, ``lambda_bar``, ``delta``, ``alpha``,
    ``comparison`` (Delta of the last step), ``success`` (of the last step), ``loss``,
    ``grad_norm``.
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict],
        sigma: float = 5e-5,
        lambda_: float = 5e-7,
    ) -> None:
        if not (math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"sigma must be > 0, got {sigma}")
        if not (math.isfinite(lambda_) and lambda_ > 0):
            raise ValueError(f"lambda_ must be > 0, got {lambda_}")
        super().__init__(params, {"sigma": sigma, "lambda_": lambda_})
        if len(self.param_groups) != 1:
            raise ValueError("SCG supports a single parameter group")
        self._params: list[torch.Tensor] = list(self.param_groups[0]["params"])
        self.n_params = sum(p.numel() for p in self._params)

    # -- flat-vector helpers
    def _flat(self) -> torch.Tensor:
        return torch.cat([p.detach().reshape(-1) for p in self._params])

    def _set(self, vec: torch.Tensor) -> None:
        offset = 0
        with torch.no_grad():
            for p in self._params:
                n = p.numel()
                p.copy_(vec[offset:offset + n].view_as(p))
                offset += n

    def _grad(self) -> torch.Tensor:
        return torch.cat([
            (p.grad.detach().reshape(-1) if p.grad is not None
             else torch.zeros(p.numel(), dtype=p.dtype, device=p.device))
            for p in self._params
        ])

    def _set_grad(self, vec: torch.Tensor) -> None:
        offset = 0
        for p in self._params:
            n = p.numel()
            g = vec[offset:offset + n].view_as(p).clone()
            p.grad = g
            offset += n

    def _evaluate(self, closure: Callable[[], torch.Tensor]) -> tuple[float, torch.Tensor]:
        with torch.enable_grad():
            loss = closure()
        return float(loss.detach()), self._grad()

    @property
    def info(self) -> dict[str, float | int | bool]:
        """Scalar bookkeeping of the last step (empty before the first)."""
        st = self.state[self._params[0]]
        keys = ("epoch", "successes", "failures", "lambda_k", "lambda_bar", "delta", "alpha",
                "comparison", "success", "loss", "grad_norm")
        return {key: st[key] for key in keys if key in st}

    @torch.no_grad()
    def step(self, closure: Callable[[], torch.Tensor]) -> torch.Tensor:  # type: ignore[override]
        """One SCG iteration; returns the loss at the (possibly unchanged) parameters."""
        if closure is None:
            raise ValueError("SCG.step needs a closure returning the full-batch loss")
        group = self.param_groups[0]
        sigma, lambda0 = group["sigma"], group["lambda_"]
        st = self.state[self._params[0]]
        if "epoch" not in st:
            loss, g = self._evaluate(closure)
            d = -g
            st.update(epoch=0, successes=0, failures=0, success=True, lambda_k=lambda0,
                      lambda_bar=0.0, delta=0.0, alpha=0.0, comparison=float("nan"),
                      loss=loss, g=g, d=d, nrmsqr=float(d @ d),
                      grad_norm=float(torch.linalg.vector_norm(g)))
        w = self._flat()
        g, d, nrmsqr = st["g"], st["d"], st["nrmsqr"]
        loss = st["loss"]
        lam_k, lam_b, delta = st["lambda_k"], st["lambda_bar"], st["delta"]
        if nrmsqr == 0.0 or not math.isfinite(nrmsqr):
            # Zero gradient (or a broken state): nothing to do, as MATLAB's min_grad stop.
            st["epoch"] += 1
            return torch.tensor(loss, dtype=w.dtype)

        # 1. second-order information along d
        if st["success"]:
            sigma_k = sigma / math.sqrt(nrmsqr)
            self._set(w + sigma_k * d)
            _, g_tmp = self._evaluate(closure)
            s = (g_tmp - g) / sigma_k
            delta = float(d @ s)
        # 2. scale delta
        delta = delta + (lam_k - lam_b) * nrmsqr
        # 3. make the Hessian positive definite along d
        if delta <= 0:
            lam_b = 2.0 * (lam_k - delta / nrmsqr)
            delta = -delta + lam_k * nrmsqr
            lam_k = lam_b
        # 4. step size
        mu = float(-(d @ g))
        alpha = mu / delta
        # 5. comparison parameter
        w_new = w + alpha * d
        self._set(w_new)
        loss_new, g_new = self._evaluate(closure)
        if math.isfinite(loss_new) and mu != 0.0:
            cmp = 2.0 * delta * (loss - loss_new) / (mu * mu)
        else:
            cmp = -1.0
        if not math.isfinite(cmp):
            cmp = -1.0
        # 6. accept or reject
        if cmp >= 0:
            g_old = g
            g = g_new
            loss = loss_new
            lam_b = 0.0
            success = True
            if st["epoch"] % self.n_params == 0:
                d = -g
            else:
                beta = float(g @ g - g @ g_old) / mu
                d = -g + beta * d
            nrmsqr = float(d @ d)
            if cmp >= 0.75:
                lam_k = 0.25 * lam_k
            st["successes"] += 1
        else:
            self._set(w)
            lam_b = lam_k
            success = False
            st["failures"] += 1
        # 7. raise the scale parameter on a poor quadratic fit
        if cmp < 0.25 and nrmsqr != 0.0:
            lam_k = lam_k + delta * (1.0 - cmp) / nrmsqr
        self._set_grad(g)
        st.update(epoch=st["epoch"] + 1, success=success, lambda_k=lam_k, lambda_bar=lam_b,
                  delta=delta, alpha=alpha, comparison=cmp, loss=loss, g=g, d=d,
                  nrmsqr=nrmsqr, grad_norm=float(torch.linalg.vector_norm(g)))
        return torch.tensor(loss, dtype=w.dtype)
