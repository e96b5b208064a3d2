"""BC-RL iteration throughput: env steps per second of collection, the eye's PPO update and the
hand's BC update, and of a whole iteration, with the recipe's own builders.

Usage:
    python benchmarks/bcrl.py                                   # cpu-demo on CPU
    python benchmarks/bcrl.py --preset paper --random-backbone  # on a GPU (no weights needed)

Workload: recipes/bcrl_train.py's preset (cpu-demo: B = 16 envs x 130-step episodes of a
synthetic reach dataset on the Jordan Pond panorama, the cpu-bcrl FoRT with its flat readouts
(the hand's: world poolings), 10 PPO epochs and 2 BC epochs over the batch and the kept ones
(up to 8; fewer in a short benchmark), all in minibatches of 2 episodes),
``--iterations`` timed iterations after ``--warmup`` ones (the first fill the feature cache).
The paper target is 7M env steps in under 2 hours on one H100: 972 env steps/s. Prints a
Markdown table, then, as its last line, one JSON object with the figures.
"""

from __future__ import annotations

import dataclasses
import gc
import importlib.util
import json
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "bcrl_train.py"
PAPER_STEPS, PAPER_HOURS = 7_000_000, 2.0


@dataclass(frozen=True)
class Config:
    preset: str = "cpu-demo"
    iterations: int = 3
    """Timed iterations."""
    warmup: int = 1
    episodes: int = 16
    """Episodes of the synthetic dataset written for the run (fewer than the preset's: faster)."""
    random_backbone: bool = False
    """Random backbone weights (the paper's DINOv2 needs local weights otherwise)."""
    device: str | None = None
    """Override the preset's device."""


def _recipe():
    spec = importlib.util.spec_from_file_location("bcrl_train", RECIPE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bcrl_train"] = module
    spec.loader.exec_module(module)
    return module


def main(cfg: Config) -> dict:
    bt = _recipe()
    from eyerl.models import PRESETS as MODELS
    from eyerl.train.distributed import DistContext

    run = bt.PRESETS[cfg.preset]
    out = Path(tempfile.mkdtemp(prefix="bench_bcrl_"))
    run = dataclasses.replace(
        run, out=out, eval_sets=False, synth=dataclasses.replace(run.synth, episodes=cfg.episodes),
        iterations=cfg.warmup + cfg.iterations, device=cfg.device or run.device,
    )  # fmt: skip
    if cfg.random_backbone:
        model = MODELS[run.model]
        MODELS[run.model] = dataclasses.replace(
            model, backbone=dataclasses.replace(model.backbone, pretrained=False)
        )
    if run.threads > 0:
        torch.set_num_threads(run.threads)
    ctx = DistContext()
    parts = bt.build(run, ctx, bt.prepare_data(run, is_main=True))
    sync = torch.cuda.synchronize if torch.device(run.device).type == "cuda" else (lambda: None)
    times: dict[str, list[float]] = {"collect": [], "ppo": [], "bc": [], "iteration": []}
    batches = iter(parts.collector)
    for i in range(cfg.warmup + cfg.iterations):
        sync()
        t0 = time.perf_counter()
        batch = next(batches)
        sync()
        t1 = time.perf_counter()
        if parts.eye_learner is not None:
            parts.eye_learner.update(batch)
        sync()
        t2 = time.perf_counter()
        parts.hand_learner.update(batch)
        sync()
        t3 = time.perf_counter()
        del batch
        gc.collect()
        if i >= cfg.warmup:
            spans = (t1 - t0, t2 - t1, t3 - t2, t3 - t0)
            for key, span in zip(times, spans, strict=True):
                times[key].append(span)
    parts.collector.shutdown()

    frames = parts.frames
    med = {k: statistics.median(v) for k, v in times.items()}
    steps_per_s = {k: frames / v for k, v in med.items()}
    hours = PAPER_STEPS / steps_per_s["iteration"] / 3600
    device = torch.cuda.get_device_name() if torch.device(run.device).type == "cuda" else "CPU"
    print(
        f"BC-RL iteration, preset {cfg.preset} (model {run.model}), B={run.batch_size} x "
        f"{run.playback.episode_steps} steps, {device}, {torch.get_num_threads()} threads\n"
    )
    print("| part | s / iteration | env steps/s |")
    print("|---|---:|---:|")
    for key in times:
        print(f"| {key} | {med[key]:.2f} | {steps_per_s[key]:,.0f} |")
    print(f"\n7M env steps (the paper's budget) at this pace: {hours:.1f} h (target < 2 h)\n")
    result = {
        "preset": cfg.preset,
        "model": run.model,
        "device": device,
        "frames_per_iteration": frames,
        **{f"{k}_s": round(v, 3) for k, v in med.items()},
        **{f"{k}_steps_per_s": round(v, 1) for k, v in steps_per_s.items()},
        "hours_for_7M_steps": round(hours, 2),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main(tyro.cli(Config))
