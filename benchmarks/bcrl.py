"""BC-RL iteration throughput: env steps per second of collection, the eye's PPO update and the
hand's BC update, and of a whole iteration, with the recipe's own builders.

Usage:
    python benchmarks/bcrl.py                                   # cpu-demo on CPU
    python benchmarks/bcrl.py --preset paper --random-backbone  # on a GPU (no weights needed)

Workload: recipes/bcrl_train.py's preset (cpu-demo: B = 16 envs x 130-step episodes of a
synthetic reach dataset on the Jordan Pond panorama, the cpu-bcrl FoRT with its flat readouts
(the hand's: world poolings), 10 PPO epochs and 2 BC epochs over the batch and the kept ones
(up to 8, filled by the warm-up iterations)), ``--iterations`` timed iterations after
``--warmup`` ones. "now" is the preset; "before" (``--compare``, the default) is the same run on
the path before the fast one (features rendered and cached by crop content at every step,
minibatches of whole episodes), timed in the same run; the last JSON line has their ratio.
The paper target is 7M env steps in under 2 hours on one H100: 972 env steps/s. Prints a
Markdown table, then, as its last line, one JSON object with the figures.
"""

from __future__ import annotations

import dataclasses
import gc
import importlib.util
import json
import statistics
import subprocess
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
    warmup: int | None = None
    """Untimed iterations first (None: the hand's replay size, so BC runs at its steady-state
    cost over the kept batches; at least 1, which fills the feature cache)."""
    episodes: int = 16
    """Episodes of the synthetic dataset written for the run (fewer than the preset's: faster)."""
    random_backbone: bool = False
    """Random backbone weights (the paper's DINOv2 needs local weights otherwise)."""
    device: str | None = None
    """Override the preset's device."""
    nproc: int = 2
    """Processes of the "now" run (torchrun DDP on this machine, each with the preset's
    threads, B environments each): 2 uses both cores of a 2-core machine. "before" runs alone
    in one process, as the path before the fast one did."""
    worker: Path | None = None
    """Internal: this process is a rank of the "now" run; rank 0 writes its timings here."""
    run_dir: Path | None = None
    """Internal: the run directory (default: a new temporary one)."""
    compare: bool = True
    """Also time the preset as it was before the fast path ("before": features rendered and
    cached by crop content at every step, minibatches of whole episodes), in the same run."""


def before_fast_path(run):
    """``run`` as cpu-demo ran before the fast path (main at d05ef71, 333 env steps/s then):
    features rendered and cached by crop content at every step; PPO 10 epochs and BC 2 epochs
    (over the batch and the last 8 kept), all in minibatches of 2 whole episodes; 1 process."""
    return dataclasses.replace(
        run, playback=dataclasses.replace(run.playback, features="cache"),
        ppo=dataclasses.replace(run.ppo, epochs=10, minibatch_episodes=2, minibatch_frames=0),
        bc=dataclasses.replace(
            run.bc, epochs=2, minibatch_episodes=2, minibatch_frames=0, replay_batches=8
        ),
    )  # fmt: skip


def warmup_of(run, cfg: Config) -> int:
    return max(1, run.bc.replay_batches if cfg.warmup is None else cfg.warmup)


def _recipe():
    spec = importlib.util.spec_from_file_location("bcrl_train", RECIPE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bcrl_train"] = module
    spec.loader.exec_module(module)
    return module


def measure(bt, run, cfg: Config, ctx=None) -> dict[str, float]:
    """Median seconds per iteration of each part (collect, ppo, bc, iteration) and the seconds
    spent building the env (the lattice tables, when not cached yet); ``ctx`` the DDP job."""
    from eyerl.train.distributed import DistContext

    ctx = ctx or DistContext()
    t_build = time.perf_counter()
    data = bt.prepare_data(run, is_main=ctx.is_main)
    ctx.barrier()
    parts = bt.build(run, ctx, data)
    build_s = time.perf_counter() - t_build
    sync = torch.cuda.synchronize if torch.device(run.device).type == "cuda" else (lambda: None)
    times: dict[str, list[float]] = {"collect": [], "ppo": [], "bc": [], "iteration": []}
    batches = iter(parts.collector)
    warmup = warmup_of(run, cfg)
    for i in range(warmup + cfg.iterations):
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
        if i >= warmup:
            spans = (t1 - t0, t2 - t1, t3 - t2, t3 - t0)
            for key, span in zip(times, spans, strict=True):
                times[key].append(span)
        ctx.barrier()  # every rank's iteration ends before the next is timed
    parts.collector.shutdown()
    return {**{k: statistics.median(v) for k, v in times.items()}, "build": build_s}


def measure_ddp(run, cfg: Config) -> dict[str, float]:
    """:func:`measure` in ``cfg.nproc`` torchrun processes on this machine (rank 0's timings)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "times.json"
        argv = [
            sys.executable, "-m", "torch.distributed.run", "--standalone",
            f"--nproc-per-node={cfg.nproc}", __file__, "--preset", cfg.preset,
            "--iterations", str(cfg.iterations), "--episodes", str(cfg.episodes),
            "--worker", str(out), "--run-dir", str(run.out),
            *(["--warmup", str(cfg.warmup)] if cfg.warmup is not None else []),
            *(["--random-backbone"] if cfg.random_backbone else []),
            *(["--device", cfg.device] if cfg.device else []),
        ]  # fmt: skip
        subprocess.run(argv, check=True)
        return json.loads(out.read_text())


def worker(bt, run, cfg: Config) -> None:
    """One rank of the "now" run: time it; rank 0 writes the timings to ``cfg.worker``."""
    from eyerl.train.distributed import init_distributed, shutdown_distributed

    ctx = init_distributed(run.device)
    try:
        times = measure(bt, run, cfg, ctx)
    finally:
        shutdown_distributed(ctx)
    if ctx.is_main:
        assert cfg.worker is not None
        cfg.worker.write_text(json.dumps(times))


def main(cfg: Config) -> dict:
    bt = _recipe()
    from eyerl.models import PRESETS as MODELS

    run = bt.PRESETS[cfg.preset]
    out = cfg.run_dir or Path(tempfile.mkdtemp(prefix="bench_bcrl_"))
    run = dataclasses.replace(
        run, out=out, eval_sets=False, synth=dataclasses.replace(run.synth, episodes=cfg.episodes),
        iterations=warmup_of(run, cfg) + cfg.iterations, device=cfg.device or run.device,
    )  # fmt: skip
    if cfg.random_backbone:
        model = MODELS[run.model]
        MODELS[run.model] = dataclasses.replace(
            model, backbone=dataclasses.replace(model.backbone, pretrained=False)
        )
    if run.threads > 0:
        torch.set_num_threads(run.threads)
    if cfg.worker is not None:
        worker(bt, run, cfg)
        return {}
    runs = {"now": run}
    if cfg.compare:
        runs = {"before": before_fast_path(run), **runs}
    med = {
        name: measure_ddp(r, cfg) if name == "now" and cfg.nproc > 1 else measure(bt, r, cfg)
        for name, r in runs.items()
    }
    ranks = {"before": 1, "now": cfg.nproc}
    frames_of = {n: run.batch_size * run.playback.episode_steps * ranks[n] for n in runs}
    frames = frames_of["now"]
    steps_per_s = {
        n: {k: frames_of[n] / v for k, v in m.items() if k != "build"} for n, m in med.items()
    }
    hours = PAPER_STEPS / steps_per_s["now"]["iteration"] / 3600
    device = torch.cuda.get_device_name() if torch.device(run.device).type == "cuda" else "CPU"
    print(
        f"BC-RL iteration, preset {cfg.preset} (model {run.model}), B={run.batch_size} x "
        f"{run.playback.episode_steps} steps per process, {device}, {torch.get_num_threads()} "
        f"threads per process; before: 1 process, now: {cfg.nproc}\n"
    )
    names = list(runs)
    print("| part | " + " | ".join(f"{n}: s / it | {n}: env steps/s" for n in names) + " |")
    print("|---|" + "---:|---:|" * len(names))
    for key in ("collect", "ppo", "bc", "iteration"):
        cells = [f"{med[n][key]:.2f} | {steps_per_s[n][key]:,.0f}" for n in names]
        print(f"| {key} | " + " | ".join(cells) + " |")
    print("\nsetup s (the lattice tables, once; cached after): " + ", ".join(
        f"{n} {med[n]['build']:.0f}" for n in names
    ))  # fmt: skip
    print(f"7M env steps (the paper's budget) at this pace: {hours:.1f} h (target < 2 h)\n")
    result = {
        "preset": cfg.preset,
        "model": run.model,
        "device": device,
        "frames_per_iteration": frames,
        "processes": cfg.nproc,
        **{f"{k}_s": round(v, 3) for k, v in med["now"].items()},
        **{f"{k}_steps_per_s": round(v, 1) for k, v in steps_per_s["now"].items()},
        "hours_for_7M_steps": round(hours, 2),
    }
    if cfg.compare:
        old = steps_per_s["before"]
        result["before_iteration_steps_per_s"] = round(old["iteration"], 1)
        result["ratio"] = round(steps_per_s["now"]["iteration"] / old["iteration"], 2)
        print(f"now / before (whole iteration): {result['ratio']:.2f}x\n")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main(tyro.cli(Config))
