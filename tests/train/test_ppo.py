"""PPO on EyeGym with torchrl's collector: it updates, and resuming is exact."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.modules import ActorValueOperator, ProbabilisticActor, ValueOperator

from eyerl.envs import ACTION_SETS, make_search_env
from eyerl.models import PRESETS, make_eye_operator
from eyerl.render import FovealPyramid
from eyerl.rewards import GuideAction
from eyerl.train import GeneratorState, PPOConfig, PPOLearner, make_checkpoint
from eyerl.train.checkpoint import restore, rotation

PYR = FovealPyramid(levels=2, resolution=16, fovea_px=480.0)
STEPS, B = 8, 2


class Features(nn.Module):
    def __init__(self, out: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(2 * 3 * 16 + 3 * 16 + 3, 32), nn.Tanh(), nn.Linear(32, out)
        )

    def forward(self, pyramid, target_view, gaze):
        lead = gaze.shape[:-1]
        p = nn.functional.avg_pool2d(pyramid.reshape(-1, 6, 16, 16), 4).reshape(*lead, -1)
        t = nn.functional.avg_pool2d(target_view.reshape(-1, 3, 16, 16), 4).reshape(*lead, -1)
        return self.net(torch.cat((p, t, gaze), -1))


def build(panoramas_dir, seed=0):
    torch.manual_seed(seed)
    env = make_search_env(
        [panoramas_dir / "earth_blue_marble_1024x512.jpg"],
        batch_size=B,
        panorama_width=256,
        pyramid=PYR,
        episode_steps=STEPS,
        seed=seed,
    )
    keys = ["pyramid", "target_view", "gaze"]
    actor = ProbabilisticActor(
        TensorDictModule(Features(9), in_keys=keys, out_keys=["logits"]),
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        spec=env.action_spec,
    )
    critic = ValueOperator(Features(1), in_keys=keys)
    collector = Collector(
        env, actor, frames_per_batch=B * STEPS, total_frames=-1, reset_at_each_iter=True
    )
    learner = PPOLearner(
        actor, critic, PPOConfig(epochs=2, minibatch_episodes=1, lr=1e-2), total_iterations=4
    )
    return env, actor, critic, collector, learner


def train(collector, learner, iterations):
    it = iter(collector)
    return [learner.update(next(it)) for _ in range(iterations)]


def params(*modules):
    return torch.cat([p.detach().flatten() for m in modules for p in m.parameters()])


def test_ppo_updates_the_policy(panoramas_dir):
    _, actor, critic, collector, learner = build(panoramas_dir)
    before = params(actor, critic)
    metrics = train(collector, learner, 1)[0]
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())
    assert not torch.equal(before, params(actor, critic))
    assert metrics["lr"] < 1e-2  # the cosine schedule stepped
    collector.shutdown()


def test_resume_is_exact(panoramas_dir, tmp_path):
    # Four iterations straight ...
    _, actor, critic, collector, learner = build(panoramas_dir)
    train(collector, learner, 4)
    straight = params(actor, critic)
    collector.shutdown()

    # ... equal two, a checkpoint, a fresh process state, and two more.
    env, actor, critic, collector, learner = build(panoramas_dir)
    train(collector, learner, 2)
    ckpt = make_checkpoint(
        actor=actor,
        critic=critic,
        learner=learner,
        collector=collector,
        env_rng=GeneratorState(env.base_env.rng),
    )
    rotation(tmp_path).save(ckpt, step=2)
    collector.shutdown()
    torch.manual_seed(999)  # the process RNG moves on; the checkpoint must restore it

    env, actor, critic, collector, learner = build(
        panoramas_dir, seed=1
    )  # other init, other env seed
    ckpt = make_checkpoint(
        actor=actor,
        critic=critic,
        learner=learner,
        collector=collector,
        env_rng=GeneratorState(env.base_env.rng),
    )
    restore(ckpt, tmp_path)
    train(collector, learner, 2)
    assert torch.equal(params(actor, critic), straight)
    collector.shutdown()


def shared_operator(features: nn.Module) -> ActorValueOperator:
    """``features`` as the trunk of an actor (9 logits) and a critic, each a linear head."""
    keys = ["pyramid", "target_view", "gaze"]
    trunk = TensorDictModule(features, in_keys=keys, out_keys=["hidden"])
    logits = TensorDictModule(nn.Linear(16, 9), in_keys=["hidden"], out_keys=["logits"])
    actor = ProbabilisticActor(
        logits, in_keys=["logits"], distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )  # fmt: skip
    return ActorValueOperator(trunk, actor, ValueOperator(nn.Linear(16, 1), ["hidden"]))


def test_a_shared_trunk_runs_once_and_learns_exactly_as_running_it_twice(panoramas_dir):
    # PPOLearner.shared runs an ActorValueOperator's trunk once per minibatch; the update must
    # equal the plain learner's, whose actor and critic each run the trunk.
    calls = [0]

    class Counting(Features):
        def forward(self, *args):
            calls[0] += 1
            return super().forward(*args)

    def operator(seed):
        torch.manual_seed(seed)
        return shared_operator(Counting(16))

    env, *_ = build(panoramas_dir)
    torch.manual_seed(1)
    with torch.no_grad():
        batch = env.rollout(STEPS, operator(0).get_policy_operator(), break_when_any_done=False)
    config = PPOConfig(epochs=2, minibatch_episodes=1, lr=1e-2)
    params, counts = [], []
    for shared in (False, True):
        op = operator(0)
        if shared:
            learner = PPOLearner.shared(op, config, total_iterations=4)
        else:
            learner = PPOLearner(op.get_policy_operator(), op.get_value_operator(), config, 4)
        calls[0] = 0
        torch.manual_seed(2)
        learner.update(batch.clone())
        counts.append(calls[0])
        params.append(torch.cat([p.detach().flatten() for p in op.parameters()]))
    assert counts[1] < counts[0]  # one trunk pass per minibatch instead of two
    # Heads that live inside the trunk's model (as FoRT's do) are optimised once, not twice.
    fort = PRESETS["tiny"].setup()
    learner = PPOLearner.shared(make_eye_operator(fort), config, total_iterations=4)
    ids = [id(p) for group in learner.optimizer.param_groups for p in group["params"]]
    assert len(ids) == len(set(ids))
    assert id(fort.eye_logits.weight) in ids
    assert not torch.equal(params[1], torch.cat([p.flatten() for p in operator(0).parameters()]))
    torch.testing.assert_close(params[1], params[0], rtol=0, atol=1e-6)


def test_frame_minibatches_visit_every_step_once_per_pass() -> None:
    from tensordict import TensorDict

    from eyerl.train.ppo import frame_minibatches

    batch = TensorDict({"step": torch.arange(24).reshape(4, 6)}, batch_size=[4, 6])
    buffer = frame_minibatches(batch, 5)
    seen = [mb["step"] for mb in buffer]
    assert all(mb.ndim == 1 and len(mb) <= 5 for mb in seen)
    assert sorted(torch.cat(seen).tolist()) == list(range(24))


class Privileged(nn.Module):
    """A policy that reads the target's direction (what the teacher knows)."""

    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(5, 64), nn.Tanh(), nn.Linear(64, 9))

    def forward(self, angles, direction):
        return self.net(torch.cat((angles, direction), -1))


def test_guide_loss_teaches_the_teachers_moves(panoramas_dir):
    """With guide_coeff, a policy that can read where the target is comes to pick the
    GuideAction teacher's moves; the guide loss is logged and falls."""
    env, _, critic, _, _ = build(panoramas_dir)
    env.append_transform(GuideAction(ACTION_SETS["paper"].deltas(), (-60.0, 60.0)))
    torch.manual_seed(0)
    actor = ProbabilisticActor(
        TensorDictModule(
            Privileged(), in_keys=["gaze_angles", "target_direction"], out_keys=["logits"]
        ),
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        spec=env.action_spec,
    )
    collector = Collector(
        env, actor, frames_per_batch=B * STEPS, total_frames=-1, reset_at_each_iter=True
    )
    cfg = PPOConfig(epochs=4, minibatch_episodes=1, lr=1e-2, guide_coeff=5.0)
    learner = PPOLearner(actor, critic, cfg, total_iterations=40)
    batches = iter(collector)

    def agreement(batch) -> float:
        with torch.no_grad():
            logits = actor.module[0](batch.clone())["logits"]
        return float((logits.argmax(-1) == batch["guide_action"]).float().mean())

    held = next(batches)
    before = agreement(held)
    losses = [learner.update(next(batches))["loss_guide"] for _ in range(30)]
    assert losses[-1] < 0.8 * losses[0]  # measured: 1.37 -> 0.88
    assert agreement(held) > max(before + 0.2, 0.4)  # measured: 0.0 -> 0.56
    collector.shutdown()


def test_guide_action_is_the_move_toward_the_target():
    from tensordict import TensorDict

    acts = ACTION_SETS["paper"]
    guide = GuideAction(acts.deltas(), (-60.0, 60.0))
    deg = torch.deg2rad
    gaze = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    targets = deg(torch.tensor([[60.0, 0.0], [0.0, 0.0], [0.0, 40.0], [-30.0, 60.0]]))
    from eyerl.render.geometry import gaze_direction

    td = TensorDict(
        {"gaze_angles": gaze, "target_direction": gaze_direction(targets[:, 0], targets[:, 1])},
        batch_size=[4],
    )
    names = [acts.names[i] for i in guide._call(td)["guide_action"].tolist()]
    # Left raises the azimuth; at the top limit (60 deg, here 1 rad = 57 deg) "up" stops there.
    assert names[:3] == ["left 10", "stay", "up 10"]
    assert names[3] in ("right 10", "up-right 10")


def test_guide_weight_marks_targets_in_sight_and_weights_the_guide_loss(panoramas_dir):
    from tensordict import TensorDict

    from eyerl.render.geometry import gaze_direction

    guide = GuideAction(ACTION_SETS["paper"].deltas(), (-60.0, 60.0), visible_deg=50.0)
    away = torch.deg2rad(torch.tensor([[10.0, 0.0], [49.0, 0.0], [51.0, 0.0], [180.0, 0.0]]))
    td = TensorDict(
        {
            "gaze_angles": torch.zeros(4, 2),
            "target_direction": gaze_direction(away[:, 0], away[:, 1]),
        },
        batch_size=[4],
    )
    assert guide._call(td)["guide_weight"].tolist() == [1.0, 1.0, 0.0, 0.0]
    # The loss is the mean over weighted steps: zero weight everywhere gives no guide loss.
    env, _, critic, _, _ = build(panoramas_dir)
    env.append_transform(GuideAction(ACTION_SETS["paper"].deltas(), (-60.0, 60.0), 50.0))
    actor = ProbabilisticActor(
        TensorDictModule(
            Privileged(), in_keys=["gaze_angles", "target_direction"], out_keys=["logits"]
        ),
        in_keys=["logits"], distribution_class=torch.distributions.Categorical,
        return_log_prob=True, spec=env.action_spec,
    )  # fmt: skip
    with torch.no_grad():
        batch = env.rollout(STEPS, actor, break_when_any_done=False)
    assert "guide_weight" in batch.keys()
    learner = PPOLearner(actor, critic, PPOConfig(epochs=1, guide_coeff=1.0), total_iterations=1)
    full = float(learner._guide_loss(batch))
    batch["guide_weight"] = torch.zeros_like(batch["guide_weight"])
    assert full > 0 and float(learner._guide_loss(batch)) == 0.0


def test_guide_sweep_turns_one_way_out_of_sight_and_toward_the_target_in_sight():
    from tensordict import TensorDict

    from eyerl.render.geometry import gaze_direction

    deltas = ACTION_SETS["paper"].deltas()
    guide = GuideAction(deltas, (-60.0, 60.0), visible_deg=50.0, sweep=True)
    # In sight on either side, then out of sight on either side (behind and left of the gaze).
    away = torch.deg2rad(
        torch.tensor([[30.0, 0.0], [-30.0, 0.0], [0.0, 40.0], [120.0, 0.0], [-120.0, 20.0]])
    )
    gaze = torch.deg2rad(torch.tensor([[0.0, 0.0]] * 4 + [[0.0, -10.0]]))
    td = TensorDict(
        {"gaze_angles": gaze, "target_direction": gaze_direction(away[:, 0], away[:, 1])},
        batch_size=[5],
    )
    out = guide._call(td)
    moves = torch.rad2deg(deltas[out["guide_action"]]).round().tolist()
    assert moves == [[10.0, 0.0], [-10.0, 0.0], [0.0, 10.0], [10.0, 0.0], [10.0, 0.0]]
    assert out["guide_weight"].tolist() == [1.0] * 5  # every step is taught
    with pytest.raises(ValueError, match="sweep needs visible_deg"):
        GuideAction(deltas, (-60.0, 60.0), sweep=True)


def test_critic_only_updates_fit_the_value_head_and_leave_the_trunk_and_actor(panoramas_dir):
    # BC-RL's warm-up from an AVP eye: the critic alone learns the new reward.
    torch.manual_seed(0)
    op = shared_operator(Features(16))
    trunk, actor, value = op.module[0], op.get_policy_head(), op.get_value_head()
    env, *_ = build(panoramas_dir)
    with torch.no_grad():
        batch = env.rollout(STEPS, op.get_policy_operator(), break_when_any_done=False)
    learner = PPOLearner.shared(op, PPOConfig(epochs=4, minibatch_episodes=1, lr=1e-2), 4)
    fixed = params(trunk, actor)
    head = params(value)
    first = learner.update(batch.clone(), critic_only=True)["loss_critic"]
    for _ in range(5):
        last = learner.update(batch.clone(), critic_only=True)["loss_critic"]
    assert torch.equal(params(trunk, actor), fixed)
    assert not torch.equal(params(value), head) and last < first
    learner.update(batch.clone())  # a full update moves the rest
    assert not torch.equal(params(trunk, actor), fixed)
