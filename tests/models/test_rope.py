"""3-axis RoPE: scores depend only on relative (t, x, y) positions; each axis owns its channels."""

from __future__ import annotations

import torch

from eyerl.models import RoPEConfig, apply_rope, rope_tables

CFG = RoPEConfig(axes=(8, 12, 12), theta=1000.0)


def _scores(q, k, pq, pk):
    qr = apply_rope(q, *rope_tables(pq, CFG))
    kr = apply_rope(k, *rope_tables(pk, CFG))
    return torch.einsum("nhd,mhd->hnm", qr.double(), kr.double())


def test_scores_depend_only_on_relative_positions():
    g = torch.Generator().manual_seed(0)
    q, k = torch.randn(5, 3, 32, generator=g), torch.randn(7, 3, 32, generator=g)
    pq, pk = torch.rand(5, 3, generator=g) * 20, torch.rand(7, 3, generator=g) * 20
    ref = _scores(q, k, pq, pk)
    for shift in ([3.0, 0.0, 0.0], [0.0, -11.5, 4.25], [7.0, 30.0, -2.0]):
        d = torch.tensor(shift)
        torch.testing.assert_close(_scores(q, k, pq + d, pk + d), ref, atol=1e-4, rtol=1e-4)
        # Moving only the keys changes the scores: the test above can fail.
        assert (_scores(q, k, pq, pk + d) - ref).abs().max() > 1e-2


def test_each_axis_rotates_only_its_channel_pairs():
    x = torch.randn(4, 2, 32)
    base = torch.zeros(4, 3)
    half, pairs = 16, {"t": range(0, 4), "x": range(4, 10), "y": range(10, 16)}
    for axis, name in enumerate("txy"):
        pos = base.clone()
        pos[:, axis] = 2.5
        changed = (apply_rope(x, *rope_tables(pos, CFG)) - x).abs().amax((0, 1)) > 1e-6
        expected = torch.zeros(32, dtype=torch.bool)
        for p in pairs[name]:
            expected[p] = expected[p + half] = True
        assert torch.equal(changed, expected), name


def test_rotation_preserves_norms():
    x = torch.randn(6, 2, 32)
    pos = torch.randn(6, 3) * 100
    y = apply_rope(x, *rope_tables(pos, CFG))
    torch.testing.assert_close(y.norm(dim=-1), x.norm(dim=-1))
