"""Distances between end-effector paths, batched over leading dims, on any device and dtype.

Paths are polylines of points in metres, ``(..., K, 3)``; leading dims broadcast (one demo path
against many predictions works). Nothing loops over the batch: the pairwise distances come from
one ``torch.cdist`` call, and the discrete Fréchet dynamic programme sweeps the K + M - 1
anti-diagonals of the K x M table, three batched in-place ops per anti-diagonal.

Autograd works through both (gradients flow through the selected pairwise distances; at exactly
coincident points the gradient is zero). The reward path calls them under ``torch.no_grad``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor


def _check_paths(P: Tensor, Q: Tensor, names: tuple[str, str]) -> None:
    for x, name in zip((P, Q), names, strict=True):
        if not isinstance(x, Tensor):
            raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
        if x.ndim < 2 or x.shape[-2] == 0:
            raise ValueError(
                f"{name}: expected shape (..., points, dim) with points >= 1, got {tuple(x.shape)}"
            )
    if P.shape[-1] != Q.shape[-1]:
        raise ValueError(
            f"{names[0]} and {names[1]}: point dims differ ({P.shape[-1]} vs {Q.shape[-1]})"
        )
    if P.dtype != Q.dtype or not P.dtype.is_floating_point:
        raise TypeError(
            f"{names[0]} and {names[1]}: expected one floating dtype, got {P.dtype}, {Q.dtype}"
        )


def pairwise_distances(
    P: Float[Tensor, "*batch K 3"], Q: Float[Tensor, "*batch M 3"]
) -> Float[Tensor, "*batch K M"]:
    """Euclidean distance between every point of ``P`` and every point of ``Q`` (same units).

    Computed from explicit differences (``torch.cdist`` told not to use its matmul shortcut,
    which loses about 1e-4 m to cancellation in float32 for the path lengths used here).
    Coincident points give a zero (not NaN) gradient.
    """
    return torch.cdist(P, Q, compute_mode="donot_use_mm_for_euclid_dist")


def frechet_distance(
    P: Float[Tensor, "*batch K 3"], Q: Float[Tensor, "*batch M 3"]
) -> Float[Tensor, " *batch"]:
    """Discrete Fréchet distance between the polylines ``P`` and ``Q`` (their vertices only).

    The coupling table ``c[i, j] = max(d(P_i, Q_j), min(c[i-1, j], c[i-1, j-1], c[i, j-1]))``
    (Eiter and Mannila, 1994) is filled one anti-diagonal ``s = i + j`` at a time: each cell
    needs only diagonals ``s - 1`` and ``s - 2``, so the loop runs K + M - 1 times, each step
    batched over every leading dim. The result is ``c[K-1, M-1]``, in the points' units.

    The table holds copies of pairwise distances only (min and max pick, never mix), so the
    result *is* the distance of one cell, the bottleneck of an optimal coupling. With autograd
    on, that cell is taken from the differentiable distances so the gradient flows to it.
    """
    _check_paths(P, Q, ("P", "Q"))
    d = pairwise_distances(P, Q)  # (..., K, M)
    with torch.no_grad():
        value = _frechet_table(d.detach())
    if not d.requires_grad:
        return value
    hits = (d.detach() == value[..., None, None]).flatten(-2)
    cell = hits.to(torch.uint8).argmax(-1, keepdim=True)  # the first cell holding the value
    return d.flatten(-2).gather(-1, cell).squeeze(-1)


def _frechet_table(d: Tensor) -> Tensor:
    """``c[K-1, M-1]`` of the coupling table over pairwise distances ``d`` (..., K, M)."""
    K, M = d.shape[-2:]
    batch, steps, inf = d.shape[:-2], K + M - 1, float("inf")
    # diagonals[s, ..., i] = d[..., i, s - i], +inf off the table: a strided view of d padded
    # with K - 1 columns of +inf on each side (cell (i, s - i) lies s + i (W - 1) past (0, K-1)).
    padded = F.pad(d, (K - 1, K - 1), value=inf).contiguous()
    W = padded.shape[-1]
    diagonals = padded.as_strided(
        (steps, *batch, K), (1, *padded.stride()[:-2], W - 1), padded.storage_offset() + K - 1
    ).unbind(0)
    # table[s + 1, ..., i + 1] = c on diagonal s at row i; column 0 (row -1) and table[0]
    # (diagonal -1) stay +inf, so the shifted views below need no concatenation.
    table = d.new_full((steps + 1, *batch, K + 1), inf)
    left = table[..., :-1].unbind(0)  # left[s + 1][..., i] = c[i - 1, s - i + 1]
    here = table[..., 1:].unbind(0)  # here[s + 1][..., i] = c[i, s - i]
    here[1].copy_(diagonals[0])
    for s in range(1, steps):
        out = here[s + 1]
        torch.minimum(left[s], here[s], out=out)  # c[i-1, j], c[i, j-1]
        torch.minimum(out, left[s - 1], out=out)  # c[i-1, j-1]
        torch.maximum(diagonals[s], out, out=out)
    return here[steps][..., K - 1].clone()


def chamfer_mean(
    pred: Float[Tensor, "*batch K 3"], demo: Float[Tensor, "*batch M 3"]
) -> Float[Tensor, " *batch"]:
    """One-sided Chamfer mean: over the demo's points, the mean distance to the nearest
    predicted point (the BC-RL hand reward of the released code), in the points' units.

    It is not symmetric: predicted points far from every demo point cost nothing.
    """
    _check_paths(pred, demo, ("pred", "demo"))
    return pairwise_distances(pred, demo).amin(dim=-2).mean(dim=-1)
