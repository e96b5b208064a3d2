"""BC-RL hand-reward throughput: FK + path distance, batched vs a per-env loop, side by side.

Usage:
    python benchmarks/kinematics_reward.py                  # CPU, plus CUDA when available
    python benchmarks/kinematics_reward.py --batch 16 --chunk 30 --repeats 50

Workload: B = 16 environments, each with a predicted and a demonstrated action chunk of K = 30
UR5e joint configurations (rad). The reward turns both chunks into tool0 paths with forward
kinematics and scores them by their discrete Fréchet distance (the paper) or the one-sided
Chamfer mean (the released code). Two ways to compute it:

- eyerl batched: one FK call for all 2 x B x K configurations, one distance call for all B pairs;
- per-env loop (the released code's habit): for each environment, FK of its two chunks and one
  distance call, in a Python loop.

Both use the same eyerl functions, so the ratio measures batching alone. Throughput is in
chunks per second (B chunks per call). Prints a Markdown table, then, as its last line, one JSON
object with the figures.
"""

from __future__ import annotations

import functools
import json
import math
import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
import tyro
from torch import Tensor

from eyerl.kinematics import UR5e, chamfer_mean, frechet_distance

Distance = Callable[[Tensor, Tensor], Tensor]


@dataclass(frozen=True)
class Config:
    batch: int = 16
    """Environments (chunks per reward call)."""
    chunk: int = 30
    """Joint configurations per action chunk (K)."""
    repeats: int = 30
    """Timed calls per method (median reported)."""
    seed: int = 0


def timeit_interleaved(
    fns: Mapping[str, Callable[[], object]], repeats: int, sync: Callable[[], None] = lambda: None
) -> dict[str, float]:
    """Median seconds per call of each function after two warm-up calls.

    The functions take turns within every round, so a change in machine load hits all of them
    alike and the ratios stay meaningful on a shared machine.
    """
    for fn in fns.values():
        fn()
        fn()
    sync()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            sync()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def reward_batched(arm: UR5e, distance: Distance, pred: Tensor, demo: Tensor) -> Tensor:
    """(B,) rewards (-metres) for joint chunks (B, K, 6): one FK call, one distance call."""
    paths = arm.tool_position(torch.stack((pred, demo)))  # (2, B, K, 3)
    return -distance(paths[0], paths[1])


def reward_loop(arm: UR5e, distance: Distance, pred: Tensor, demo: Tensor) -> Tensor:
    """The same rewards computed one environment at a time."""
    out = []
    for b in range(pred.shape[0]):
        out.append(-distance(arm.tool_position(pred[b]), arm.tool_position(demo[b])))
    return torch.stack(out)


def chunks(cfg: Config, device: torch.device) -> tuple[Tensor, Tensor]:
    """Demo chunks: smooth reaching motions; predictions: the demos plus a smooth error (rad)."""
    g = torch.Generator().manual_seed(cfg.seed)
    home = torch.tensor([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
    start = home + 0.5 * torch.randn(cfg.batch, 1, 6, generator=g)
    velocity = 0.3 * torch.randn(cfg.batch, 1, 6, generator=g)  # rad/s over a 1 s chunk
    t = torch.linspace(0, 1, cfg.chunk)[None, :, None]
    demo = start + velocity * t
    pred = demo + 0.05 * torch.randn(cfg.batch, 1, 6, generator=g) * t
    return pred.to(device), demo.to(device)


def main(cfg: Config) -> None:
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    rows: list[tuple[str, str, str, float]] = []  # device, distance, method, chunks/s
    for dev in devices:
        sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
        arm = UR5e(device=dev, dtype=torch.float32)
        pred, demo = chunks(cfg, dev)
        for dist_name, distance in (("frechet", frechet_distance), ("chamfer", chamfer_mean)):
            with torch.no_grad():
                batched = reward_batched(arm, distance, pred, demo)
                looped = reward_loop(arm, distance, pred, demo)
                torch.testing.assert_close(batched, looped, atol=1e-6, rtol=0)
                fns = {
                    "eyerl batched": functools.partial(reward_batched, arm, distance, pred, demo),
                    "per-env loop": functools.partial(reward_loop, arm, distance, pred, demo),
                }
                for method, t in timeit_interleaved(fns, cfg.repeats, sync).items():
                    rows.append((dev.type, dist_name, method, cfg.batch / t))

    speed = {(kind, d, m): v for kind, d, m, v in rows}
    print(
        f"Hand reward for B = {cfg.batch} chunks of K = {cfg.chunk} UR5e configurations (float32).\n"
    )
    print("| device | distance | method | chunks/s | batched / this |")
    print("|---|---|---|---:|---:|")
    for kind, d, m, v in rows:
        print(f"| {kind} | {d} | {m} | {v:,.0f} | {speed[(kind, d, 'eyerl batched')] / v:.1f}x |")
    result = {
        "batch": cfg.batch,
        "chunk": cfg.chunk,
        "chunks_per_s": {f"{kind}:{d}:{m}": round(v, 1) for kind, d, m, v in rows},
        "ratio_batched_vs_loop": {
            f"{kind}:{d}": round(
                speed[(kind, d, "eyerl batched")] / speed[(kind, d, "per-env loop")], 2
            )
            for kind in dict.fromkeys(r[0] for r in rows)
            for d in ("frechet", "chamfer")
        },
        "torch_threads": torch.get_num_threads(),
    }
    print()
    print(json.dumps(result))


if __name__ == "__main__":
    main(tyro.cli(Config))
