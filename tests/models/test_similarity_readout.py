"""The "similarity" readout: the target-vs-view comparison as the eye's input."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from eyerl.models import PRESETS
from eyerl.models.policy import FoRTTrunk
from eyerl.models.readout import FlatReadoutConfig, target_similarity


def test_target_similarity_is_cosine_and_its_gap_to_the_best_token() -> None:
    target = torch.tensor([[1.0, 0.0]])
    feats = torch.tensor([[[[2.0, 0.0], [0.0, 3.0], [-1.0, 1.0]]]])  # (1, 1, 3, 2)
    sim = target_similarity(feats, target)
    expected = torch.tensor([1.0, 0.0, -(2**-0.5)])
    torch.testing.assert_close(sim[0, 0, :, 0], expected)
    torch.testing.assert_close(sim[0, 0, :, 1], expected - 1.0)
    # Scale-free in both arguments: the backbone's norms drop out.
    torch.testing.assert_close(target_similarity(5 * feats, 0.1 * target), sim)


def test_standardised_similarity_has_unit_spread_and_ignores_the_scene_level() -> None:
    g = torch.Generator().manual_seed(0)
    feats, target = torch.randn(3, 2, 5, 8, generator=g), torch.randn(3, 8, generator=g)
    z = target_similarity(feats, target, standardise=True)
    flat = z[..., 0].flatten(1)
    torch.testing.assert_close(flat.mean(1), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(flat.std(1), torch.ones(3), atol=1e-4, rtol=0)
    # Each level's best token is at gap 0, and the order of the tokens is the cosine's.
    assert torch.equal(z[..., 1].amax(-1), torch.zeros(3, 2))
    raw = target_similarity(feats, target)[..., 0]
    assert torch.equal(z[..., 0].argsort(-1), raw.argsort(-1))


def obs(n: int, cfg, generator) -> TensorDict:
    c, g2, levels = 32, (cfg.pyramid.resolution // 8) ** 2, cfg.pyramid.levels
    gaze = torch.nn.functional.normalize(torch.randn(n, 3, generator=generator), dim=-1)
    return TensorDict(
        {
            "pyramid_features": torch.randn(n, levels, g2, c, generator=generator),
            "target_features": torch.randn(n, c, generator=generator),
            "gaze": gaze,
            "proprio": torch.zeros(n, 7),
        },
        batch_size=[n],
    )


def test_similarity_eye_is_memoryless_and_any_batch_shape_gives_the_same_steps() -> None:
    torch.manual_seed(0)
    fort = PRESETS["tiny-search"].setup().eval()
    trunk = FoRTTrunk(fort, ("eye",), precomputed_features=True, chunk=5)
    assert trunk.memoryless
    td = obs(12, fort.config, torch.Generator().manual_seed(1))
    flat = trunk(td.clone())["eye_hidden"]
    seq = trunk(td.clone().reshape(3, 4))["eye_hidden"]  # (B, T): every step on its own
    torch.testing.assert_close(seq.reshape(12, -1), flat)
    # The readout reads the target: another target changes the output.
    other = td.clone()
    other["target_features"] = -other["target_features"]
    assert not torch.allclose(trunk(other)["eye_hidden"], flat)


def test_similarity_readout_needs_a_target() -> None:
    torch.manual_seed(0)
    fort = PRESETS["tiny-search"].setup().eval()
    td = obs(2, fort.config, torch.Generator().manual_seed(1))
    del td["target_features"]
    with pytest.raises(ValueError, match="needs a target"):
        FoRTTrunk(fort, ("eye",), precomputed_features=True)(td)
    with pytest.raises(ValueError, match="similarity"):
        FlatReadoutConfig(inputs="cosine")  # type: ignore[arg-type]


def test_window_means_average_each_window_and_add_their_comparisons() -> None:
    from eyerl.models.readout import FlatReadout, window_means

    feats = torch.arange(16.0).reshape(1, 1, 16, 1).expand(1, 1, 16, 2).clone()  # 4 x 4 grid
    w2 = window_means(feats, 2)[0, 0, :, 0]
    assert w2.shape == (9,) and w2[0] == (0 + 1 + 4 + 5) / 4 and w2[-1] == (10 + 11 + 14 + 15) / 4
    assert window_means(feats, 4)[0, 0, :, 0].tolist() == [7.5]
    cfg = FlatReadoutConfig(inputs="similarity", windows=(2, 4), base_tokens=("gaze",))
    readout = FlatReadout(cfg, channels=2, tokens=16, levels=3, width=8, base_names=("gaze",))
    x = readout.image_inputs(torch.randn(5, 3, 16, 2), torch.randn(5, 2))
    assert x.shape == (5, 3 * (16 + 9 + 1) * 2)
    with pytest.raises(ValueError, match="windows"):
        FlatReadoutConfig(inputs="slots", windows=(2,))
    with pytest.raises(ValueError, match="windows"):
        FlatReadout(FlatReadoutConfig(inputs="similarity", windows=(5,)), 2, 16, 3, 8)
