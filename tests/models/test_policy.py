"""FoRT as torchrl modules on EyeGym: a Collector's recorded log-probs equal the ones PPO
recomputes in sequence mode, and ClipPPOLoss trains through the shared trunk."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import ExcludeTransform
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from eyerl.envs import make_search_env
from eyerl.models import make_eye_operator, make_hand_module


@pytest.fixture(scope="module")
def small_panoramas(panoramas_dir):
    return [
        panoramas_dir / "earth_blue_marble_1024x512.jpg",
        panoramas_dir / "world_map_800x400.png",
    ]


def _collect(env, policy, steps: int):
    collector = Collector(env, policy, frames_per_batch=2 * steps, total_frames=2 * steps)
    batch = next(iter(collector))
    collector.shutdown()
    return batch


# "boundary": 7-step episodes in a 12-step batch, so the trunk's memory resets mid-rollout
# (without target views: EyeGym's reset rewrites the target view the collector has stored).
# "target": one 12-step episode per env, target views included.
@pytest.mark.parametrize("case", ["boundary", "target"])
def test_recomputed_log_probs_equal_collected(tiny_config, small_panoramas, case):
    episode = 7 if case == "boundary" else 13
    env = make_search_env(
        small_panoramas,
        batch_size=2,
        panorama_width=512,
        pyramid=tiny_config.pyramid,
        episode_steps=episode,
    )
    if case == "boundary":
        env.append_transform(ExcludeTransform("target_view"))
    torch.manual_seed(0)
    fort = tiny_config.setup().eval()
    eye = make_eye_operator(fort)
    policy = eye.get_policy_operator()
    batch = _collect(env, policy, 12)
    assert batch.shape == (2, 12)
    starts = batch["is_init"].squeeze(-1)
    assert starts[:, 0].all() and starts[:, 7].all() == (case == "boundary")
    with torch.no_grad():
        data = batch.exclude("next", "logits", "action_log_prob")
        log_prob = policy.get_dist(data).log_prob(batch["action"])
        values = eye.get_value_operator()(data.clone())["state_value"]
    diff = (log_prob - batch["action_log_prob"]).abs().max()
    assert diff < 1e-5, diff
    assert values.shape == (2, 12, 1)
    env.close()


def test_clip_ppo_loss_backpropagates_through_the_trunk(tiny_config, small_panoramas):
    env = make_search_env(
        small_panoramas,
        batch_size=2,
        panorama_width=512,
        pyramid=tiny_config.pyramid,
        episode_steps=6,
    )
    torch.manual_seed(0)
    fort = tiny_config.setup()
    eye = make_eye_operator(fort)
    actor, critic = eye.get_policy_operator(), eye.get_value_operator()
    batch = _collect(env, actor, 6)
    GAE(gamma=0.99, lmbda=0.95, value_network=critic, shifted=True)(batch)
    loss = ClipPPOLoss(actor, critic, entropy_coeff=0.01)
    losses = loss(batch)
    total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
    assert torch.isfinite(total)
    total.backward()
    no_grad = {n for n, p in fort.named_parameters() if p.requires_grad and p.grad is None}
    hand_only = {
        n for n, _ in fort.named_parameters() if n.startswith(("hand", "tokens.proprio_dropped"))
    }
    assert no_grad == hand_only  # every eye and tokeniser parameter the eye uses gets a gradient
    assert all(p.grad is None for p in fort.backbone.parameters())
    env.close()


@torch.no_grad()
def test_eye_and_hand_trunk_shares_one_pass_and_matches_separate_modules(tiny_config):
    from .conftest import random_obs

    torch.manual_seed(0)
    fort = tiny_config.setup().eval()
    obs = random_obs(tiny_config, 2, 4)
    both = make_eye_operator(fort, with_hand=True)
    hand = make_hand_module(fort)
    eye = make_eye_operator(fort).get_policy_operator()
    for t in range(4):
        a = both(obs[:, t].clone())
        b = hand(obs[:, t].clone())
        c = eye(obs[:, t].clone())
        torch.testing.assert_close(a["hand_chunk"], b["hand_chunk"])
        torch.testing.assert_close(a["logits"], c["logits"])
        assert a["action"].shape == (2,) and a["state_value"].shape == (2, 1)


@torch.no_grad()
def test_an_eye_that_does_not_read_the_target_ignores_it(tiny_config):
    # read_target=False: a zero target token (BC-RL's eye), whatever target view the obs holds;
    # the default eye does read it. An eye that compares with the target cannot go without it.
    from eyerl.models import PRESETS

    from .conftest import random_obs

    torch.manual_seed(0)
    fort = tiny_config.setup().eval()
    obs = random_obs(tiny_config, 2, 1)[:, 0]
    other = obs.clone()
    other["target_view"] = torch.rand_like(obs["target_view"])
    blind = make_eye_operator(fort, read_target=False).get_policy_operator()
    seeing = make_eye_operator(fort).get_policy_operator()
    zero = blind(obs.exclude("target_view"))["logits"]
    torch.testing.assert_close(blind(obs.clone())["logits"], zero)
    torch.testing.assert_close(blind(other.clone())["logits"], zero)
    assert not torch.allclose(seeing(obs.clone())["logits"], seeing(other.clone())["logits"])
    with pytest.raises(ValueError, match="read_target"):
        make_eye_operator(PRESETS["tiny-search"].setup(), read_target=False)
