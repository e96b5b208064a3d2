"""Evaluation protocols and their reports."""

from eyerl.eval.object_search import (
    ObjectSearchProtocol,
    ObjectSearchTrace,
    first_fixation,
    oracle_policy,
    run_object_search,
    success_by_step,
    summarize_object_search,
)
from eyerl.eval.report import (
    aggregate_seeds,
    markdown_table,
    plot_curves,
    plot_gaze_path,
    plot_grid,
    set_tables_markdown,
    write_results,
    write_set_results,
)
from eyerl.eval.search import (
    SceneSearchProtocol,
    SearchTrace,
    run_scene_search,
    summarize,
    view_contains,
)
from eyerl.eval.video import write_search_rollout

__all__ = [
    "ObjectSearchProtocol",
    "ObjectSearchTrace",
    "SceneSearchProtocol",
    "SearchTrace",
    "aggregate_seeds",
    "first_fixation",
    "markdown_table",
    "oracle_policy",
    "plot_curves",
    "plot_gaze_path",
    "plot_grid",
    "run_object_search",
    "run_scene_search",
    "set_tables_markdown",
    "success_by_step",
    "summarize",
    "summarize_object_search",
    "view_contains",
    "write_results",
    "write_search_rollout",
    "write_set_results",
]
