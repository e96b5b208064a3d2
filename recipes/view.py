"""Watch the eye search (and act) live in the browser: the same app as ``eyerl view``.

Usage:
    python recipes/view.py                                  # untrained cpu-demo policy, shipped panoramas
    python recipes/view.py --checkpoint runs/demo           # a scene-search / AVP run (its checkpoints in the picker)
    python recipes/view.py --data demos/ --checkpoint runs/bcrl   # demo mode: video, arm, tool paths
    python recipes/view.py --host 0.0.0.0 --port 8080       # listen beyond this machine (explicitly)

Opens http://127.0.0.1:8080 by default; Ctrl-C stops it.
"""

from __future__ import annotations

import tyro

from eyerl.cli import ViewCommand

if __name__ == "__main__":
    raise SystemExit(tyro.cli(ViewCommand).run())
