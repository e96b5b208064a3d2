"""Demo data throughput: frames/s delivered to B demo-mode envs, and the BC-RL hand reward.

Usage:
    python benchmarks/data.py                          # B = 16, frames at 1024x512
    python benchmarks/data.py --width 1280 --steps 20  # the video's own resolution

Workload 1 (frames): B = 16 environments play the shipped Bled Lake 360 video (VP9 1280x640,
254 frames, ~29.9 fps; one demo episode with a still arm) in demo mode: each starts at a random
frame and advances 2 frames per step (the paper's 2x). A frame is *delivered* when it is ready
for the sampler: decoded, resized to the working width, and packed into its uint8 mip atlas.
Sources, side by side:

- naive per-env decode: for every env at every step, open the video, seek, decode up to the
  frame, build its atlas (a per-env Python loop, as in the released code);
- eyerl streaming: :class:`eyerl.data.StreamingFrames`, one sequential reader per env and a
  thread pool that prepares each env's next frames (prefetch) between requests;
- eyerl cache: :func:`eyerl.data.open_frame_cache`, every atlas built once into a
  memory-mapped file (its one-off build is reported as frames/s too); a request is an index.

Delivery is timed on its own (frames/s = B x requests / seconds, prefetch overlapping only the
gap between requests), and inside a full EyeGym demo-mode step with the paper pyramid (4 x 224,
rendering included) for the streaming and cache sources.

Workload 2 (hand reward): FK + Fréchet (and Chamfer) over B chunks of K = 30 UR5e
configurations, batched vs a per-env loop, from ``benchmarks/kinematics_reward.py``.

Run it on a quiet machine: with as many torch threads as cores, another busy process makes
torch's OpenMP regions stall (measured: the batched reward 80x slower on 2 shared cores).

Prints a Markdown table, then, as its last line, one JSON object with the figures.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
import kinematics_reward as kr

from eyerl.data import (
    DatasetWriter,
    DemoDataset,
    EpisodeTable,
    StreamingFrames,
    VideoReader,
    default_video,
    open_frame_cache,
)
from eyerl.data.frames import FrameSource, frame_atlas
from eyerl.data.video import count_frames, probe_video
from eyerl.envs import EyeGym, EyeGymConfig
from eyerl.envs.demo_mode import DemoModeConfig
from eyerl.kinematics import UR5e, chamfer_mean, frechet_distance
from eyerl.render import PYRAMID_PRESETS


@dataclass(frozen=True)
class Config:
    batch: int = 16
    """Environments B."""
    width: int = 1024
    """Working width of the frames (height = width / 2)."""
    steps: int = 30
    """Requests (env steps) timed per eyerl source."""
    naive_steps: int = 2
    """Requests timed for the naive per-env decode (each costs seconds)."""
    env_steps: int = 8
    """Full EyeGym demo-mode steps timed per source."""
    speedup: int = 2
    """Demo frames per env step."""
    seed: int = 0
    reward_repeats: int = 20
    """Timed calls per hand-reward method."""


def video_dataset(root: Path) -> DemoDataset:
    """One episode holding the shipped video (copied as is) with a still arm."""
    video = default_video()
    n, fps = count_frames(video), probe_video(video).fps
    q = np.tile(np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]), (n, 1))
    with DatasetWriter(root, fps=fps, description="benchmark: the Bled Lake video") as w:
        w.add_episode(EpisodeTable(np.arange(n) / fps, q, np.zeros(n)), video=video)
    return DemoDataset.open(root)


def request_plan(cfg: Config, n_frames: int, steps: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(episode, frame) requests of B envs playing from random starts at ``speedup`` frames/step."""
    g = torch.Generator().manual_seed(cfg.seed)
    start = torch.randint(n_frames - cfg.speedup * steps, (cfg.batch,), generator=g)
    ep = torch.zeros(cfg.batch, dtype=torch.long)
    return [(ep, start + cfg.speedup * s) for s in range(steps)]


def naive_deliver(video: Path, size: tuple[int, int], frame: torch.Tensor) -> list[np.ndarray]:
    out = []
    for f in frame.tolist():  # per env: open, seek, decode to the frame, build its atlas
        with VideoReader(video, size=size) as reader:
            out.append(frame_atlas(reader.read(f)))
    return out


def time_source(source: FrameSource, plan) -> float:
    """Frames/s delivered by ``source`` over the request plan (after one warm-up request)."""
    source.textures(*plan[0])
    t0 = time.perf_counter()
    for ep, f in plan[1:]:
        textures, index = source.textures(ep, f)
        _ = textures.atlas[0, index, 0, 0]  # touch each delivered frame
    return len(f) * (len(plan) - 1) / (time.perf_counter() - t0)


def time_env(ds: DemoDataset, source: FrameSource, cfg: Config) -> float:
    """Frames/s (B x steps/s) of full EyeGym demo-mode steps, paper pyramid, no paused steps."""
    gym_cfg = EyeGymConfig(
        mode="demos", pyramid=PYRAMID_PRESETS["paper"], episode_steps=cfg.env_steps + 2,
        paused_steps=0, demos=DemoModeConfig(speedup=float(cfg.speedup)),
    )  # fmt: skip
    env = EyeGym(ds, gym_cfg, batch_size=cfg.batch, frames=source, seed=cfg.seed)
    td = env.reset()
    td["action"] = env.action_spec.rand()
    td = env.step(td)["next"]  # warm-up
    t0 = time.perf_counter()
    for _ in range(cfg.env_steps):
        td["action"] = env.action_spec.rand()
        td = env.step(td)["next"]
    return cfg.batch * cfg.env_steps / (time.perf_counter() - t0)


def hand_reward(cfg: Config) -> dict[str, float]:
    """Chunks/s of FK + distance, batched vs per-env loop, on the CPU."""
    kcfg = kr.Config(batch=cfg.batch, repeats=cfg.reward_repeats, seed=cfg.seed)
    arm = UR5e(dtype=torch.float32)
    pred, demo = kr.chunks(kcfg, torch.device("cpu"))
    out = {}
    with torch.no_grad():
        for name, dist in (("frechet", frechet_distance), ("chamfer", chamfer_mean)):
            torch.testing.assert_close(
                kr.reward_batched(arm, dist, pred, demo), kr.reward_loop(arm, dist, pred, demo),
                atol=1e-6, rtol=0,
            )  # fmt: skip
            t = kr.timeit_interleaved(
                {
                    "batched": lambda d=dist: kr.reward_batched(arm, d, pred, demo),
                    "loop": lambda d=dist: kr.reward_loop(arm, d, pred, demo),
                },
                cfg.reward_repeats,
            )
            out[f"{name}:batched"] = cfg.batch / t["batched"]
            out[f"{name}:loop"] = cfg.batch / t["loop"]
    return out


def main(cfg: Config) -> None:
    size = (cfg.width, cfg.width // 2)
    rows: list[tuple[str, str, float]] = []  # (source, what, frames/s)
    with tempfile.TemporaryDirectory(prefix="eyerl-bench-data-") as tmp:
        ds = video_dataset(Path(tmp) / "bled")
        n = ds.frame_counts[0]
        video = ds.video_path(0)

        plan = request_plan(cfg, n, cfg.naive_steps + 1)
        naive_deliver(video, size, plan[0][1][:1])  # warm-up
        t0 = time.perf_counter()
        for _, f in plan[1:]:
            naive_deliver(video, size, f)
        rows.append(
            (
                "naive per-env decode",
                "delivery",
                cfg.batch * cfg.naive_steps / (time.perf_counter() - t0),
            )
        )

        plan = request_plan(cfg, n, cfg.steps + 1)
        stream = StreamingFrames([video], ds.frame_counts, size, cfg.batch)
        rows.append(("eyerl streaming (PyAV, prefetch)", "delivery", time_source(stream, plan)))
        stream.close()

        t0 = time.perf_counter()
        cache = open_frame_cache(ds, size, cache_dir=Path(tmp) / "cache")
        build = n / (time.perf_counter() - t0)
        rows.append(("eyerl cache: one-off build", "build", build))
        rows.append(("eyerl memory-mapped cache", "delivery", time_source(cache, plan)))

        stream = StreamingFrames([video], ds.frame_counts, size, cfg.batch, stride=cfg.speedup)
        rows.append(("eyerl streaming (PyAV, prefetch)", "env step", time_env(ds, stream, cfg)))
        stream.close()
        rows.append(("eyerl memory-mapped cache", "env step", time_env(ds, cache, cfg)))
        cache_bytes = (Path(tmp) / "cache" / f"atlas_{size[0]}x{size[1]}.u8").stat().st_size
        del cache

    naive = rows[0][2]
    print(
        f"Frames delivered to B = {cfg.batch} demo-mode envs playing the Bled Lake 360 video "
        f"(VP9 1280x640) at {cfg.speedup}x, frames at {size[0]}x{size[1]} as uint8 mip atlases; "
        f"{os.cpu_count()} CPU cores. 'env step' = a full EyeGym step incl. rendering the "
        "paper pyramid (4 x 224).\n"
    )
    print("| source | measured | frames/s | vs naive |")
    print("|---|---|---:|---:|")
    for src, what, v in rows:
        print(f"| {src} | {what} | {v:,.1f} | {v / naive:,.1f}x |")
    reward = hand_reward(cfg)
    print(f"\nHand reward, B = {cfg.batch} chunks of K = 30 UR5e configurations, CPU float32:\n")
    print("| distance | batched chunks/s | per-env loop chunks/s | batched / loop |")
    print("|---|---:|---:|---:|")
    for d in ("frechet", "chamfer"):
        b, lp = reward[f"{d}:batched"], reward[f"{d}:loop"]
        print(f"| {d} | {b:,.0f} | {lp:,.0f} | {b / lp:.1f}x |")
    result = {
        "batch": cfg.batch,
        "frame_size": list(size),
        "frames_per_s": {f"{src}:{what}": round(v, 1) for src, what, v in rows},
        "ratio_vs_naive": {f"{src}:{what}": round(v / naive, 1) for src, what, v in rows},
        "cache_bytes_per_frame": cache_bytes // n,
        "hand_reward_chunks_per_s": {k: round(v, 1) for k, v in reward.items()},
        "ratio_batched_vs_loop": {
            d: round(reward[f"{d}:batched"] / reward[f"{d}:loop"], 2)
            for d in ("frechet", "chamfer")
        },
        "torch_threads": torch.get_num_threads(),
    }
    print()
    print(json.dumps(result))


if __name__ == "__main__":
    main(tyro.cli(Config))
