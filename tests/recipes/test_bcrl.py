"""The BC-RL recipe: smoke preset with its fixed-gaze baseline, exact resume, the evaluation
interface, and torchrun on 2 nodes (gloo, loopback) with an exact resume on every rank."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase

from eyerl.hardware.codec import CommandKind
from eyerl.train.bcrl import GazeHold
from tests.recipes.test_scene_search import RECIPES, fort_weights, load
from tests.recipes.torchrun import rank_states, torchrun_two_nodes


def test_smoke_resume_and_evaluate(tmp_path):
    bt = load("bcrl_train")
    smoke = dataclasses.replace(bt.PRESETS["smoke"], iterations=4, checkpoint_every=2)
    assert smoke.baselines == ("fixed_gaze",)
    straight = tmp_path / "straight"
    assert bt.main(dataclasses.replace(smoke, out=straight)).exists()
    run = json.loads((straight / "config.json").read_text())
    assert run["recipe"] == "bcrl" and run["eye"] == "policy"
    assert json.loads((straight / "fixed_gaze" / "config.json").read_text())["eye"] == "fixed_gaze"
    assert not torch.equal(fort_weights(straight), fort_weights(straight / "fixed_gaze"))

    # Interrupted after iteration 2, before the baseline started: resumed to the end.
    resumed = tmp_path / "resumed"
    shutil.copytree(straight, resumed)
    checkpoints = sorted((resumed / "checkpoints").iterdir())
    assert len(checkpoints) == 2
    shutil.rmtree(checkpoints[-1])
    shutil.rmtree(resumed / "fixed_gaze")
    bt.main(dataclasses.replace(smoke, out=resumed, resume=True))
    assert torch.equal(fort_weights(straight), fort_weights(resumed))
    assert torch.equal(fort_weights(straight / "fixed_gaze"), fort_weights(resumed / "fixed_gaze"))

    logs = list((straight / "log").rglob("*.csv"))
    names = {p.stem for p in logs}
    assert {"hand_reward", "target_in_view", "bc_loss", "loss_objective"} <= names

    ev = load("evaluate")
    out = tmp_path / "eval"
    argv = ["bcrl", "--checkpoint", str(straight), "--data", str(straight / "data" / "train")]
    assert ev.main([*argv, "--out", str(out), "--episodes", "4", "--batch-size", "2"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results) - {"meta"} == {"policy", "random_eye", "fixed_gaze"}
    assert (out / "results.md").exists() and (out / "results.png").exists()
    check_evaluator_on_scripted_eyes(straight, out)


class DemoHand(TensorDictModuleBase):
    """A scripted hand that predicts the demonstrated chunk itself: tool error 0 by definition."""

    in_keys, out_keys = ["demo_chunk"], ["hand_chunk"]

    def forward(self, td):
        td["hand_chunk"] = td["demo_chunk"].clone()
        return td


def check_evaluator_on_scripted_eyes(run_dir, out) -> None:
    """The BC-RL evaluator's numbers against scripted eyes and a hand with known answers, on
    episodes whose paused prefix (20 steps) lets a scripted eye arrive before scoring starts."""
    from eyerl.envs import ACTION_SETS
    from eyerl.eval import bcrl

    fort, run, playback = bcrl.load_run(run_dir)
    playback = dataclasses.replace(playback, episode_steps=40, paused_steps=20)
    cfg = bcrl.BCRLEval(checkpoint=run_dir, data=run_dir / "data" / "train", out=out, episodes=4,
                        batch_size=2)  # fmt: skip
    step_s = 0.1

    oracle = bcrl.summarize(bcrl.rollout(fort, run, playback, cfg, "oracle", DemoHand()), step_s)
    assert oracle["steps"] == 4 * 20  # every unpaused step of 4 episodes is scored
    assert oracle["target_in_view"] == 1.0 and oracle["target_in_fovea"] > 0.8
    assert oracle["settled"] == 1.0 and oracle["settling_time_s"] == 0.0
    assert oracle["tool_error_m"] == oracle["final_tool_error_m"] == oracle["frechet_m"] == 0.0

    # Held looking backwards, away from the workspace: the target is never seen.
    behind = GazeHold(ACTION_SETS[run["action_set"]], azimuth_deg=180.0, elevation_deg=0.0)
    away = bcrl.summarize(bcrl.rollout(fort, run, playback, cfg, behind), step_s)
    assert away["target_in_view"] == 0.0 and away["target_in_fovea"] == 0.0
    assert away["settled"] == 0.0 and away["settling_time_s"] > 0.0
    assert away["tool_error_m"] > 0.0  # the trained hand is not the demo


def test_eye_warmup_and_hand_replay_resume_exactly(tmp_path):
    """The eye's actor (its stream and action head) stays as initialised
    through its warm-up while its critic learns; with the hand's replay of past batches (saved
    in the checkpoint) an interrupted run resumes to the same weights."""
    from eyerl.train.bcrl import BCConfig
    from eyerl.train.loading import load_fort

    bt = load("bcrl_train")
    smoke = dataclasses.replace(
        bt.PRESETS["smoke"], iterations=4, checkpoint_every=2, eye_warmup=2, baselines=(),
        bc=BCConfig(epochs=1, minibatch_episodes=1, replay_batches=2),
    )  # fmt: skip
    straight = tmp_path / "straight"
    bt.main(dataclasses.replace(smoke, out=straight))
    first, last = sorted((straight / "checkpoints").iterdir())
    initial = bt.build_fort(smoke)

    def eye(fort) -> torch.Tensor:
        actor = [*fort.eye.parameters(), *fort.eye_logits.parameters()]
        return torch.cat([p.detach().flatten() for p in actor])

    def critic(fort) -> torch.Tensor:
        return torch.cat([p.detach().flatten() for p in fort.eye_value.parameters()])

    def hand(fort) -> torch.Tensor:
        return torch.cat([p.detach().flatten() for p in fort.hand_parameters()])

    at_warmup_end, _ = load_fort(first)
    assert torch.equal(eye(at_warmup_end), eye(initial))
    assert not torch.equal(critic(at_warmup_end), critic(initial))  # the critic warm-up
    assert not torch.equal(hand(at_warmup_end), hand(initial))
    assert not torch.equal(eye(load_fort(last)[0]), eye(initial))  # PPO after the warm-up

    resumed = tmp_path / "resumed"
    shutil.copytree(straight, resumed)
    shutil.rmtree(resumed / "checkpoints" / last.name)
    bt.main(dataclasses.replace(smoke, out=resumed, resume=True))
    assert torch.equal(fort_weights(straight), fort_weights(resumed))


def test_torchrun_two_nodes_gloo_resumes_exactly_on_every_rank(tmp_path):
    # 2 nodes x 1 process on loopback. Interrupted after iteration 2 (and before the baseline),
    # the resumed job ends with the same weights, and each rank's RNG and env streams where
    # the uninterrupted job left them: rank 1's too, whose streams rank 0 saved.
    smoke = ["--preset", "smoke", "--iterations", "4", "--checkpoint-every", "2"]
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    torchrun_two_nodes("bcrl_train.py", *smoke, "--out", str(straight))
    assert (straight / "fixed_gaze" / "checkpoints").is_dir()
    assert any(p.stem == "frames_per_s" for p in (straight / "log").rglob("*.csv"))
    last = sorted((straight / "checkpoints").iterdir())[-1]
    saved = rank_states(last)
    assert int(saved["world_size"]) == 2
    rng0, rng1 = (saved[f"rank{r}"]["rng"]["torch_cpu"] for r in (0, 1))
    assert not torch.equal(rng0, rng1)  # each rank its own stream

    shutil.copytree(straight, resumed)
    shutil.rmtree(resumed / "checkpoints" / last.name)
    shutil.rmtree(resumed / "fixed_gaze")
    torchrun_two_nodes("bcrl_train.py", *smoke, "--out", str(resumed), "--resume")
    assert torch.equal(fort_weights(straight), fort_weights(resumed))
    assert torch.equal(fort_weights(straight / "fixed_gaze"), fort_weights(resumed / "fixed_gaze"))
    again = rank_states(sorted((resumed / "checkpoints").iterdir())[-1])
    for rank in ("rank0", "rank1"):
        assert torch.equal(again[rank]["rng"]["torch_cpu"], saved[rank]["rng"]["torch_cpu"])
        assert torch.equal(again[rank]["env_rng"]["state"], saved[rank]["env_rng"]["state"])


def test_bcrl_smoke_checkpoint_drives_eye_and_arm_on_fakes(tmp_path, monkeypatch):
    # The BC-RL recipe's smoke checkpoint runs unchanged for 100 steps on the real-robot env
    # (simulated eye motors on a virtual CAN bus, a camera rendering a panorama), and its hand's
    # chunks drive a fake arm through the chunk follower, within the joint speed limit.
    monkeypatch.syspath_prepend(str(RECIPES))
    bt = load("bcrl_train")
    run = tmp_path / "run"
    bt.main(dataclasses.replace(bt.PRESETS["smoke"], out=run, iterations=1, baselines=()))
    assert (run / "hand.json").exists()
    deploy = load("deploy")
    follower = deploy.ChunkFollowerConfig(max_joint_speed=0.5)
    cfg = deploy.DeployConfig(
        eye=run, backend="fake", steps=100, pace=False, hand_delay=0.0, follower=follower
    )
    arms = []
    real_fake_arm = deploy.FakeArm

    def recording_arm(*args, **kwargs):
        arms.append(real_fake_arm(*args, **kwargs))
        return arms[-1]

    monkeypatch.setattr(deploy, "FakeArm", recording_arm)
    record = deploy.main(cfg)
    gazes = record.gazes
    assert len(gazes) == 100
    assert len({(round(a, 3), round(e, 3)) for a, e in gazes}) > 5  # the eye moved
    (arm,) = arms
    assert record.chunks_sent == 100  # no pause: a chunk every step
    assert arm.events.count("servo") > 10 and arm.events[-1] == "stop"
    moved = np.abs(record.joints[-1] - record.joints[0]).max()
    assert moved > 1e-4  # the hand's chunks moved the arm
    assert arm.max_speed <= 0.5 + 1e-9  # ... never faster than the clamp
    # The hand starts from the demos' mean state and stays in the demonstrated workspace.
    spec = deploy.load_hand_spec(run)
    lower = np.asarray(spec.codec.stats.absolute.min[:6]) - cfg.driver.workspace_margin
    upper = np.asarray(spec.codec.stats.absolute.max[:6]) + cfg.driver.workspace_margin
    positions = np.array(arm.positions)
    assert (positions >= lower - 1e-9).all() and (positions <= upper + 1e-9).all()
    # Ctrl-C mid-run ends the loop with every motor stopped: the eye's two and the arm.
    sims = []
    on_can = deploy.SimulatedMotors.on_can

    def recording_motors(*args, **kwargs):
        sims.append(on_can(*args, **kwargs))
        return sims[-1]

    monkeypatch.setattr(deploy.SimulatedMotors, "on_can", staticmethod(recording_motors))
    steps = []

    def interrupt(td, step, joints):
        steps.append((step, joints is not None, td["pyramid"].shape[1]))
        if step == 19:
            raise KeyboardInterrupt

    record = deploy.main(cfg, hook=interrupt)
    assert len(record.gazes) == 20 and steps[-1] == (19, True, 2)
    assert arms[-1].events[-1] == "stop"
    (sim,) = sims
    for motor in (1, 2):
        last_velocity = sim.received(motor, CommandKind.VELOCITY)[-1].time
        assert sim.received(motor, CommandKind.STOP, since=last_velocity)


def test_pick_place_runs_and_reports_its_stages(tmp_path):
    """BC-RL on pick_place demos (the smoke model and budget): the evaluation splits the
    metrics at the grasp, and a scripted oracle eye that tracks the stage's object reaches B
    after every grasp. The 3 s demos end 0.5 s after their timeline, so each 38-step clip
    holds its grasp (at 1.3-1.4 s)."""
    bt = load("bcrl_train")
    synth = dataclasses.replace(
        bt.PRESETS["cpu-pick-place"].synth, episodes=2, seconds=3.0, width=256, chunk_length=6,
        start_hold_s=(0.2, 0.3), move_time_s=0.8, grasp_s=0.3,
    )  # fmt: skip
    playback = dataclasses.replace(bt.PRESETS["smoke"].playback, episode_steps=40, paused_steps=2)
    smoke = dataclasses.replace(
        bt.PRESETS["smoke"], synth=synth, playback=playback, out=tmp_path / "run",
        baselines=("oracle",),
    )  # fmt: skip
    bt.main(smoke)
    assert (
        json.loads((tmp_path / "run" / "config.json").read_text())["synth"]["task"] == "pick_place"
    )
    ev = load("evaluate")
    out = tmp_path / "eval"
    argv = [
        "bcrl",
        "--checkpoint",
        str(tmp_path / "run"),
        "--data",
        str(tmp_path / "run" / "data" / "train"),
    ]
    assert ev.main([*argv, "--out", str(out), "--episodes", "2", "--batch-size", "2"]) == 0
    results = json.loads((out / "results.json").read_text())
    oracle, policy = results["oracle"], results["policy"]
    for row in (oracle, policy):
        assert {"target_in_view_pick", "target_in_view_place", "tool_error_m_place"} <= set(row)
    assert oracle["reached_place"] == 1.0 and oracle["grasp_to_place_s"] < 0.5
    assert oracle["target_in_view_pick"] > 0.9 and oracle["target_in_view_place"] > 0.9
