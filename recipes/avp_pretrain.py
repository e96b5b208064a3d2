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
    python recipes/avp_pretrain.py --preset bcrl-init --out runs/avp_blind   # not shown the object
    python recipes/bcrl_train.py --preset cpu-demo --init runs/avp --out runs/bcrl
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
# not; 16 placements per scene, shared by every training seed. The eye is BC-RL's (the cpu-bcrl
# model: a flat readout of every token and its image position, with the target's token), so
# `bcrl_train.py --init RUN` starts from it as the paper's BC-RL starts from its AVP eye
# (docs/search.md, held-out success on mosaics over 3 training seeds: 0.67 +- 0.04 with the
# cpu-search model's similarity eye, 0.92 +- 0.02 with this one).
for _name in ("cpu-search", "smoke-search"):
    search = _name == "cpu-search"
    PRESETS[_name] = dataclasses.replace(
        PRESETS[_name], retarget_steps=0, target_offset_deg=None, match_bonus=0.0, curve_every=0,
        episode_steps=45 if search else PRESETS[_name].episode_steps,
        iterations=80 if search else PRESETS[_name].iterations,
        start_away_deg=(70.0, 150.0), guide_visible_deg=50.0, guide_sweep=True,
        pasted_per_panorama=16 if search else 4, paste_seed=0,
        model="cpu-bcrl" if search else PRESETS[_name].model,
    )  # fmt: skip

# The same eye not shown the object (a zero target token, as in BC-RL): it learns to find the
# one kind of object it is trained on, the disc the synthetic demos' arm reaches.
PRESETS["bcrl-init"] = dataclasses.replace(PRESETS["cpu-search"], read_target=False)

# The blind eye trained where the task's object lies: the synthetic demos' disc sits on the
# table in front of the arm (elevation -51 to -40 deg, azimuth within +-90 deg), in frames as
# wide as the demos' (512 px); bcrl-init pastes it anywhere within +-45 deg on 1024-px scenes,
# and that eye, run in BC-RL's env, had the disc in view on 0.03 of the steps (gaze near the
# horizon). This is the AVP stage of the cpu-demo BC-RL (`bcrl_train.py --init RUN`).
PRESETS["bcrl-task"] = dataclasses.replace(
    PRESETS["bcrl-init"], paste_elevation_deg=(-55.0, -35.0), paste_azimuth_deg=90.0,
    panorama_width=512,
)  # fmt: skip

# The AVP stage of the pick-and-place BC-RL (bcrl_train.py --preset cpu-pick-place): both of
# the task's objects, the disc to pick and the bucket it goes to, pasted on the table anywhere
# in the 210-degree workspace (one kind per placement).
PRESETS["pick-place-task"] = dataclasses.replace(
    PRESETS["bcrl-task"], sprites=("disc", "bucket"), paste_azimuth_deg=105.0
)

if __name__ == "__main__":
    run_cli(lambda: main(preset_cli(PRESETS, default="cpu-demo")))
