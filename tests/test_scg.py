"""Scaled conjugate gradient (planner.scg): known minima, bookkeeping, a tiny network."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from planner.scg import SCG


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny problems: a second torch thread only adds contention with a busy core."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _quadratic(n: int, cond: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    eig = np.geomspace(1.0, cond, n)
    return (q * eig) @ q.T, rng.normal(size=n)


@pytest.mark.parametrize("n, cond", [(2, 10.0), (20, 100.0), (50, 1e3)])
def test_quadratic_minimum(n: int, cond: float) -> None:
    """f(x) = 0.5 x^T A x - b^T x, SPD A: SCG reaches x* = A^-1 b to 1e-8.

    f is evaluated as f(x) - f(x*) = 0.5 (Ax - b)^T A^-1 (Ax - b), the same function up
    to a constant: near x* the raw form's loss changes (~|x - x*|^2) drop below float64
    resolution of f itself and SCG's comparison parameter Delta turns to noise (see
    test_quadratic_raw_form for what the raw form reaches).
    """
    a_np, b_np = _quadratic(n, cond, seed=n)
    a, b = torch.as_tensor(a_np), torch.as_tensor(b_np)
    a_inv = torch.as_tensor(np.linalg.inv(a_np))
    x = torch.zeros(n, dtype=torch.float64, requires_grad=True)
    opt = SCG([x])

    def closure() -> torch.Tensor:
        opt.zero_grad()
        r = a @ x - b
        loss = 0.5 * r @ a_inv @ r
        loss.backward()
        return loss

    for _ in range(10 * n):
        opt.step(closure)
        if opt.info["grad_norm"] < 1e-13:
            break
    x_star = np.linalg.solve(a_np, b_np)
    assert np.max(np.abs(x.detach().numpy() - x_star)) < 1e-8


def test_quadratic_raw_form() -> None:
    """The raw 0.5 x^T A x - b^T x (n = 20, cond 100) still gets x* to 1e-6."""
    a_np, b_np = _quadratic(20, 100.0, seed=20)
    a, b = torch.as_tensor(a_np), torch.as_tensor(b_np)
    x = torch.zeros(20, dtype=torch.float64, requires_grad=True)
    opt = SCG([x])

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = 0.5 * x @ a @ x - b @ x
        loss.backward()
        return loss

    for _ in range(200):
        opt.step(closure)
    assert np.max(np.abs(x.detach().numpy() - np.linalg.solve(a_np, b_np))) < 1e-6


def test_rosenbrock_and_failed_steps_keep_parameters() -> None:
    """Non-convex start: the lambda logic must reject bad steps without moving."""
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    opt = SCG([x])

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
        loss.backward()
        return loss

    prev_loss = float(closure().detach())
    failures = 0
    for _ in range(500):
        before = x.detach().clone()
        loss = float(opt.step(closure))
        info = opt.info
        if info["success"]:
            assert loss <= prev_loss  # Delta >= 0 means the loss did not rise
        else:
            failures += 1
            assert torch.equal(x.detach(), before)
            assert loss == prev_loss
        prev_loss = loss
        # .grad is the gradient at the accepted point
        with torch.enable_grad():
            xx = x.detach().clone().requires_grad_(True)
            ((1 - xx[0]) ** 2 + 100 * (xx[1] - xx[0] ** 2) ** 2).backward()
        assert torch.allclose(x.grad, xx.grad, rtol=1e-12, atol=1e-14)
        if info["grad_norm"] < 1e-10:
            break
    assert failures > 0  # the path exercises the failure branch
    assert info["successes"] + info["failures"] == info["epoch"]
    assert np.allclose(x.detach().numpy(), [1.0, 1.0], atol=1e-8)


def test_tiny_network_fits_sine() -> None:
    """1-10-1 tanh net on sin over [-pi, pi], 200 points: MSE < 1e-4 in 300 SCG epochs."""
    torch.manual_seed(0)
    xs = torch.linspace(-math.pi, math.pi, 200, dtype=torch.float64)[:, None]
    ys = torch.sin(xs)
    net = torch.nn.Sequential(torch.nn.Linear(1, 10, dtype=torch.float64), torch.nn.Tanh(),
                              torch.nn.Linear(10, 1, dtype=torch.float64))
    opt = SCG(net.parameters())

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.mean((net(xs) - ys) ** 2)
        loss.backward()
        return loss

    first = float(closure().detach())
    for _ in range(300):
        loss = float(opt.step(closure))
    assert loss < 1e-4 < first
    assert opt.n_params == 31


def test_xor() -> None:
    """2-4-1 tanh net learns XOR (targets +-1) to MSE < 1e-6."""
    torch.manual_seed(1)
    xs = torch.tensor([[-1, -1], [-1, 1], [1, -1], [1, 1]], dtype=torch.float64)
    ys = torch.tensor([[-1], [1], [1], [-1]], dtype=torch.float64) * 0.9
    net = torch.nn.Sequential(torch.nn.Linear(2, 4, dtype=torch.float64), torch.nn.Tanh(),
                              torch.nn.Linear(4, 1, dtype=torch.float64))
    opt = SCG(net.parameters())

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.mean((net(xs) - ys) ** 2)
        loss.backward()
        return loss

    for _ in range(500):
        loss = float(opt.step(closure))
        if loss < 1e-8:
            break
    assert loss < 1e-6


def test_defaults_state_and_errors() -> None:
    x = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    opt = SCG([x])
    assert opt.defaults == {"sigma": 5e-5, "lambda_": 5e-7}
    assert opt.info == {}
    with pytest.raises(ValueError):
        opt.step(None)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        SCG([x], sigma=0.0)
    with pytest.raises(ValueError):
        SCG([x], lambda_=-1.0)
    y = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    with pytest.raises(ValueError):
        SCG([{"params": [x]}, {"params": [y]}])


def test_zero_gradient_is_a_fixed_point() -> None:
    x = torch.ones(2, dtype=torch.float64, requires_grad=True)
    opt = SCG([x])

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.sum((x - 1.0) ** 2)
        loss.backward()
        return loss

    for _ in range(3):
        assert float(opt.step(closure)) == 0.0
    assert torch.equal(x.detach(), torch.ones(2, dtype=torch.float64))


def test_nonfinite_trial_counts_as_failure() -> None:
    """A step landing where the loss is NaN is rejected and lambda grows (no endless loop)."""
    x = torch.tensor([0.5], dtype=torch.float64, requires_grad=True)
    opt = SCG([x])

    def closure() -> torch.Tensor:
        opt.zero_grad()
        # log barrier: NaN for x >= 1; minimum at x = 0.5 + ... of -log(1-x) + 2x^2 - 3x
        loss = -torch.log(1 - x[0]) + 2 * x[0] ** 2 - 3 * x[0]
        loss.backward()
        return loss

    for _ in range(200):
        loss = float(opt.step(closure))
        assert math.isfinite(loss)
        assert float(x.detach()) < 1.0
        if opt.info["grad_norm"] < 1e-10:
            break
    # d/dx: 1/(1-x) + 4x - 3 = 0 -> x = (7 - sqrt(17)) / 8
    assert abs(float(x.detach()) - (7 - math.sqrt(17)) / 8) < 1e-8
