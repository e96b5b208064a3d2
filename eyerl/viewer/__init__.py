"""The gaze viewer: watch an eye policy search (and, in demo mode, act) live in the browser.

::

    from eyerl.viewer import GazeViewer, SessionConfig, ViewerConfig
    viewer = GazeViewer(ViewerConfig(session=SessionConfig(panorama=path), port=8080)).start()
    viewer.step()
    viewer.stop()

or ``eyerl view [--panorama PATH] [--data DATASET] [--checkpoint RUN_DIR] [--port N]``. The
server listens on 127.0.0.1 unless another host is asked for explicitly.

Modules: ``session`` (env + policy, no browser), ``geometry`` (scene maths), ``scene`` and
``gui`` (drawing), ``checkpoints`` (the picker's search), ``app`` (the server and its worker).
"""

from eyerl.viewer.app import GazeViewer, ViewerConfig, ViewerHostError, is_loopback
from eyerl.viewer.checkpoints import checkpoint_label, find_checkpoints
from eyerl.viewer.gui import Controls, ViewerGui, probabilities_html, pyramid_strip
from eyerl.viewer.scene import GazeScene, panorama_mesh
from eyerl.viewer.session import ArmPose, GazeSession, SessionConfig, Snapshot

__all__ = [
    "ArmPose",
    "Controls",
    "GazeScene",
    "GazeSession",
    "GazeViewer",
    "SessionConfig",
    "Snapshot",
    "ViewerConfig",
    "ViewerGui",
    "ViewerHostError",
    "checkpoint_label",
    "find_checkpoints",
    "is_loopback",
    "panorama_mesh",
    "probabilities_html",
    "pyramid_strip",
]
