"""BC-RL evaluation on held-out demos: does the eye look where the hand needs it to?

For the trained policy and each baseline, whole episodes of held-out demo playback are rolled
out (sampled eye actions, as in training) and scored on their non-paused steps:

- ``target_in_view``: share of steps with the demo's target inside the eye's full view (the
  widest pyramid level); ``target_in_fovea``: inside the smallest level;
- ``tool_error_m``: the hand's FK tool error, the mean distance (m) between predicted and
  demonstrated tool0 positions over the chunk's valid rows; ``final_tool_error_m``: at the
  chunk's last valid row; ``frechet_m``: the hand reward's path distance;
- ``settling_time_s``: after the target jumps, the time until it is in view for
  ``settle_steps`` consecutive steps (jumps it never settles after count as the time left in
  the episode); ``settled``: the share of jumps it settles after.

Two-stage tasks (the synthetic ``pick_place`` demos: the target is A, the object to pick, until
the gripper closes, then B, where it goes; see :mod:`eyerl.data.synth`) also get the metrics of
each stage, suffixed ``_pick`` (before the target's first jump) and ``_place`` (after it):
``target_in_view``, ``target_in_fovea`` and ``tool_error_m``; ``reached_place``: the share of
episodes with a grasp whose gaze then reaches B (in view for ``settle_steps`` steps), and
``grasp_to_place_s``: the mean time from the grasp to that, over those episodes.

Methods: "policy" (the run's eye and hand), "random_eye" (the run's hand with uniformly random
eye actions), and the baselines trained beside it in the run directory (RUN_DIR/fixed_gaze: a
hand trained with the eye frozen at neutral; RUN_DIR/exo: the eye held on the workspace;
RUN_DIR/no_fovea: the non-foveal model; RUN_DIR/random_eye_bc: a hand trained beside a random eye).

With ``video`` set, the policy's rollout on one held-out episode is also written as an MP4, the
hand's predicted and the demonstrated tool paths drawn over the eye's view
(:func:`eyerl.eval.video.write_bcrl_rollout`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type

from eyerl.data import DemoDataset
from eyerl.envs import ACTION_SETS
from eyerl.eval.report import markdown_table, save_figure, write_results
from eyerl.eval.video import write_bcrl_rollout
from eyerl.models.fort import FoRT
from eyerl.rewards.hand import masked_path_distance
from eyerl.train.bcrl import (
    PlaybackConfig,
    bcrl_eye,
    bcrl_hand,
    fixed_gaze_eye,
    hand_reward_of,
    make_bcrl_env,
    target_visibility,
)
from eyerl.train.checkpoint import latest
from eyerl.train.loading import load_fort, run_dir_of
from eyerl.train.preflight import check_positive

#: Baseline run directories (inside the policy's run directory) and their eyes.
BASELINE_DIRS = ("fixed_gaze", "exo", "no_fovea", "random_eye_bc", "oracle")


@dataclass(frozen=True)
class BCRLEval:
    """BC-RL on held-out demos: the policy vs a random eye and the trained baselines."""

    checkpoint: Path
    """The policy's run directory (its latest checkpoint) or a checkpoint path."""
    data: Path
    """Held-out demo dataset (e.g. RUN_DIR/data/heldout, or demos on an unseen background)."""
    out: Path
    """Where results.json, results.md and results.png go."""
    episodes: int = 32
    """Episodes per method (rounded up to whole batches)."""
    batch_size: int = 16
    seed: int = 0
    settle_steps: int = 3
    """Consecutive in-view steps that count as settled."""
    threads: int = 1
    """Torch CPU threads (0: torch's default); one avoids oversubscription on shared CPUs."""
    video: Path | None = None
    """Also write an MP4 of the policy on one held-out episode here (FILE.mp4)."""
    stages: bool | None = None
    """Report the pick and place stages' metrics; None: if the run's synthetic task is
    "pick_place"."""

    def __post_init__(self) -> None:
        check_positive(self, "episodes", "batch_size", "settle_steps")


@dataclass
class Rollouts:
    """Per-step records of a method's episodes, [E, T] (E episodes of T steps)."""

    view: Tensor
    fovea: Tensor
    live: Tensor
    tool_error: Tensor
    final_error: Tensor
    frechet: Tensor
    jumps: Tensor


def load_run(path: str | Path) -> tuple[FoRT, dict[str, Any], PlaybackConfig]:
    """A BC-RL run's model (eval mode), its config and its playback settings."""
    fort, run = load_fort(path)
    if run.get("recipe") != "bcrl":
        raise ValueError(f"{path}: not a BC-RL run (its config.json says {run.get('recipe')!r})")
    return fort, run, PlaybackConfig(**run["playback"])


def rollout(
    fort: FoRT,
    run: dict[str, Any],
    playback: PlaybackConfig,
    cfg: BCRLEval,
    eye: str | TensorDictModuleBase,
    hand: TensorDictModuleBase | None = None,
) -> Rollouts:
    """Roll ``fort``'s hand out on ``cfg.data`` with the eye ``eye`` and record every step.

    ``eye`` is "policy", "random", a scripted eye's name ("fixed_gaze", "exo", "oracle") or a
    module of its own (``gaze_angles`` -> ``action``). ``hand`` scores the steps (default:
    ``fort``'s hand); the env's reward hand is always ``fort``'s."""
    torch.manual_seed(cfg.seed)
    env = make_bcrl_env(
        cfg.data, fort, playback, batch_size=cfg.batch_size, action_set=run["action_set"],
        seed=cfg.seed,
    )  # fmt: skip
    hand = bcrl_hand(fort, env) if hand is None else hand
    policy: Any
    if isinstance(eye, TensorDictModuleBase):
        policy = eye
    elif eye == "policy":
        policy = bcrl_eye(fort, env).get_policy_operator()
    elif eye == "random":
        policy = RandomPolicy(env.action_spec)
    else:
        policy = fixed_gaze_eye(eye, ACTION_SETS[run["action_set"]])
    reward = hand_reward_of(env)
    rounds = -(-cfg.episodes // cfg.batch_size)
    records: list[dict[str, Tensor]] = []
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(rounds):
            td = env.rollout(
                playback.episode_steps, policy, break_when_any_done=False, auto_reset=True
            )
            records.append(score_steps(td, fort, hand, reward))
    env.close()
    return Rollouts(**{k: torch.cat([r[k] for r in records]) for k in records[0]})


def score_steps(td: TensorDictBase, fort: FoRT, hand, reward) -> dict[str, Tensor]:
    """Per-step scores of one [B, T] rollout, on the observations the actions were taken from
    (the fields of :class:`Rollouts`); ``hand`` writes "hand_chunk", ``reward`` is the env's
    :class:`eyerl.rewards.HandReward` (its tool paths)."""
    chunk = hand(td.copy())["hand_chunk"]
    valid = td["demo_chunk_valid"]
    joints = td["demo_joints"]
    paths = reward.paths(torch.stack((chunk, td["demo_chunk"])), joints.expand(2, *joints.shape))
    pred, demo = paths.unbind(0)
    err = (pred - demo).norm(dim=-1)  # (B, T, K)
    n = valid.sum(-1)
    last = (n - 1).clamp_min(0)
    view, fovea = target_visibility(td, fort.config.pyramid)
    target = td["target_direction"]
    jumps = torch.zeros_like(view)
    jumps[:, 1:] = (target[:, 1:] - target[:, :-1]).norm(dim=-1) > 1e-6
    paused = td["paused"].squeeze(-1)
    return {
        "view": view,
        "fovea": fovea,
        "live": ~paused & (n > 0),
        "tool_error": (err * valid).sum(-1) / n.clamp_min(1),
        "final_error": err.gather(-1, last.unsqueeze(-1)).squeeze(-1),
        "frechet": masked_path_distance(pred, demo, valid, "frechet"),
        "jumps": jumps & ~paused,
    }


def _settling(
    view: np.ndarray, jumps: np.ndarray, settle_steps: int
) -> list[tuple[int, int | None]]:
    """For every jump of [E, T] ``jumps``: (its step, the steps until the target is in view for
    ``settle_steps`` consecutive steps, or None if it never is)."""
    out: list[tuple[int, int | None]] = []
    for e, t in zip(*np.nonzero(jumps), strict=True):
        run, steps = 0, None
        for s in range(t, view.shape[1]):
            run = run + 1 if view[e, s] else 0
            if run >= settle_steps:
                steps = s - settle_steps + 1 - t
                break
        out.append((int(t), steps))
    return out


def summarize(
    r: Rollouts, step_s: float, settle_steps: int = 3, stages: bool = False
) -> dict[str, float]:
    """The metrics of the module docstring from one method's rollouts (``stages``: also the
    pick and place stages')."""

    def mean(x: Tensor, where: Tensor = r.live) -> float:
        return float((x.double() * where).sum() / where.sum().clamp_min(1))

    def average(values: list[float]) -> float:
        return float(np.mean(values)) if values else float("nan")

    view = r.view.numpy()
    settling = _settling(view, r.jumps.numpy(), settle_steps)
    table = {
        "target_in_view": mean(r.view),
        "target_in_fovea": mean(r.fovea),
        "tool_error_m": mean(r.tool_error),
        "final_tool_error_m": mean(r.final_error),
        "frechet_m": mean(r.frechet),
        # Jumps it never settles after count as the time left in the episode.
        "settling_time_s": average(
            [(view.shape[1] - t if s is None else s) * step_s for t, s in settling]
        ),
        "settled": average([float(s is not None) for _, s in settling]),
        "steps": float(r.live.sum()),
    }
    if stages:
        stage = r.jumps.long().cumsum(-1)  # the target's jumps so far: 0 before the grasp
        for name, where in (("pick", stage == 0), ("place", stage >= 1)):
            live = r.live & where
            table[f"target_in_view_{name}"] = mean(r.view, live)
            table[f"target_in_fovea_{name}"] = mean(r.fovea, live)
            table[f"tool_error_m_{name}"] = mean(r.tool_error, live)
        first = r.jumps & (stage == 1)  # the grasp: the target's first jump
        grasps = _settling(view, first.numpy(), settle_steps)
        reached = [s * step_s for _, s in grasps if s is not None]
        table["reached_place"] = average([float(s is not None) for _, s in grasps])
        table["grasp_to_place_s"] = average(reached)
    return table


def evaluate_bcrl(cfg: BCRLEval) -> dict[str, dict[str, float]]:
    """Evaluate the policy, the random eye and every baseline found in the run directory;
    writes DIR/results.json, DIR/results.md and DIR/results.png. Returns the table."""
    fort, run, playback = load_run(cfg.checkpoint)
    ds = DemoDataset.open(cfg.data)
    step_s = playback.speedup / ds.meta.fps
    stages = cfg.stages
    if stages is None:
        stages = (run.get("synth") or {}).get("task") == "pick_place"
    methods: dict[str, tuple[FoRT, dict[str, Any], PlaybackConfig, str]] = {
        "policy": (fort, run, playback, "policy"),
        "random_eye": (fort, run, playback, "random"),
    }
    run_dir = run_dir_of(cfg.checkpoint)
    for name in BASELINE_DIRS:
        if (run_dir / name / "checkpoints").is_dir():
            b_fort, b_run, b_play = load_run(run_dir / name)
            methods[name] = (b_fort, b_run, b_play, b_run["eye"])
    table, sources = {}, {}
    for name, (m_fort, m_run, m_play, eye) in methods.items():
        # Every method plays the held-out demos the same way (the policy run's timing).
        m_play = dataclasses.replace(
            m_play, episode_steps=playback.episode_steps, paused_steps=playback.paused_steps,
            speedup=playback.speedup,
        )  # fmt: skip
        rollouts = rollout(m_fort, m_run, m_play, cfg, eye)
        table[name] = summarize(rollouts, step_s, cfg.settle_steps, stages)
        sources[name] = str(latest(run_dir if name in ("policy", "random_eye") else run_dir / name))
    if "fixed_gaze" in table:
        ratio = table["policy"]["tool_error_m"] / max(table["fixed_gaze"]["tool_error_m"], 1e-12)
        table["policy"]["tool_error_vs_fixed_gaze"] = ratio
    meta = {
        "data": str(cfg.data),
        "episodes_per_method": -(-cfg.episodes // cfg.batch_size) * cfg.batch_size,
        "seed": cfg.seed,
        "step_s": step_s,
        "checkpoints": sources,
        "eye_actions": "sampled",
    }
    write_results(cfg.out, table, meta)
    plot_results(cfg.out / "results.png", table)
    if cfg.video is not None:
        write_policy_video(fort, run, playback, cfg)
    return table


def write_policy_video(
    fort: FoRT, run: dict[str, Any], playback: PlaybackConfig, cfg: BCRLEval
) -> Path:
    """The policy's rollout video on one episode of ``cfg.data`` at ``cfg.video`` (sampled eye
    actions, as in the metrics)."""
    assert cfg.video is not None
    torch.manual_seed(cfg.seed)
    env = make_bcrl_env(
        cfg.data, fort, playback, batch_size=1, action_set=run["action_set"], seed=cfg.seed
    )
    eye = bcrl_eye(fort, env).get_policy_operator()
    try:
        return write_bcrl_rollout(env, eye, bcrl_hand(fort, env), cfg.video)
    finally:
        env.close()


def plot_results(path: Path, table: dict[str, dict[str, float]], title: str = "") -> Path:
    """Bars per method: target in view / in fovea (left), tool errors in cm (right); with
    error bars where the table holds ``<metric>_std`` (e.g. over training seeds)."""
    names = list(table)
    x = np.arange(len(names))

    def bars(ax, offset: float, key: str, label: str, scale: float = 1.0) -> None:
        std = [scale * table[n].get(f"{key}_std", 0.0) for n in names]
        ax.bar(x + offset, [scale * table[n][key] for n in names], 0.4, label=label,
               yerr=std if any(std) else None, capsize=3)  # fmt: skip

    fig, (a, b) = plt.subplots(1, 2, figsize=(4 + 1.6 * len(names), 4))
    bars(a, -0.2, "target_in_view", "in view")
    bars(a, 0.2, "target_in_fovea", "in fovea")
    a.set_ylim(0, 1)
    a.set_title(f"target visibility (non-paused steps){title}")
    bars(b, -0.2, "tool_error_m", "mean", 100)
    bars(b, 0.2, "final_tool_error_m", "final", 100)
    b.set_ylabel("cm")
    b.set_title("hand tool error")
    for ax in (a, b):
        ax.set_xticks(x, names, rotation=20)
        ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)


def main(cfg: BCRLEval) -> int:
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    table = evaluate_bcrl(cfg)
    print(markdown_table(table))
    print(f"results: {cfg.out / 'results.json'}")
    print(json.dumps({k: {m: round(v, 4) for m, v in r.items()} for k, r in table.items()}))
    return 0
