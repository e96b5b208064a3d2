"""Read a LeRobot dataset with the LeRobot project's own reader; runs in its own venv.

    python lerobot_reader.py DATASET_DIR ROW OUT_DIR

Opens DATASET_DIR with ``ledataset`` (the standalone ``lerobot-dataset`` package) offline,
decodes the video frame of dataset row ROW with PyAV at the time LeRobot gives it
(from_timestamp + timestamp), and writes OUT_DIR/summary.json and OUT_DIR/frame.npy.
Imports nothing from eyerl: it is an independent reader.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import av
import numpy as np
from ledataset.datasets.lerobot_dataset import LeRobotDataset


def decode_at(path: Path, t: float, fps: float) -> np.ndarray:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            ft = float(frame.pts * stream.time_base)
            if abs(ft - t) <= 0.5 / fps:
                return frame.to_ndarray(format="rgb24")
    raise SystemExit(f"{path}: no frame at {t} s")


def main(root: str, row: int, out: str) -> None:
    ds = LeRobotDataset("local/eyerl-export", root=root)
    meta = ds.meta
    (key,) = meta.video_keys
    item = ds.hf_dataset[row]
    ep = meta.episodes[int(item["episode_index"])]
    path = Path(root) / meta.get_video_file_path(int(item["episode_index"]), key)
    t = float(ep[f"videos/{key}/from_timestamp"]) + float(item["timestamp"])
    frame = decode_at(path, t, ds.fps)
    np.save(Path(out) / "frame.npy", frame)
    summary = {
        "frames": len(ds),
        "episodes": ds.num_episodes,
        "lengths": [int(e["length"]) for e in meta.episodes],
        "fps": ds.fps,
        "robot_type": meta.robot_type,
        "video_keys": meta.video_keys,
        "shapes": {k: list(f["shape"]) for k, f in meta.features.items()},
        "state": item["observation.state"].tolist(),
        "state_names": meta.features["observation.state"]["names"],
        "task": meta.tasks.iloc[int(item["task_index"])].name,
        "stats_state_max": np.asarray(meta.stats["observation.state"]["max"]).tolist(),
        "frame_time": t,
    }
    (Path(out) / "summary.json").write_text(json.dumps(summary))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
