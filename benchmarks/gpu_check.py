"""One prepared GPU check: every CUDA claim of eyerl measured in one short run (issue #18).

Usage:
    make gpu-check                                   # = python benchmarks/gpu_check.py
    python benchmarks/gpu_check.py --time-limit-s 480 --out outputs/gpu_check
    python benchmarks/gpu_check.py --device cpu --quick          # the CI smoke (tiny sizes)
    python benchmarks/gpu_check.py --sections b e                # some sections only

Sections (each bounded in time, each recorded even when it fails or runs out of time):

- (a) CUDA correctness: ``pytest -m cuda tests/cuda`` (renderer CUDA vs CPU in fp32 and fp16;
  FK, Fréchet and Chamfer; FoRT forward and backward with SDPA and flex attention; an EyeGym
  step and a torchrl collector; an exact BC-RL resume). Without a GPU they are skipped.
- (b) rendering: views/s in fp32 and fp16 for B in {16, 256, 1024} x 4 levels x 224^2 from a
  2048x1024 panorama, beside the per-environment grid_sample loop (released-code style).
- (c) EyeGym: env steps/s at B = 256 for scene search and for demo playback (frames streamed:
  torchcodec's NVDEC decoder where installed, PyAV otherwise).
- (d) training: PPO frames/s of ``recipes/scene_search.py --preset paper`` and BC-RL env steps/s
  (collect, PPO, BC, whole iteration) of the paper BC-RL preset, random backbone weights, run
  through their command lines (subprocesses) for a fixed number of iterations.
- (e) latency: one eye + hand step at B = 1 of the paper model, as benchmarks/policy.py times it.
- (f) compilation: the collector's ``compile_policy`` / ``cudagraph_policy`` and a
  torch.compile'd training step, each on and off; kept on only where they pay.

Runs with no network (random backbone weights; nothing is downloaded), prints progress, and
stops at ``--time-limit-s`` with what it measured: OUT/results.json and OUT/results.md are
rewritten after every section. The last line printed is the JSON of the figures.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
Section = Literal["a", "b", "c", "d", "e", "f"]
TARGETS = {
    "render_fp16_views_per_s": 200_000,
    "render_fp16_vs_loop": 10.0,
    "bcrl_env_steps_per_s": 2_000,
    "step_b1_ms": 10.0,
}


@dataclass(frozen=True)
class Config:
    device: str = "cuda"
    """Where to measure ("cpu" for the smoke run: CUDA-only parts are skipped)."""
    quick: bool = False
    """Tiny sizes and few repeats: checks that every section runs, measures nothing useful."""
    time_limit_s: float = 480.0
    """Stop after this long, keeping what was measured (8 min on one H100)."""
    out: Path = Path("outputs/gpu_check")
    sections: tuple[Section, ...] = ("a", "b", "c", "d", "e", "f")
    budgets_s: dict[str, float] = field(
        default_factory=lambda: {
            "a": 100, "b": 50, "c": 45, "d_search": 75, "d_bcrl": 100, "e": 30, "f": 70,
        }
    )  # fmt: skip
    """Most seconds each part may take (capped by the time left)."""


class TimeUp(Exception):
    """The section's (or the run's) time is spent."""


class Check:
    """Runs the sections within the time limit and keeps results.json / results.md current."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.start = time.monotonic()
        self.deadline = self.start + cfg.time_limit_s
        self.section_deadline = self.deadline
        cfg.out.mkdir(parents=True, exist_ok=True)
        self.results: dict[str, Any] = {
            "device": device_name(cfg.device),
            "quick": cfg.quick,
            "time_limit_s": cfg.time_limit_s,
            "torch": torch.__version__,
            "sections": {},
        }

    def left(self) -> float:
        return min(self.deadline, self.section_deadline) - time.monotonic()

    def check_time(self) -> None:
        if self.left() <= 0:
            raise TimeUp

    def run(self, key: str, title: str, fn: Callable[[Check, float], dict[str, Any]]) -> None:
        budget = min(self.cfg.budgets_s.get(key, 60.0), self.deadline - time.monotonic())
        record: dict[str, Any] = {"title": title}
        if budget < 5:
            record["status"] = "skipped: time limit"
        else:
            log(f"[{key}] {title} (up to {budget:.0f} s)")
            t0 = time.monotonic()
            self.section_deadline = t0 + budget
            try:
                with alarm(budget + 5):  # a stuck call (a long compile) is stopped too
                    record.update(fn(self, budget))
                record["status"] = record.get("status", "ok")
            except TimeUp:
                record["status"] = "stopped: time limit"
            except Exception as error:  # a failing part must not stop the others
                record["status"] = f"error: {type(error).__name__}: {error}"[:500]
            record["seconds"] = round(time.monotonic() - t0, 1)
            self.section_deadline = self.deadline
        self.results["sections"][key] = record
        log(f"[{key}] {record['status']}")
        self.write()

    def write(self) -> None:
        self.results["elapsed_s"] = round(time.monotonic() - self.start, 1)
        self.results["summary"] = summary(self.results)
        tmp = self.cfg.out / "results.json.tmp"
        tmp.write_text(json.dumps(self.results, indent=2, default=str))
        tmp.replace(self.cfg.out / "results.json")
        (self.cfg.out / "results.md").write_text(markdown(self.results))


@contextlib.contextmanager
def alarm(seconds: float) -> Iterator[None]:
    """Raise TimeUp in this (main) thread after ``seconds``, wherever Python is running."""

    def ring(signum: int, frame: Any) -> None:
        raise TimeUp

    previous = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 0.1))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def log(message: str) -> None:
    print(message, flush=True)


def device_name(device: str) -> str:
    if torch.device(device).type == "cuda" and torch.cuda.is_available():
        return torch.cuda.get_device_name()
    return f"CPU ({os.cpu_count()} cores)"


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], object], repeats: int, device: torch.device, check: Check) -> float:
    """Median seconds per call after one warm-up call, stopping early at the time limit."""
    fn()
    synchronize(device)
    times = []
    for _ in range(repeats):
        if times and check.left() <= 0:
            break
        t0 = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - t0)
    check.check_time()
    return statistics.median(times)


def run_process(
    cmd: list[str], check: Check, log_name: str, env: dict[str, str] | None = None
) -> tuple[int | None, str]:
    """Run ``cmd`` in its own process group until it ends or the section's time is up (then
    the group is killed and the return code is None); its output goes to OUT/<log_name>."""
    log_path = check.cfg.out / log_name
    with log_path.open("w") as out:
        proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}, start_new_session=True,
        )  # fmt: skip
        rc: int | None = None
        try:
            rc = proc.wait(timeout=max(1.0, check.left()))
        except subprocess.TimeoutExpired:
            rc = None
        finally:  # also on an alarm or an interrupt: the child's whole group goes
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    return rc, log_path.read_text()


def last_json(text: str) -> dict[str, Any]:
    for line in reversed(text.strip().splitlines()):
        with contextlib.suppress(json.JSONDecodeError):
            found = json.loads(line)
            if isinstance(found, dict):
                return found
    raise ValueError("no JSON line in the output")


# (a) ------------------------------------------------------------------------------------------


def cuda_tests(check: Check, budget: float) -> dict[str, Any]:
    xml = check.cfg.out / "cuda_tests.xml"
    cmd = [
        sys.executable, "-m", "pytest", "-m", "cuda", "-q", "-p", "no:cacheprovider",
        "tests/cuda", f"--junitxml={xml}", "-o", "addopts=--strict-markers",
    ]  # fmt: skip
    rc, _ = run_process(cmd, check, "cuda_tests.log")
    if rc is None:
        raise TimeUp
    tests: dict[str, str] = {}
    for case in ET.parse(xml).getroot().iter("testcase"):
        outcome = "passed"
        for child in case:
            if child.tag in ("failure", "error", "skipped"):
                outcome = child.tag
        tests[case.get("name", "?")] = outcome
    counts = {k: sum(v == k for v in tests.values()) for k in ("passed", "failure", "error")}
    counts["skipped"] = sum(v == "skipped" for v in tests.values())
    status = "ok" if counts["failure"] == counts["error"] == 0 and rc in (0, 5) else "failed"
    return {"status": status, "pytest_rc": rc, "counts": counts, "tests": tests}


# (b) ------------------------------------------------------------------------------------------


def _render_benchmark():
    """benchmarks/render.py as a module (its gaze sampler and released-style loop)."""
    spec = importlib.util.spec_from_file_location("render_bench", ROOT / "benchmarks/render.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["render_bench"] = module
    spec.loader.exec_module(module)
    return module


def rendering(check: Check, budget: float) -> dict[str, Any]:
    import numpy as np

    from eyerl.data import default_panorama, load_panorama
    from eyerl.render import PYRAMID_PRESETS, EquirectSampler, EquirectTextures

    bench = _render_benchmark()
    dev = torch.device(check.cfg.device)
    quick = check.cfg.quick
    pyr = PYRAMID_PRESETS["paper"]
    if quick:
        pyr = dataclasses.replace(pyr, resolution=32)
    size = (512, 256) if quick else (2048, 1024)
    batches = (2, 4) if quick else (16, 256, 1024)
    repeats = 2 if quick else 10
    pano = load_panorama(default_panorama(), size=size)
    rays = pyr.rays()
    sampler = EquirectSampler(rays.directions, rays.valid, backend="torch")
    rng = np.random.default_rng(0)
    el_max = 5.0 if quick else 30.0

    def gazes(b: int) -> tuple[torch.Tensor, torch.Tensor]:
        az = rng.uniform(-math.pi, math.pi, b)
        el = rng.uniform(math.radians(-el_max), math.radians(el_max), b)
        return torch.from_numpy(az), torch.from_numpy(el)

    out: dict[str, Any] = {"views_per_s": {}, "levels": pyr.levels, "resolution": pyr.resolution}
    t0 = time.perf_counter()
    textures = {
        dtype: EquirectTextures.from_images(pano, device=dev, dtype=dtype)
        for dtype in (torch.float32, torch.float16)
    }
    cache = sampler.cache(textures[torch.float32])
    step = math.radians(el_max)
    for k in range(round(-step / cache.step) - 1, round(step / cache.step) + 2):
        check.check_time()
        cache.get(k)  # the per-elevation maps a long rollout would have filled
    half = textures[torch.float16]
    sampler._caches[(half.layout, half.device)] = cache  # the same maps serve both dtypes
    out["prepare_s"] = round(time.perf_counter() - t0, 2)
    pano_f = (pano.float() / 255)[None].to(dev)
    rays_f = rays.directions.float().to(dev)
    for b in batches:
        views = b * pyr.levels
        for dtype, tex in textures.items():
            name = str(dtype).split(".")[-1]
            outbuf = torch.empty(
                b, pyr.levels, 3, pyr.resolution, pyr.resolution, device=dev, dtype=dtype
            )
            g = gazes(b)
            t = timed(lambda g=g, tex=tex, o=outbuf: sampler(tex, *g, out=o), repeats, dev, check)
            out["views_per_s"][f"eyerl {name} B={b}"] = round(views / t)
        g = tuple(x.float().to(dev) for x in gazes(b))
        t = timed(lambda g=g: bench.released_style_loop(pano_f, rays_f, *g), repeats, dev, check)
        out["views_per_s"][f"per-env grid_sample loop B={b}"] = round(views / t)
        log(
            f"  B={b}: "
            + ", ".join(f"{k} {v:,}" for k, v in out["views_per_s"].items() if f"B={b}" in k)
        )
    top = batches[-1]
    fp16 = out["views_per_s"][f"eyerl float16 B={top}"]
    out["fp16_views_per_s"] = fp16
    out["fp16_vs_loop"] = round(fp16 / out["views_per_s"][f"per-env grid_sample loop B={top}"], 2)
    return out


# (c) ------------------------------------------------------------------------------------------


def _steps_per_s(env, steps: int, device: torch.device, check: Check) -> float:
    """Env steps/s of random actions, with resets as episodes end (after warm-up steps)."""
    td = env.reset()
    for _ in range(2):
        td, td_next = env.step_and_maybe_reset(env.rand_action(td))
        td = td_next
    synchronize(device)
    t0, done = time.perf_counter(), 0
    for _ in range(steps):
        if done and check.left() <= 0:
            break
        td, td_next = env.step_and_maybe_reset(env.rand_action(td))
        td = td_next
        done += 1
    synchronize(device)
    check.check_time()
    return env.batch_size[0] * done / (time.perf_counter() - t0)


def synthetic_demos(check: Check) -> Path:
    """A small synthetic demo dataset in OUT (written once; real format)."""
    from eyerl.data import SynthConfig, assets_dir, write_synth_dataset

    root = check.cfg.out / ("demos_quick" if check.cfg.quick else "demos")
    if not root.exists():
        width = 256 if check.cfg.quick else 1024
        quick = check.cfg.quick  # paper episodes: 130 steps of video at 2x (261 frames)
        synth = SynthConfig(
            episodes=2 if quick else 8, seconds=3.0 if quick else 10.0, fps=30.0, width=width, crf=0
        )
        write_synth_dataset(assets_dir() / "jordan_pond_4096x2048.jpg", root, synth)
    return root


def eyegym(check: Check, budget: float) -> dict[str, Any]:
    from eyerl.data import assets_dir
    from eyerl.envs import make_demo_env, make_search_env
    from eyerl.models import PRESETS

    dev = torch.device(check.cfg.device)
    quick = check.cfg.quick
    b, steps = (2, 3) if quick else (256, 30)
    pyramid = PRESETS["tiny" if quick else "paper"].pyramid
    out: dict[str, Any] = {"batch": b, "pyramid": f"{pyramid.levels} x {pyramid.resolution}"}
    search = make_search_env(
        [assets_dir() / "jordan_pond_4096x2048.jpg"], batch_size=b, device=dev,
        panorama_width=512 if quick else 2048, pyramid=pyramid,
    )  # fmt: skip
    out["search_steps_per_s"] = round(_steps_per_s(search, steps, dev, check), 1)
    log(f"  search: {out['search_steps_per_s']:,} env steps/s")
    try:
        import torchcodec  # noqa: F401

        out["decoder"] = "torchcodec" if dev.type == "cuda" else "pyav"
    except ImportError:
        out["decoder"] = "pyav (torchcodec not installed)"
    episode = {"episode_steps": 8, "paused_steps": 2} if quick else {}
    demo = make_demo_env(
        synthetic_demos(check), batch_size=b, device=dev, frames_kind="stream", pyramid=pyramid,
        **episode,
    )  # fmt: skip
    out["demo_steps_per_s"] = round(_steps_per_s(demo, steps, dev, check), 1)
    log(f"  demo ({out['decoder']}): {out['demo_steps_per_s']:,} env steps/s")
    return out


# (d) ------------------------------------------------------------------------------------------

SEARCH_LAUNCHER = """\
# Runs recipes/scene_search.py's command line with random backbone weights (no download).
import dataclasses, runpy, sys
from eyerl.models import PRESETS
for name, model in list(PRESETS.items()):
    PRESETS[name] = dataclasses.replace(
        model, backbone=dataclasses.replace(model.backbone, pretrained=False))
sys.argv = [sys.argv[1], *sys.argv[2:]]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def csv_series(run: Path, name: str) -> list[float]:
    """Values of a scalar a recipe logged with torchrl's CSVLogger (RUN/log/**/name.csv)."""
    values: list[float] = []
    for path in sorted(run.rglob(f"{name}.csv")):
        for line in path.read_text().splitlines():
            with contextlib.suppress(ValueError, IndexError):
                values.append(float(line.split(",")[-1]))
    return values


def search_training(check: Check, budget: float) -> dict[str, Any]:
    quick, dev = check.cfg.quick, check.cfg.device
    recipe = ROOT / "recipes" / "scene_search.py"
    run = Path(tempfile.mkdtemp(prefix="gpu_check_search_", dir=check.cfg.out))
    preset, iterations = ("smoke", 2) if quick else ("paper", 4)
    args = ["--preset", preset, "--iterations", str(iterations), "--out", str(run)]
    args += ["--device", dev, "--no-video"]
    rc, helptext = run_process([sys.executable, str(recipe), "--help"], check, "search_help.log")
    if rc == 0 and "--random-backbone" in helptext:
        cmd = [sys.executable, str(recipe), *args, "--random-backbone"]
    else:  # the recipe's own command line, with the library's model presets set to random weights
        launcher = check.cfg.out / "search_launcher.py"
        launcher.write_text(SEARCH_LAUNCHER)
        cmd = [sys.executable, str(launcher), str(recipe), *args]
    rc, text = run_process(cmd, check, "search_training.log")
    frames = csv_series(run, "frames_per_s")
    out: dict[str, Any] = {"preset": preset, "iterations_logged": len(frames), "command": cmd[1:]}
    if frames:
        steady = frames[1:] or frames  # the first iteration fills the feature cache
        out["ppo_frames_per_s"] = round(statistics.median(steady), 1)
    for part in ("collect_s", "update_s"):  # logged by the recipe once it times its parts
        if series := csv_series(run, part):
            out[part] = round(statistics.median(series[1:] or series), 3)
    if rc is None:
        out["status"] = "stopped: time limit"
    elif rc != 0:
        out["status"] = f"error: rc {rc}: {text[-300:]}"
    return out


def bcrl_training(check: Check, budget: float) -> dict[str, Any]:
    quick, dev = check.cfg.quick, check.cfg.device
    preset = "smoke" if quick else "paper"
    cmd = [
        sys.executable, str(ROOT / "benchmarks" / "bcrl.py"), "--preset", preset,
        "--random-backbone", "--iterations", "1" if quick else "2", "--warmup", "1",
        "--episodes", "2" if quick else "8", "--device", dev,
    ]  # fmt: skip
    rc, text = run_process(cmd, check, "bcrl_training.log")
    if rc is None:
        raise TimeUp
    if rc != 0:
        raise RuntimeError(f"benchmarks/bcrl.py rc {rc}: {text[-300:]}")
    figures = last_json(text)
    keys = ("collect", "ppo", "bc", "iteration")
    return {
        "preset": preset,
        **{f"{k}_steps_per_s": figures.get(f"{k}_steps_per_s") for k in keys},
        **{f"{k}_s": figures.get(f"{k}_s") for k in keys},
        "hours_for_7M_steps": figures.get("hours_for_7M_steps"),
    }


# (e) ------------------------------------------------------------------------------------------


def random_model(name: str, device: torch.device):
    """FoRT preset ``name`` with random backbone weights (nothing to download), seeded."""
    from eyerl.models import PRESETS

    model = PRESETS[name]
    model = dataclasses.replace(
        model, backbone=dataclasses.replace(model.backbone, pretrained=False)
    )
    torch.manual_seed(0)
    return model.setup().to(device)


def random_observations(fort, lead: tuple[int, ...], device: torch.device):
    """Random observations shaped like EyeGym's, with leading dims ``lead`` ((B,) or (B, T))."""
    from tensordict import TensorDict

    lv, r = fort.config.pyramid.levels, fort.config.pyramid.resolution
    gen = torch.Generator().manual_seed(0)
    return TensorDict(
        pyramid=torch.rand(*lead, lv, 3, r, r, generator=gen),
        gaze=torch.nn.functional.normalize(torch.randn(*lead, 3, generator=gen), dim=-1),
        proprio=torch.randn(*lead, 7, generator=gen),
        target_view=torch.rand(*lead, 3, r, r, generator=gen),
        is_init=torch.zeros(*lead, 1, dtype=torch.bool),
        batch_size=list(lead),
    ).to(device)


def latency(check: Check, budget: float) -> dict[str, Any]:
    """One eye + hand step (step mode: the backbone over the L crops, cached history, both
    streams) at B = 1 in inference mode, as benchmarks/policy.py and deployment run it."""
    dev = torch.device(check.cfg.device)
    name = "tiny" if check.cfg.quick else "paper"
    fort = random_model(name, dev).eval()
    obs = random_observations(fort, (1,), dev)
    with torch.inference_mode():
        state = fort.step(obs, None)[1]

    def one_step() -> None:
        nonlocal state
        with torch.inference_mode():
            _, state = fort.step(obs, state)

    ms = 1e3 * timed(one_step, 3 if check.cfg.quick else 50, dev, check)
    return {"model": name, f"{name}_step_b1_ms": round(ms, 2)}


# (f) ------------------------------------------------------------------------------------------


def _figure_or_error(measure: Callable[[], float], digits: int) -> float | str:
    """``measure()`` rounded, or the error it raised as one short line (one option that fails
    on this device must not hide the others); the time limit still stops the part."""
    try:
        return round(measure(), digits)
    except TimeUp:
        raise
    except Exception as error:
        return f"error: {type(error).__name__}: {error}"[:300]


def _collector_frames_per_s(env, policy, frames: int, check: Check, **options: Any) -> float:
    from torchrl.collectors import Collector

    collector = Collector(env, policy, frames_per_batch=frames, total_frames=-1, **options)
    batches = iter(collector)
    try:
        next(batches)  # compiles or captures here
        t0, n = time.perf_counter(), 0
        for _ in range(2):
            if n and check.left() <= 0:
                break
            next(batches)
            n += 1
        check.check_time()
        return frames * n / (time.perf_counter() - t0)
    finally:
        collector.shutdown()


def compilation(check: Check, budget: float) -> dict[str, Any]:
    from eyerl.data import assets_dir
    from eyerl.envs import make_search_env
    from eyerl.models import make_eye_operator

    dev = torch.device(check.cfg.device)
    quick = check.cfg.quick
    fort = random_model("tiny" if quick else "paper", dev)
    model = fort.config
    b, t = (2, 4) if quick else (256, 8)
    env = make_search_env(
        [assets_dir() / "jordan_pond_4096x2048.jpg"], batch_size=b, device=dev,
        pyramid=model.pyramid, panorama_width=512 if quick else 2048,
    )  # fmt: skip
    actor = make_eye_operator(fort).get_policy_operator()
    modes: dict[str, dict[str, Any]] = {"off": {}}
    if dev.type == "cuda":
        modes |= {
            "compile_policy": {"compile_policy": True},
            "cudagraph_policy": {"cudagraph_policy": True},
        }
    out: dict[str, Any] = {"collector_frames_per_s": {}, "batch": b}
    for name, options in modes.items():
        out["collector_frames_per_s"][name] = _figure_or_error(
            lambda o=options: _collector_frames_per_s(env, actor, b * t, check, **o), 1
        )
        log(f"  collector {name}: {out['collector_frames_per_s'][name]}")

    # The update's cost: a sequence-mode forward + backward of eye and hand on cached features.
    bt = (2, 4) if quick else (16, 16)
    obs = random_observations(fort, bt, dev)
    with torch.no_grad():
        obs["pyramid_features"] = fort.pyramid_features(obs["pyramid"].flatten(0, 1)).unflatten(
            0, bt
        )
    fort.train()

    def train_step(forward: Callable[[Any], dict[str, torch.Tensor]]) -> None:
        result = forward(obs)
        loss = result["logits"].logsumexp(-1).mean() + result["state_value"].square().mean()
        (loss + result["hand_chunk"].square().mean()).backward()
        fort.zero_grad(set_to_none=True)

    steps: dict[str, Callable[[Any], dict[str, torch.Tensor]]] = {"off": fort.sequence}
    if dev.type == "cuda":
        steps["torch.compile"] = torch.compile(fort.sequence)
    out["update_step_ms"] = {}
    for name, forward in steps.items():
        out["update_step_ms"][name] = _figure_or_error(
            lambda f=forward: 1e3 * timed(lambda: train_step(f), 2 if quick else 10, dev, check), 2
        )
        log(f"  update step {name}: {out['update_step_ms'][name]}")
    out["keep_on"] = keep_on(out)
    return out


def keep_on(out: dict[str, Any]) -> dict[str, bool]:
    """Which options pay: more than 5% faster than off."""
    keep: dict[str, bool] = {}
    fps = out["collector_frames_per_s"]
    for name in ("compile_policy", "cudagraph_policy"):
        if isinstance(fps.get(name), float) and isinstance(fps.get("off"), float):
            keep[name] = fps[name] > 1.05 * fps["off"]
    ms = out["update_step_ms"]
    if isinstance(ms.get("torch.compile"), float) and isinstance(ms.get("off"), float):
        keep["compile_update"] = ms["torch.compile"] < ms["off"] / 1.05
    return keep


# Report -----------------------------------------------------------------------------------------


def summary(results: dict[str, Any]) -> dict[str, Any]:
    """The headline figures beside the issue's targets."""
    s = results["sections"]
    rows: dict[str, Any] = {}
    if "ok" == s.get("a", {}).get("status"):
        rows["cuda_tests"] = s["a"]["counts"]
    if "fp16_views_per_s" in s.get("b", {}):
        rows["render_fp16_views_per_s"] = s["b"]["fp16_views_per_s"]
        rows["render_fp16_vs_loop"] = s["b"]["fp16_vs_loop"]
    if s.get("d_bcrl", {}).get("iteration_steps_per_s"):
        rows["bcrl_env_steps_per_s"] = s["d_bcrl"]["iteration_steps_per_s"]
    if "ppo_frames_per_s" in s.get("d_search", {}):
        rows["search_ppo_frames_per_s"] = s["d_search"]["ppo_frames_per_s"]
    if "paper_step_b1_ms" in s.get("e", {}) and results["device"].startswith("CPU") is False:
        rows["step_b1_ms"] = s["e"]["paper_step_b1_ms"]
    if "keep_on" in s.get("f", {}):
        rows["keep_on"] = s["f"]["keep_on"]
    return rows


def markdown(results: dict[str, Any]) -> str:
    lines = [
        f"# eyerl GPU check on {results['device']}",
        "",
        f"torch {results['torch']}, quick={results['quick']}, {results.get('elapsed_s', 0)} s "
        f"of {results['time_limit_s']:.0f} s.",
        "",
        "| section | status | s | figures |",
        "|---|---|---:|---|",
    ]
    for key, rec in results["sections"].items():
        figures = {
            k: v
            for k, v in rec.items()
            if k not in ("title", "status", "seconds", "tests", "command")
        }
        text = "; ".join(f"{k} {json.dumps(v)}" for k, v in figures.items()).replace("|", "/")
        lines.append(
            f"| ({key}) {rec['title']} | {rec['status']} | {rec.get('seconds', '')} | {text} |"
        )
    lines += ["", "| target (one H100) | goal | measured |", "|---|---:|---:|"]
    measured = results.get("summary", {})
    for name, goal in TARGETS.items():
        lines.append(f"| {name} | {goal:,} | {measured.get(name, 'not measured')} |")
    return "\n".join(lines) + "\n"


SECTIONS: dict[str, tuple[Section, str, Callable[[Check, float], dict[str, Any]]]] = {
    "a": ("a", "CUDA correctness (pytest -m cuda)", cuda_tests),
    "b": ("b", "rendering views/s", rendering),
    "c": ("c", "EyeGym env steps/s", eyegym),
    "d_search": ("d", "scene-search PPO training", search_training),
    "d_bcrl": ("d", "BC-RL training", bcrl_training),
    "e": ("e", "eye + hand step latency", latency),
    "f": ("f", "torch.compile / CUDA graphs", compilation),
}


@contextlib.contextmanager
def stop_on_sigterm() -> Iterator[None]:
    """A SIGTERM (e.g. from an outer timeout) ends the run like the time limit does."""

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(cfg: Config) -> dict[str, Any]:
    if torch.device(cfg.device).type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(
            "gpu_check: no CUDA device here; run with --device cpu --quick for the smoke"
        )
    check = Check(cfg)
    log(f"gpu_check on {check.results['device']}: sections {' '.join(cfg.sections)}, "
        f"limit {cfg.time_limit_s:.0f} s, results in {cfg.out}")  # fmt: skip
    with stop_on_sigterm():
        try:
            for key, (section, title, fn) in SECTIONS.items():
                if section in cfg.sections:
                    check.run(key, title, fn)
        except KeyboardInterrupt:
            check.results["interrupted"] = True
            check.write()
    print(markdown(check.results))
    print(json.dumps({"device": check.results["device"], **check.results["summary"]}))
    return check.results


if __name__ == "__main__":
    main(tyro.cli(Config))
