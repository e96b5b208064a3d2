"""FoRT policy speed: one eye + hand step (step mode) and a training step (sequence mode).

Usage:
    python benchmarks/policy.py                 # CPU cpu-demo, plus the paper preset on CUDA
    python benchmarks/policy.py --repeats 50

Workload (issue #5): one env step of the eye and the hand together (backbone over the L crops
once, target view cached, both streams), with step-mode memory, at B = 1 (latency; the 30 Hz
budget is 33 ms on CPU for "cpu-demo", 10 ms on a GPU for "paper") and B = 16 (throughput).
The backbone alone is the floor every step pays. On CUDA, a "paper" training step (sequence
mode over B = 16 sequences of T = 16 steps, forward + backward of eye and hand, fp32 and bf16
autocast) is timed too. Timings do not depend on the weights: DINOv2 is built with random
weights unless EYERL_DINOV2_WEIGHTS is set. Prints parameter counts and a Markdown table, then,
as its last line, one JSON object with the figures.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
import tyro
from tensordict import TensorDict

from eyerl.models import PRESETS, FoRT, FoRTConfig, parameter_counts


@dataclass(frozen=True)
class Config:
    repeats: int = 30
    """Timed calls per measurement (median reported)."""
    threads: int = 0
    """torch CPU threads (0: torch's default)."""


def timeit(
    fn: Callable[[], object], repeats: int, sync: Callable[[], None] = lambda: None
) -> float:
    """Median seconds per call after three warm-up calls."""
    for _ in range(3):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def observations(cfg: FoRTConfig, b: int, t: int | None, device: torch.device) -> TensorDict:
    """Random observations shaped like EyeGym's, (B,) or (B, T)."""
    lead = (b,) if t is None else (b, t)
    lv, r = cfg.pyramid.levels, cfg.pyramid.resolution
    return TensorDict(
        pyramid=torch.rand(*lead, lv, 3, r, r),
        gaze=torch.nn.functional.normalize(torch.randn(*lead, 3), dim=-1),
        proprio=torch.randn(*lead, 7),
        target_view=torch.rand(b, 3, r, r)
        .view(b, *([1] * (len(lead) - 1)), 3, r, r)
        .expand(*lead, 3, r, r)
        .clone(),
        is_init=torch.zeros(*lead, 1, dtype=torch.bool),
        batch_size=lead,
    ).to(device)


def build(name: str, device: torch.device) -> FoRT:
    cfg = PRESETS[name]
    if cfg.backbone.name.startswith("dino") and not os.environ.get("EYERL_DINOV2_WEIGHTS"):
        cfg = dataclasses.replace(cfg, backbone=dataclasses.replace(cfg.backbone, pretrained=False))
    torch.manual_seed(0)
    return FoRT(cfg).to(device).eval()


def step_rows(name: str, device: torch.device, repeats: int) -> list[tuple[str, str, int, float]]:
    """(device, what, B, seconds per call) for step latency and the backbone floor."""
    fort = build(name, device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    rows = []
    for b in (1, 16):
        obs = observations(fort.config, b, None, device)
        state = fort.step(obs, None)[1]

        def one_step(obs=obs) -> None:
            nonlocal state
            with torch.inference_mode():
                _, state = fort.step(obs, state)

        crops = obs["pyramid"].flatten(0, 1)
        rows.append((device.type, f"{name}: eye + hand step", b, timeit(one_step, repeats, sync)))
        rows.append(
            (
                device.type,
                f"{name}: backbone only (floor)",
                b,
                timeit(lambda c=crops: fort.backbone(c), repeats, sync),
            )
        )
    return rows


def train_rows(name: str, device: torch.device, repeats: int) -> list[tuple[str, str, int, float]]:
    """Sequence-mode forward + backward of eye and hand over (16, 16) steps, fp32 and bf16."""
    fort = build(name, device).train()
    b, t = 16, 16
    obs = observations(fort.config, b, t, device)
    obs["pyramid_features"] = fort.pyramid_features(obs["pyramid"].flatten(0, 1)).unflatten(
        0, (b, t)
    )
    rows = []
    for dtype in (torch.float32, torch.bfloat16):

        def train_step(dtype=dtype) -> None:
            with torch.autocast("cuda", dtype, enabled=dtype != torch.float32):
                out = fort.sequence(obs)
                loss = out["logits"].logsumexp(-1).mean() + out["state_value"].square().mean()
                loss = loss + out["hand_chunk"].square().mean()
            loss.backward()
            fort.zero_grad(set_to_none=True)

        label = f"{name}: train step, cached features, {str(dtype).split('.')[-1]}"
        rows.append(
            (device.type, label, b * t, timeit(train_step, repeats, torch.cuda.synchronize))
        )
    return rows


def main(cfg: Config) -> None:
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    counts = {name: parameter_counts(c) for name, c in PRESETS.items()}
    print("| preset | backbone (frozen) | tokenisers | eye | hand | trainable |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, c in counts.items():
        print(
            f"| {name} | {c['backbone']:,} | {c['tokenisers']:,} | {c['eye']:,} | {c['hand']:,} | {c['trainable']:,} |"
        )
    print()

    rows = step_rows("cpu-demo", torch.device("cpu"), cfg.repeats)
    if torch.cuda.is_available():
        cuda = torch.device("cuda")
        rows += step_rows("paper", cuda, cfg.repeats) + train_rows(
            "paper", cuda, max(5, cfg.repeats // 3)
        )
    print("| device | what | B (steps) | ms per call | steps/s |")
    print("|---|---|---:|---:|---:|")
    for dev, what, b, s in rows:
        print(f"| {dev} | {what} | {b} | {s * 1e3:.1f} | {b / s:,.0f} |")

    fig = {f"{dev}:{what}:B{b}": round(s * 1e3, 2) for dev, what, b, s in rows}
    cpu_b1 = fig["cpu:cpu-demo: eye + hand step:B1"]
    result: dict[str, object] = {
        "ms_per_call": fig,
        "cpu_demo_step_b1_ms": cpu_b1,
        "cpu_demo_step_b1_target_ms": 33.0,
        "cpu_demo_b16_steps_per_s": round(16 / (fig["cpu:cpu-demo: eye + hand step:B16"] / 1e3), 1),
        "parameters": counts,
        "torch_threads": torch.get_num_threads(),
    }
    if torch.cuda.is_available():
        result["paper_step_b1_ms"] = fig["cuda:paper: eye + hand step:B1"]
        result["paper_step_b1_target_ms"] = 10.0
        result["gpu"] = torch.cuda.get_device_name()
    print()
    print(json.dumps(result))


if __name__ == "__main__":
    main(tyro.cli(Config))
