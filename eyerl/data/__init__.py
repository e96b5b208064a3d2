"""Data: panoramas (and, later, demo datasets and frame sources)."""

from eyerl.data.panoramas import (
    PANORAMA_SUFFIXES,
    PanoramaError,
    assets_dir,
    default_panorama,
    list_panoramas,
    load_panorama,
    tone_map,
)

__all__ = [
    "PANORAMA_SUFFIXES",
    "PanoramaError",
    "assets_dir",
    "default_panorama",
    "list_panoramas",
    "load_panorama",
    "tone_map",
]
