"""Batched discrete Fréchet and one-sided Chamfer mean against slow pure-Python references."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from eyerl.kinematics import chamfer_mean, frechet_distance, pairwise_distances

DTYPES = pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])


def ref_frechet(P: list[list[float]], Q: list[list[float]]) -> float:
    """Discrete Fréchet distance by the textbook row-by-row table (Eiter and Mannila)."""
    c = [[math.inf] * len(Q) for _ in P]
    for i, j in itertools.product(range(len(P)), range(len(Q))):
        d = math.dist(P[i], Q[j])
        if i == 0 and j == 0:
            c[i][j] = d
        elif i == 0:
            c[i][j] = max(c[i][j - 1], d)
        elif j == 0:
            c[i][j] = max(c[i - 1][j], d)
        else:
            c[i][j] = max(min(c[i - 1][j], c[i - 1][j - 1], c[i][j - 1]), d)
    return c[-1][-1]


def ref_chamfer(pred: list[list[float]], demo: list[list[float]]) -> float:
    return sum(min(math.dist(p, q) for p in pred) for q in demo) / len(demo)


def curves(shape: tuple[int, ...], n: int, seed: int, dtype: torch.dtype) -> torch.Tensor:
    """Random walks (..., n, 3) in metres, like end-effector paths."""
    g = torch.Generator().manual_seed(seed)
    steps = 0.05 * torch.randn(*shape, n, 3, generator=g, dtype=torch.float64)
    return steps.cumsum(-2).to(dtype)


def reference(fn, P: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:  # type: ignore[no-untyped-def]
    batch = torch.broadcast_shapes(P.shape[:-2], Q.shape[:-2])
    P = P.double().expand(*batch, *P.shape[-2:]).reshape(-1, *P.shape[-2:])
    Q = Q.double().expand(*batch, *Q.shape[-2:]).reshape(-1, *Q.shape[-2:])
    return torch.tensor(
        [fn(p.tolist(), q.tolist()) for p, q in zip(P, Q, strict=True)], dtype=torch.float64
    ).reshape(batch)


def atol(dtype: torch.dtype) -> float:
    return 1e-12 if dtype == torch.float64 else 1e-6


@DTYPES
@pytest.mark.parametrize(("K", "M"), [(7, 5), (5, 7), (1, 4), (4, 1), (1, 1), (30, 30)])
def test_frechet_matches_reference(dtype: torch.dtype, K: int, M: int) -> None:
    P, Q = curves((2, 3), K, seed=K, dtype=dtype), curves((2, 3), M, seed=100 + M, dtype=dtype)
    got = frechet_distance(P, Q)
    assert got.shape == (2, 3) and got.dtype == dtype
    torch.testing.assert_close(got.double(), reference(ref_frechet, P, Q), atol=atol(dtype), rtol=0)


@DTYPES
@pytest.mark.parametrize(("K", "M"), [(7, 5), (5, 7), (1, 4), (4, 1), (30, 30)])
def test_chamfer_matches_reference(dtype: torch.dtype, K: int, M: int) -> None:
    pred, demo = (
        curves((2, 3), K, seed=K, dtype=dtype),
        curves((2, 3), M, seed=100 + M, dtype=dtype),
    )
    got = chamfer_mean(pred, demo)
    assert got.shape == (2, 3) and got.dtype == dtype
    torch.testing.assert_close(
        got.double(), reference(ref_chamfer, pred, demo), atol=atol(dtype), rtol=0
    )


def test_leading_dims_broadcast() -> None:
    P = curves((4, 2), 6, seed=1, dtype=torch.float64)
    demo = curves((), 9, seed=2, dtype=torch.float64)  # one demo against every prediction
    for fn, ref in ((frechet_distance, ref_frechet), (chamfer_mean, ref_chamfer)):
        got = fn(P, demo)
        assert got.shape == (4, 2)
        torch.testing.assert_close(got, reference(ref, P, demo), atol=1e-12, rtol=0)
    assert frechet_distance(P[0, 0], demo).shape == ()


@DTYPES
def test_identical_curves_are_at_zero(dtype: torch.dtype) -> None:
    P = curves((3,), 10, seed=3, dtype=dtype)
    assert bool((frechet_distance(P, P) == 0).all())
    assert bool((chamfer_mean(P, P) == 0).all())


@DTYPES
def test_translated_curve(dtype: torch.dtype) -> None:
    P = curves((5,), 12, seed=4, dtype=dtype)
    t = torch.tensor([0.03, -0.04, 0.12], dtype=dtype)  # |t| = 0.13 m
    norm = float(torch.linalg.vector_norm(t.double()))
    # Every coupling pairs the first points, at |t|; pairing i with i achieves it.
    torch.testing.assert_close(
        frechet_distance(P, P + t).double(),
        torch.full((5,), norm, dtype=torch.float64),
        atol=atol(dtype) * 10,
        rtol=0,
    )
    # The nearest predicted point is at most |t| away ...
    assert bool((chamfer_mean(P + t, P) <= norm + 1e-6).all())
    # ... and exactly |t| when the points are more than 2 |t| apart from each other.
    line = torch.linspace(0, 3, 7, dtype=dtype)[:, None] * torch.tensor(
        [1.0, 0.5, 0.0], dtype=dtype
    )
    torch.testing.assert_close(
        chamfer_mean(line + t, line).double(),
        torch.tensor(norm, dtype=torch.float64),
        atol=1e-6,
        rtol=0,
    )


def test_frechet_properties() -> None:
    P = curves((64,), 9, seed=5, dtype=torch.float64)
    Q = curves((64,), 13, seed=6, dtype=torch.float64)
    R = curves((64,), 5, seed=7, dtype=torch.float64)
    F = frechet_distance(P, Q)
    torch.testing.assert_close(F, frechet_distance(Q, P), atol=0, rtol=0)  # symmetric
    ends = torch.maximum((P[:, 0] - Q[:, 0]).norm(dim=-1), (P[:, -1] - Q[:, -1]).norm(dim=-1))
    assert bool((ends <= F + 1e-12).all())  # endpoints are always coupled
    # Each point is coupled to a point of the other path at most F away, so F bounds both
    # one-sided Chamfer means (and the Hausdorff distance).
    hausdorff = torch.maximum(
        pairwise_distances(P, Q).amin(-1).amax(-1), pairwise_distances(P, Q).amin(-2).amax(-1)
    )
    assert bool((hausdorff <= F + 1e-12).all())
    assert bool((chamfer_mean(P, Q) <= F + 1e-12).all() and (chamfer_mean(Q, P) <= F + 1e-12).all())
    assert bool((frechet_distance(P, R) <= F + frechet_distance(Q, R) + 1e-12).all())  # triangle


def test_chamfer_is_one_sided() -> None:
    demo = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    pred = torch.cat((demo, torch.tensor([[0.0, 5.0, 0.0]], dtype=torch.float64)))
    assert float(chamfer_mean(pred, demo)) == 0.0  # a far predicted point costs nothing
    assert float(chamfer_mean(demo, pred)) == pytest.approx(5.0 / 3)


def test_gradients() -> None:
    P = curves((2,), 6, seed=8, dtype=torch.float64).requires_grad_(True)
    Q = curves((2,), 4, seed=9, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(frechet_distance, (P, Q))
    # With autograd on, the value is the bottleneck cell's distance: the same number.
    torch.testing.assert_close(
        frechet_distance(P, Q), frechet_distance(P.detach(), Q.detach()), atol=0, rtol=0
    )
    assert torch.autograd.gradcheck(chamfer_mean, (P, Q))
    # Coincident points: zero distance, finite (zero) gradient rather than NaN.
    S = P.detach().clone().requires_grad_(True)
    (frechet_distance(S, P.detach()).sum() + chamfer_mean(S, P.detach()).sum()).backward()
    assert S.grad is not None and bool(torch.isfinite(S.grad).all())


def test_no_grad_and_bad_inputs() -> None:
    P = curves((3,), 5, seed=10, dtype=torch.float32)
    with torch.no_grad():
        assert frechet_distance(P, P + 1).shape == (3,)
    with pytest.raises(ValueError, match="points >= 1"):
        frechet_distance(P[:, :0], P)
    with pytest.raises(ValueError, match="point dims differ"):
        chamfer_mean(P, P[..., :2])
    with pytest.raises(TypeError, match="floating dtype"):
        frechet_distance(P, P.double())
