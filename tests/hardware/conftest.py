"""Hardware tests run real threads against 20-50 ms reply deadlines.

The root conftest imports torch, which leaves about a million long-lived objects; a full
garbage collection then pauses every thread for 50-80 ms, long enough for a simulated motor
(which shares this process) to miss a reply deadline. Freezing the objects that exist after
import keeps collections short. A real deployment that imports torch next to the gimbal
driver wants the same (``gc.freeze()`` once after start-up).
"""

from __future__ import annotations

import gc

import pytest


@pytest.fixture(scope="session", autouse=True)
def _freeze_long_lived_objects() -> None:
    gc.collect()
    gc.freeze()
