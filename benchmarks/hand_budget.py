"""How fast the BC-RL hand learns under each BC setting, on the same rollouts of a scripted eye.

Usage:
    python benchmarks/hand_budget.py                          # oracle eye, the settings below
    python benchmarks/hand_budget.py --eye fixed_gaze --iterations 60

Workload: recipes/bcrl_train.py's preset (cpu-demo): ``--batches`` batches (16 envs x 130
steps) of its synthetic training demos collected once by a scripted eye ("oracle": it tracks the
target; "fixed_gaze": held at neutral, the target never in view), then, for each BC setting, a
fresh hand (the preset's initial weights) trained for ``--iterations`` updates on those batches
in turn, as in the recipe's loop (one process: the updates of one rank). The score is the tool
error (m) on a validation set, demos with synth seed 500 (the recipe's held-out sets use the
training seed + 1000 and are never used here), played by the same scripted eye; "hold still"
(the current pose repeated over the chunk) is its reference. Prints one row per setting and, as
its last line, a JSON object with the figures.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro
from tensordict import TensorDictBase

from eyerl.data import write_synth_dataset
from eyerl.data.lerobot_demos import open_demos
from eyerl.envs import ACTION_SETS
from eyerl.eval.bcrl import score_steps
from eyerl.train.bcrl import (
    BCConfig,
    HandLearner,
    bcrl_hand,
    fixed_gaze_eye,
    hand_reward_of,
    make_bcrl_env,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bcrl import _recipe  # benchmarks/bcrl.py's loader of recipes/bcrl_train.py

#: name -> the BC settings (over the preset's): before the change, and the steps it took.
SETTINGS = {
    "2080 steps, lr 1e-3": BCConfig(epochs=2, minibatch_frames=2080, replay_batches=2),
    "260 steps, lr 1e-3": BCConfig(epochs=2, minibatch_frames=260, replay_batches=2),
    "260 steps, lr 2e-3": BCConfig(epochs=2, minibatch_frames=260, replay_batches=2, lr=2e-3),
    "260 steps, lr 2e-3, 1 epoch": BCConfig(
        epochs=1, minibatch_frames=260, replay_batches=2, lr=2e-3
    ),
}


@dataclass(frozen=True)
class Config:
    eye: str = "oracle"
    """The scripted eye of every rollout: "oracle" or "fixed_gaze"."""
    preset: str = "cpu-demo"
    batches: int = 60
    """Training batches collected once (each 16 x 130 steps)."""
    iterations: int = 120
    """BC updates per setting (the preset's budget: 120)."""
    validation_batches: int = 2
    out: Path | None = None
    """Where the demos go (default: a temporary folder)."""


def rollouts(cfg, env, eye: str, n: int) -> list[TensorDictBase]:
    """``n`` batches of ``env`` played by the scripted ``eye`` (whole episodes)."""
    policy = fixed_gaze_eye(eye, ACTION_SETS[cfg.action_set])
    with torch.no_grad():
        return [
            env.rollout(
                cfg.playback.episode_steps, policy, break_when_any_done=False, auto_reset=True
            ).exclude("next")
            for _ in range(n)
        ]


class HoldStill:
    """A scripted hand: the current pose repeated over the whole chunk."""

    def __init__(self, codec) -> None:
        self.codec = codec

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        q = td["demo_joints"]
        k = td["demo_chunk"].shape[-2]
        td["hand_chunk"] = self.codec.encode(q.unsqueeze(-2).expand(*q.shape[:-1], k, -1), q)
        return td


def tool_error(fort, hand, env, batches: list[TensorDictBase]) -> float:
    """Mean tool error (m) of ``hand`` over the batches' live steps, scored as
    ``evaluate.py bcrl`` scores them (:func:`eyerl.eval.bcrl.score_steps`)."""
    reward = hand_reward_of(env)
    with torch.no_grad():
        scores = [score_steps(td, fort, hand, reward) for td in batches]
    return float(torch.cat([s["tool_error"][s["live"]] for s in scores]).mean())


def main(cfg: Config) -> dict:
    torch.set_num_threads(1)
    bt = _recipe()  # recipes/bcrl_train.py, loaded as benchmarks/bcrl.py does
    with tempfile.TemporaryDirectory() as tmp:
        root = cfg.out or Path(tmp)
        run = dataclasses.replace(
            bt.PRESETS[cfg.preset], eye=cfg.eye, out=root / "run", video=False, baselines=()
        )
        train, val = root / "train", root / "val"
        if not train.exists():
            write_synth_dataset(run.background, train, run.synth)
        if not val.exists():
            write_synth_dataset(
                run.background, val, dataclasses.replace(run.synth, seed=500, episodes=16)
            )
        fort = bt.build_fort(run)

        def env_of(data: Path, seed: int):
            return make_bcrl_env(
                open_demos(data), fort, run.playback, batch_size=run.batch_size,
                action_set=run.action_set, seed=seed,
            )  # fmt: skip

        train_env, val_env = env_of(train, 0), env_of(val, 7)
        data = rollouts(run, train_env, cfg.eye, cfg.batches)
        check = rollouts(run, val_env, cfg.eye, cfg.validation_batches)
        hold = HoldStill(hand_reward_of(val_env).paths.codec)
        results = {"hold still": {"tool_error_m": tool_error(fort, hold, val_env, check)}}
        print(f"{'setting':32s} tool error (m)   s")
        print(f"{'hold still':32s} {results['hold still']['tool_error_m']:.4f}")
        for name, bc in SETTINGS.items():
            hand_fort = bt.build_fort(dataclasses.replace(run, bc=bc))
            learner = HandLearner(
                bcrl_hand(hand_fort, train_env),
                hand_fort.hand_parameters() + hand_fort.shared_parameters(), bc, cfg.iterations,
            )  # fmt: skip
            t0 = time.perf_counter()
            for i in range(cfg.iterations):
                learner.update(data[i % len(data)])
            seconds = time.perf_counter() - t0
            hand_fort.eval()
            error = tool_error(hand_fort, bcrl_hand(hand_fort, val_env), val_env, check)
            results[name] = {"tool_error_m": error, "update_s": seconds}
            print(f"{name:32s} {error:.4f}          {seconds:.0f}", flush=True)
        val_env.close()
        train_env.close()
    summary = {"eye": cfg.eye, "iterations": cfg.iterations, "results": results}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main(tyro.cli(Config))
