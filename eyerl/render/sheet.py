"""Contact sheets: a grid of rendered views for looking at, as one uint8 image."""

from __future__ import annotations

import cv2
import numpy as np
from jaxtyping import Float
from torch import Tensor

from eyerl.render.sampler import as_numpy_image


def contact_sheet(
    views: Float[Tensor, "B L 3 R R"], labels: list[str] | None = None, *, gap: int = 4
) -> np.ndarray:
    """Rows = gazes, columns = pyramid levels (fovea first); an optional label per row."""
    b, nl, _, r, _ = views.shape
    label_h = 22 if labels else 0
    sheet = np.full((b * (r + gap + label_h) + gap, nl * (r + gap) + gap, 3), 255, np.uint8)
    for i in range(b):
        y = gap + i * (r + gap + label_h)
        if labels:
            cv2.putText(
                sheet,
                labels[i],
                (gap, y + 16),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
        for j in range(nl):
            x = gap + j * (r + gap)
            sheet[y + label_h : y + label_h + r, x : x + r] = as_numpy_image(views[i, j])
    return sheet
