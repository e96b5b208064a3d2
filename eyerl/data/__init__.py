"""Data: panoramas, demo datasets (format, writer, importers, synthetic demos), frame sources.

The demo API::

    from eyerl.data import DemoDataset, check_dataset, open_frame_cache
    ds = DemoDataset.open("demos/")             # validated on load; DatasetError otherwise
    frames = open_frame_cache(ds, (1024, 512))  # memory-mapped atlases, built once
    textures, index = frames.textures(episode, frame)
"""

from eyerl.data.demos import (
    FORMAT,
    METADATA_FILE,
    VERSION,
    DatasetMeta,
    DemoDataset,
    EpisodeMeta,
    EpisodeTable,
    check_dataset,
)
from eyerl.data.frame_cache import load_frames, make_frame_source, open_frame_cache
from eyerl.data.frames import AtlasFrames, FrameSource, StreamingFrames
from eyerl.data.importers import ImportConfig, import_eyerobot, import_raw, read_joint_log
from eyerl.data.panoramas import (
    PANORAMA_SUFFIXES,
    PanoramaError,
    assets_dir,
    default_panorama,
    list_panoramas,
    load_panorama,
    tone_map,
)
from eyerl.data.stats import ChunkCodec, DemoStats, Parameterization
from eyerl.data.sync import WiggleSync, find_offset
from eyerl.data.synth import SynthConfig, write_synth_dataset
from eyerl.data.video import DatasetError, VideoReader, VideoWriter, default_video
from eyerl.data.writer import DatasetWriter

__all__ = [
    "FORMAT",
    "METADATA_FILE",
    "PANORAMA_SUFFIXES",
    "VERSION",
    "AtlasFrames",
    "ChunkCodec",
    "DatasetError",
    "DatasetMeta",
    "DatasetWriter",
    "DemoDataset",
    "DemoStats",
    "EpisodeMeta",
    "EpisodeTable",
    "FrameSource",
    "ImportConfig",
    "PanoramaError",
    "Parameterization",
    "StreamingFrames",
    "SynthConfig",
    "VideoReader",
    "VideoWriter",
    "WiggleSync",
    "assets_dir",
    "check_dataset",
    "default_panorama",
    "default_video",
    "find_offset",
    "import_eyerobot",
    "import_raw",
    "list_panoramas",
    "load_frames",
    "load_panorama",
    "make_frame_source",
    "open_frame_cache",
    "read_joint_log",
    "tone_map",
    "write_synth_dataset",
]
