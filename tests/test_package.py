"""The distribution installs one import name, eyerl, with envs and hardware as subpackages."""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_subpackages_map_to_their_folders():
    import eyerl.envs
    import eyerl.hardware

    assert Path(eyerl.envs.__file__).resolve().parent == REPO / "envs"
    assert Path(eyerl.hardware.__file__).resolve().parent == REPO / "hardware"


def test_no_other_top_level_names_are_importable(tmp_path):
    # From a folder outside the repo, only eyerl resolves: no stray "envs" or "hardware".
    code = (
        "import importlib.util as u, sys;"
        "sys.exit(0 if u.find_spec('eyerl') and not u.find_spec('envs') and not u.find_spec('hardware') "
        "and not u.find_spec('recipes') else 1)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr


def test_pinned_rl_stack():
    assert metadata.version("torchrl") == "0.14.1"
    assert metadata.version("tensordict") == "0.14.3"
    major, minor = (int(x) for x in metadata.version("torch").split(".")[:2])
    assert (major, minor) >= (2, 11)
