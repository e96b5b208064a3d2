"""The viewer's GUI panel: its controls (read once per step as :class:`Controls`) and its
displays (status, eye view, foveal crops, target view, action probabilities, value plot).

This module only builds and updates widgets; :class:`eyerl.viewer.GazeViewer` attaches what
the controls do.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from .session import Snapshot

#: Manual moves, three rows of (button label, direction in eyerl.envs.DIRECTIONS or "stay").
MOVES = (
    (("↖", "up-left"), ("↑", "up"), ("↗", "up-right")),
    (("←", "left"), ("·", "stay"), ("→", "right")),
    (("↙", "down-left"), ("↓", "down"), ("↘", "down-right")),
)
#: Keyboard moves (viser command-palette hotkeys): I J K L, as the arrows of a keyboard's right hand.
HOTKEYS = (("I", "up"), ("J", "left"), ("K", "down"), ("L", "right"))


@dataclass(frozen=True)
class Controls:
    """The GUI's values, read once per step."""

    steps_per_s: float
    deterministic: bool
    manual: bool
    step_deg: float


def pyramid_strip(crops: tuple[np.ndarray, ...], gap: int = 4) -> np.ndarray:
    """The pyramid's levels side by side (fovea first), white gaps between them."""
    h = max(c.shape[0] for c in crops)
    parts: list[np.ndarray] = []
    for c in crops:
        if parts:
            parts.append(np.full((h, gap, 3), 255, np.uint8))
        parts.append(c)
    return np.concatenate(parts, 1)


def probabilities_html(names: tuple[str, ...], probs: np.ndarray, chosen: int | None) -> str:
    """A bar per action (the last action taken highlighted)."""
    top = max(float(probs.max()), 1e-9) if len(probs) else 1.0
    rows = []
    for i, (name, p) in enumerate(zip(names, probs, strict=True)):
        colour = "#e8a33d" if i == chosen else "#4a7fd4"
        rows.append(
            '<div style="display:flex;align-items:center;gap:6px;height:14px">'
            f'<span style="width:92px;white-space:nowrap">{name}</span>'
            f'<span style="flex:1"><span style="display:block;height:9px;'
            f'width:{100.0 * float(p) / top:.1f}%;background:{colour}"></span></span>'
            f'<span style="width:38px;text-align:right">{float(p):.2f}</span></div>'
        )
    return (
        '<div style="font-size:11px;font-family:monospace">'
        "<div><b>action probabilities</b> (bar: relative to the most likely)</div>"
        + "".join(rows)
        + "</div>"
    )


class ViewerGui:
    """Every widget of the panel, as attributes; see the module docstring.

    Args:
        gui: the server's GUI API.
        steps_per_s: initial playback speed.
        step_sizes_deg: the action set's step sizes (manual moves).
        source_label, sources: "Panorama" or "Demo episode", and their names.
        checkpoint_path: initial text of the checkpoint path box.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        *,
        steps_per_s: float,
        step_sizes_deg: tuple[float, ...],
        source_label: str,
        sources: tuple[str, ...],
        checkpoint_path: str = "",
    ):
        self.status = gui.add_markdown("starting…")
        self.error = gui.add_markdown("", visible=False)
        with gui.add_folder("Playback"):
            self.play = gui.add_button("Play")
            self.step = gui.add_button("Step")
            self.reset = gui.add_button("Reset")
            self.speed = gui.add_slider(
                "Speed (steps/s)", min=1.0, max=30.0, step=1.0, initial_value=steps_per_s
            )
            self.deterministic = gui.add_checkbox("Deterministic actions", initial_value=False)
        with gui.add_folder("Eye"):
            blank = np.zeros((8, 8, 3), np.uint8)
            self.view_image = gui.add_image(blank, label="eye view")
            self.pyramid_image = gui.add_image(blank, label="foveal pyramid (fovea first)")
            self.target_image = gui.add_image(blank, label="target view")
        with gui.add_folder("Policy"):
            self.picker: viser.GuiDropdownHandle[str] = gui.add_dropdown(
                "Checkpoint", options=("…",)
            )
            self.path = gui.add_text("Checkpoint path", initial_value=checkpoint_path)
            self.load = gui.add_button("Load checkpoint")
            self.probs = gui.add_html("")
            self.value_plot = gui.add_uplot(
                data=(np.zeros(2), np.zeros(2)),
                series=({"label": "step"}, {"label": "value", "stroke": "#e8a33d", "width": 2}),
                scales={"x": {"time": False}},
                title="value estimate",
                aspect=2.5,
            )
        with gui.add_folder("Manual control"):
            self.manual = gui.add_checkbox("Take over the eye", initial_value=False)
            steps = tuple(f"{s:g}" for s in step_sizes_deg)
            self.step_size: viser.GuiDropdownHandle[str] = gui.add_dropdown(
                "Step (deg)", options=steps, initial_value=steps[0]
            )
            self.moves = [
                (gui.add_button_group("Move" if i == 0 else " ", [b for b, _ in row]), dict(row))
                for i, row in enumerate(MOVES)
            ]
            self.click_target = gui.add_checkbox(
                "Click on the sphere sets the target", initial_value=True
            )
        with gui.add_folder("Scene"):
            self.source: viser.GuiDropdownHandle[str] = gui.add_dropdown(
                source_label, options=sources, initial_value=sources[0]
            )
            self.show_arm = gui.add_checkbox("Show arm", initial_value=True)
        self.checkpoints: dict[str, Path | None] = {}
        self._values: deque[float] = deque(maxlen=120)

    def controls(self) -> Controls:
        return Controls(
            steps_per_s=float(self.speed.value),
            deterministic=bool(self.deterministic.value),
            manual=bool(self.manual.value),
            step_deg=float(self.step_size.value),
        )

    # (viser's value setters are typed apart from their getters, which mypy reads as read-only)

    def set_step_sizes(self, step_sizes_deg: tuple[float, ...]) -> None:
        steps = tuple(f"{s:g}" for s in step_sizes_deg)
        if tuple(self.step_size.options) != steps:
            self.step_size.options = steps
            self.step_size.value = steps[0]  # type: ignore[misc]

    def set_source(self, name: str) -> None:
        self.source.value = name  # type: ignore[misc]

    def set_checkpoints(self, labels: dict[str, Path | None], chosen: Path | None) -> None:
        """Add ``labels`` (name -> checkpoint, None: untrained) to the picker, select ``chosen``."""
        self.checkpoints.update(labels)
        options = tuple(self.checkpoints)
        if tuple(self.picker.options) != options:
            self.picker.options = options
        self.picker.value = self.label_of(chosen)  # type: ignore[misc]

    def label_of(self, checkpoint: Path | None) -> str:
        return next(
            (k for k, v in self.checkpoints.items() if v == checkpoint), self.picker.options[0]
        )

    def show_error(self, message: str | None) -> None:
        self.error.visible = message is not None
        if message is not None:
            self.error.content = f"**Error:** {message}"

    def clear_values(self) -> None:
        self._values.clear()

    def show(self, snap: Snapshot, *, action_names: tuple[str, ...], status: str) -> None:
        """Update every display for a snapshot."""
        self.view_image.image = snap.view
        self.pyramid_image.image = pyramid_strip(snap.crops)
        if snap.target_view is not None:
            self.target_image.image = snap.target_view
        self.target_image.visible = snap.target_view is not None
        self.probs.content = probabilities_html(action_names, snap.probs, snap.last_action)
        self._values.append(snap.value)
        y = np.asarray(self._values)
        x = np.arange(len(y), dtype=np.float64)
        self.value_plot.data = (x, y) if len(y) > 1 else (np.zeros(2), np.repeat(y, 2))
        az, el = (math.degrees(a) for a in snap.gaze)
        self.status.content = (
            f"{status}  \n**step** {snap.step} · az {az:+.1f}° el {el:+.1f}° · "
            f"reward {snap.reward:.3f} · **value** {snap.value:+.3f}"
        )


__all__ = ["HOTKEYS", "MOVES", "Controls", "ViewerGui", "probabilities_html", "pyramid_strip"]
