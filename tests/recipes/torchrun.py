"""Two-node torchrun launches on loopback (gloo over lo) for the recipes' DDP tests, and a
reader of a checkpoint's per-rank streams."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

from tests.recipes.test_scene_search import RECIPES

ROOT = RECIPES.parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def torchrun_two_nodes(recipe: str, *args: str, timeout: float = 240) -> None:
    """Two launches of torchrun, one per "node", rendezvous on loopback, gloo over lo."""
    port = free_port()
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "PYTHONUNBUFFERED": "1",
        "GLOO_SOCKET_IFNAME": "lo",
    }
    procs = []
    for rank in (0, 1):
        cmd = [
            sys.executable, "-m", "torch.distributed.run", "--nnodes", "2", "--nproc-per-node",
            "1", "--node-rank", str(rank), "--master-addr", "127.0.0.1", "--master-port",
            str(port), str(RECIPES / recipe), *args,
        ]  # fmt: skip
        out = subprocess.PIPE
        procs.append(
            subprocess.Popen(
                cmd, env=env, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, text=True
            )
        )
    try:
        logs = [p.communicate(timeout=timeout)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for rank, (p, log) in enumerate(zip(procs, logs, strict=True)):
        assert p.returncode == 0, f"node {rank}:\n{log[-4000:]}"


class Captured:
    """Reads one component's saved state out of a checkpoint."""

    state: dict

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        self.state = state


def rank_states(checkpoint) -> dict:
    from torchrl.checkpoint import Checkpoint

    captured = Captured()
    Checkpoint(per_rank=captured).load(checkpoint, strict="ignore")
    return captured.state
