"""Active visual pretraining (AVP) by object search: PPO teaches the eye to find objects.

Targets are named objects from a panorama's sidecar (``<stem>.objects.json``) or, where a
panorama has none, synthetic sprites pasted at known directions; the policy is conditioned on a
view of the target and paid by the truncated-distance reward. The loop is scene_search.py's
(one loop for both search tasks); this file holds the object-search presets.

Usage:
    python recipes/avp_pretrain.py --preset smoke --out runs/avp_smoke
    python recipes/avp_pretrain.py --preset cpu-demo --out runs/avp
    python recipes/avp_pretrain.py --preset release --out runs/avp --resume
    python recipes/avp_pretrain.py --preset cpu-search --out runs/avp   # lattice tables, ~4 min
    python recipes/avp_pretrain.py --preset bcrl-init --out runs/avp_bcrl   # then bcrl_train --init
"""

from __future__ import annotations

import dataclasses

from scene_search import PRESETS as SEARCH_PRESETS
from scene_search import SearchConfig, main

from eyerl.errors import run_cli
from eyerl.train.cli import preset_cli

PRESETS: dict[str, SearchConfig] = {
    name: dataclasses.replace(cfg, task="object_search", out=cfg.out.with_name("avp"))
    for name, cfg in SEARCH_PRESETS.items()
}
# The released AVP: 10 envs, 100-step rollouts, the angle reward, 25 actions.
PRESETS["release"] = dataclasses.replace(PRESETS["release"], reward="angle", episode_steps=100)
# On the lattice tables: one object per 45-step episode (the protocol's budget), no retargeting
# (an object lives in its own pasted texture), the paper's reward alone; each episode starts
# looking away from the object, as the protocol does. The guide loss teaches the move toward the
# object where it is in sight and a sweep (one fixed turn, learnable without memory) where it is
# not; 16 placements per scene, shared by every training seed (docs/search.md, held-out success
# on mosaics: 0.47 starting away with 4 placements; with the sweep 0.33 at 4 placements, 0.61 at
# 12, 0.67 +- 0.04 at 16 over 3 training seeds).
for _name in ("cpu-search", "smoke-search"):
    search = _name == "cpu-search"
    PRESETS[_name] = dataclasses.replace(
        PRESETS[_name], retarget_steps=0, target_offset_deg=None, match_bonus=0.0, curve_every=0,
        episode_steps=45 if search else PRESETS[_name].episode_steps,
        iterations=80 if search else PRESETS[_name].iterations,
        start_away_deg=(70.0, 150.0), guide_visible_deg=50.0, guide_sweep=True,
        pasted_per_panorama=16 if search else 4, paste_seed=0,
    )  # fmt: skip

# BC-RL's eye, pretrained: the cpu-bcrl model (bcrl_train's cpu-demo) searches for the disc the
# synthetic demos' arm reaches, pasted into the training scenes, without being shown it (a zero
# target token, as in BC-RL), so `bcrl_train.py --init RUN` starts from an eye that finds it.
PRESETS["bcrl-init"] = dataclasses.replace(
    PRESETS["cpu-search"], model="cpu-bcrl", read_target=False
)

if __name__ == "__main__":
    run_cli(lambda: main(preset_cli(PRESETS, default="cpu-demo")))
