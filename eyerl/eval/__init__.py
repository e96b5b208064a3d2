"""Evaluation protocols and their reports."""

from eyerl.eval.report import markdown_table, plot_gaze_path, plot_grid, write_results
from eyerl.eval.search import (
    SceneSearchProtocol,
    SearchTrace,
    run_scene_search,
    summarize,
    view_contains,
)

__all__ = [
    "SceneSearchProtocol",
    "SearchTrace",
    "markdown_table",
    "plot_gaze_path",
    "plot_grid",
    "run_scene_search",
    "summarize",
    "view_contains",
    "write_results",
]
