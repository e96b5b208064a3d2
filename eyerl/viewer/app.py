"""The gaze viewer: a viser app that shows an eye policy searching (and acting) live.

::

    viewer = GazeViewer(ViewerConfig(checkpoint=Path("runs/demo"))).start()
    print(viewer.url)          # http://127.0.0.1:8080
    viewer.step()              # one policy step (also what the Step button does)
    viewer.stop()              # frees the port

Threads: viser runs GUI and click callbacks on its own threads; they only queue commands. One
worker thread runs every command and every playback step (env, renderer, policy) and pushes
the result to the scene, reading the GUI's values once per step. The public methods
(:meth:`GazeViewer.step`, :meth:`~GazeViewer.reset`, ...) do the same work synchronously under
the same lock, so tests and scripts can drive the viewer without a browser.

The scene is the world frame of docs/conventions.md (the eye at the origin, x forward, z up):
the panorama on a sphere around the eye, the eye's frustum showing its view, the gaze trail on
the sphere, the target's outline, and in demo mode the UR5e placed by the dataset's
``T_eye_urbase`` with its demonstrated and predicted tool paths.
"""

from __future__ import annotations

import functools
import ipaddress
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
import viser

from .checkpoints import checkpoint_label, find_checkpoints
from .gui import HOTKEYS, Controls, ViewerGui
from .scene import GazeScene
from .session import GazeSession, SessionConfig, Snapshot


class ViewerHostError(ValueError):
    """The viewer was asked to listen on a non-loopback address without explicit consent."""


def is_loopback(host: str) -> bool:
    """True for "localhost" and loopback IP addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ViewerConfig:
    """The viewer app.

    Args:
        session: what is shown (panoramas or a demo dataset, the untrained policy, the env).
        checkpoint: a run directory, a folder of run directories or a checkpoint; the picker
            lists every checkpoint found and the latest is loaded first. A bad path is reported
            in the GUI and the untrained policy runs.
        checkpoint_roots: further folders the GUI's checkpoint path box may load from. The box
            reads only paths inside ``checkpoint`` or one of these (symlinks resolved), so a
            browser cannot make the server walk any path it can reach.
        host: address to listen on. Only loopback addresses unless ``allow_remote``.
        port: port to listen on (0: any free port; viser moves up from a busy one).
        allow_remote: consent to listen on a non-loopback address (``eyerl view --host``).
        play_on_start: start playing, rather than paused.
        steps_per_s: initial playback speed.
        sphere_radius: radius of the panorama sphere, metres of the world frame.
        sphere_width: width of the panorama texture on the sphere (search mode).
        sphere_refresh_s: demo mode: least time between video-frame updates of the sphere.
        torch_threads: torch's intra-op threads while the viewer runs (restored by ``stop``).
            One by default: a B = 1 step is too small to gain from more, and on busy cores
            more threads make it many times slower. None leaves torch's setting alone.
    """

    session: SessionConfig = field(default_factory=SessionConfig)
    checkpoint: Path | None = None
    checkpoint_roots: tuple[Path, ...] = ()
    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote: bool = False
    play_on_start: bool = True
    steps_per_s: float = 10.0
    sphere_radius: float = 10.0
    sphere_width: int = 2048
    sphere_refresh_s: float = 0.5
    torch_threads: int | None = 1

    def __post_init__(self) -> None:
        if not self.allow_remote and not is_loopback(self.host):
            raise ViewerHostError(
                f"refusing to listen on {self.host!r}: it is not a loopback address, so anyone "
                f"who can reach this machine could connect. Ask for it explicitly with "
                f"`eyerl view --host {self.host}` (ViewerConfig(allow_remote=True))."
            )
        if not 0 <= self.port <= 65535:
            raise ValueError(f"ViewerConfig: port must lie in [0, 65535], got {self.port}")
        if not 0 < self.steps_per_s <= 60:
            raise ValueError(
                f"ViewerConfig: steps_per_s must lie in (0, 60], got {self.steps_per_s}"
            )


UNTRAINED = "untrained"


class GazeViewer:
    """The viser app over a :class:`GazeSession`; see the module docstring.

    Attributes (after :meth:`start`): ``session``, ``server``, ``gui`` (:class:`ViewerGui`),
    ``scene`` (:class:`GazeScene`), ``last`` (the latest :class:`Snapshot`), ``errors`` (every
    error reported) and ``steps_per_s`` (measured: env, render, policy and drawing).
    """

    def __init__(self, config: ViewerConfig | None = None):
        self.config = config or ViewerConfig()
        self.errors: list[str] = []
        self.last: Snapshot | None = None
        self.steps_per_s = math.nan
        self.server: viser.ViserServer | None = None
        self._lock = threading.RLock()
        self._commands: queue.Queue[Callable[[], object]] = queue.Queue()
        self._halt = threading.Event()
        self._playing = threading.Event()
        self._worker: threading.Thread | None = None

    # -- lifecycle ----------------------------------------------------------------------------

    def start(self) -> GazeViewer:
        """Build the session, start the server and the worker thread; returns self."""
        cfg = self.config
        self._threads_before = torch.get_num_threads()
        self._use_threads()
        try:
            self.session = GazeSession(cfg.session)
            self.server = viser.ViserServer(host=cfg.host, port=cfg.port, verbose=False)
            self.server.gui.configure_theme(control_width="large")
            self.scene = GazeScene(
                self.server, self.session.view_camera, radius=cfg.sphere_radius,
                refresh_s=cfg.sphere_refresh_s,
            )  # fmt: skip
            self.gui = ViewerGui(
                self.server.gui, steps_per_s=cfg.steps_per_s,
                step_sizes_deg=self.session.action_set.steps_deg,
                source_label="Panorama" if self.session.mode == "search" else "Demo episode",
                sources=tuple(self.session.sources), checkpoint_path=str(cfg.checkpoint or ""),
            )  # fmt: skip
            self.gui.set_checkpoints({f"{UNTRAINED} {cfg.session.model}": None}, None)
            self._connect()
            if cfg.checkpoint is not None:
                self.load_checkpoint(cfg.checkpoint)
            self._publish(self.session.snapshot())
        except BaseException:
            self.stop()  # leave nothing listening
            raise
        if cfg.play_on_start:
            self.play(True)
        self._worker = threading.Thread(target=self._run, name="eyerl-viewer", daemon=True)
        self._worker.start()
        return self

    def stop(self) -> None:
        """Stop the worker and the server (the port is free when this returns)."""
        self._halt.set()
        if self._worker is not None:
            self._worker.join(timeout=30)
        if self.server is not None:
            self.server.stop()
            self.server = None
        if getattr(self, "session", None) is not None:
            self.session.close()
        if self.config.torch_threads is not None and hasattr(self, "_threads_before"):
            torch.set_num_threads(self._threads_before)

    def serve_forever(self) -> None:
        """Start, print the address, and run until Ctrl-C."""
        self.start()
        print(f"eyerl view: open {self.url} (Ctrl-C to stop)", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def __enter__(self) -> GazeViewer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        assert self.server is not None, "GazeViewer: not started"
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.config.host
        return f"http://{f'[{host}]' if ':' in host else host}:{self.port}"

    # -- public actions (synchronous; the GUI queues the same calls) --------------------------

    def step(self, action: int | None = None) -> Snapshot:
        """One step: ``action`` or the policy's (argmax or sampled, per the GUI)."""
        with self._lock:
            return self._step(self.gui.controls(), action)

    def reset(self) -> None:
        with self._lock:
            self.session.reset()
            self.gui.clear_values()
            self._publish(self.session.snapshot())

    def load_checkpoint(self, path: Path | str | None) -> bool:
        """Load a run directory, a folder of runs or a checkpoint (None: the untrained preset):
        every checkpoint under ``path`` joins the picker and the most recent one is loaded. On
        failure, report it in the GUI and keep the current policy; returns whether it loaded."""
        with self._lock:
            labels: dict[str, Path | None] = {}
            newest: Path | None = None
            try:
                if path is not None:
                    root = Path(path)
                    found = find_checkpoints(root)
                    labels = {checkpoint_label(p, root): p for p in found}
                    # the most recently written; ties go to the later one in the list
                    newest = max(reversed(found), key=lambda p: p.stat().st_mtime)
                self.session.load_policy(newest)
            except Exception as err:
                self.report_error(f"could not load checkpoint {path}: {err}")
                return False
            self.gui.set_checkpoints(labels, newest)
            self._after_policy_change()
            return True

    def load_from_box(self, text: str | None) -> bool:
        """Load what the GUI's path box names, only inside the configured checkpoint roots
        (:attr:`ViewerConfig.checkpoint_roots` and ``checkpoint``); returns whether it loaded."""
        if text is None:
            return self.load_checkpoint(None)
        path = Path(text).expanduser().resolve()
        roots = [
            Path(r).expanduser().resolve()
            for r in (self.config.checkpoint, *self.config.checkpoint_roots)
            if r is not None
        ]
        if not any(path == root or path.is_relative_to(root) for root in roots):
            allowed = ", ".join(str(r) for r in roots) or "none (start with --checkpoint DIR)"
            self.report_error(
                f"could not load checkpoint {text}: outside the checkpoint folders this viewer "
                f"serves ({allowed})"
            )
            return False
        return self.load_checkpoint(path)

    def select_source(self, index: int) -> None:
        """Show panorama (search) or demo episode ``index`` of the session's sources."""
        with self._lock:
            self.session.select_source(index)
            self.gui.set_source(self.session.sources[index])
            self.gui.clear_values()
            self._publish(self.session.snapshot())

    def set_target(self, azimuth: float, elevation: float) -> None:
        """Search mode: the view at (azimuth, elevation) rad becomes the target."""
        with self._lock:
            self.session.set_target(azimuth, elevation)
            self._publish(self.session.snapshot())

    def report_error(self, message: str) -> None:
        """Show an error in the GUI (status panel and a notification); the app keeps running."""
        self.errors.append(message)
        print(f"eyerl view: error: {message}", flush=True)
        if self.server is None or not hasattr(self, "gui"):
            return
        self.gui.show_error(message)
        for client in self.server.get_clients().values():
            client.add_notification("Error", message, color="red", auto_close_seconds=15.0)

    # -- the worker ---------------------------------------------------------------------------

    def _use_threads(self) -> None:
        if self.config.torch_threads is not None:
            torch.set_num_threads(self.config.torch_threads)

    def _run(self) -> None:
        self._use_threads()  # (per thread for OpenMP builds)
        due = time.perf_counter()
        while not self._halt.is_set():
            try:
                command = self._commands.get(timeout=0.01)
            except queue.Empty:
                command = None
            if command is not None:
                self._guarded(command)
                continue
            if not self._playing.is_set():
                last = self.last
                if last is not None and self.scene.sphere_is_stale(last):  # a throttled frame
                    self._guarded(functools.partial(self._update_sphere, last))
                continue
            now = time.perf_counter()
            if now < due:
                time.sleep(min(due - now, 0.01))
                continue
            controls = self.gui.controls()
            due = max(due + 1.0 / controls.steps_per_s, now)
            self._guarded(functools.partial(self._step, controls))

    def _guarded(self, command: Callable[[], object]) -> None:
        with self._lock:
            try:
                command()
            except Exception as err:  # keep serving: show it, don't die
                self.report_error(f"{type(err).__name__}: {err}")

    def _queue(self, command: Callable[[], object]) -> None:
        self._commands.put(command)

    def _step(self, controls: Controls, action: int | None = None) -> Snapshot:
        if action is None and controls.manual:
            action = 0  # taken over: the eye stays unless moved by hand
        t0 = time.perf_counter()
        snap = self.session.step(action, deterministic=controls.deterministic)
        self._publish(snap)
        rate = 1.0 / max(time.perf_counter() - t0, 1e-6)
        self.steps_per_s = (
            rate if math.isnan(self.steps_per_s) else 0.8 * self.steps_per_s + 0.2 * rate
        )
        return snap

    def _move(self, direction: str) -> None:
        controls = self.gui.controls()
        name = "stay" if direction == "stay" else f"{direction} {controls.step_deg:g}"
        self._step(controls, self.session.action_set.index(name))

    def play(self, playing: bool = True) -> None:
        """Start (or with False, pause) playback at the GUI's speed."""
        if playing:
            self._playing.set()
        else:
            self._playing.clear()
        self.gui.play.label = "Pause" if playing else "Play"

    def _load_one(self, path: Path | None) -> None:
        """Load one checkpoint from the picker (the list stays as it is)."""
        try:
            self.session.load_policy(path)
        except Exception as err:
            self.report_error(f"could not load checkpoint {path}: {err}")
            self.gui.set_checkpoints({}, self.session.checkpoint)
            return
        self._after_policy_change()

    def _after_policy_change(self) -> None:
        """A new policy may bring a new camera or action set: rebuild what depends on them."""
        self.gui.show_error(None)
        self.gui.set_step_sizes(self.session.action_set.steps_deg)
        self.gui.clear_values()
        self.scene.set_camera(self.session.view_camera)
        self._publish(self.session.snapshot())

    def _update_sphere(self, snap: Snapshot) -> None:
        self.scene.update_sphere(snap, lambda: self.session.sphere_image(self.config.sphere_width))

    def _publish(self, snap: Snapshot) -> None:
        """Draw a snapshot: scene and GUI, in one batch of messages."""
        assert self.server is not None
        self.last, s = snap, self.session
        rate = "–" if math.isnan(self.steps_per_s) else f"{self.steps_per_s:.1f}"
        status = (
            f"**{s.mode}** · {s.source_name}  \n**policy** {s.policy_name}  \n"
            f"**speed** {rate} steps/s"
        )
        with self.server.atomic():
            self._update_sphere(snap)
            self.scene.draw(snap, show_arm=bool(self.gui.show_arm.value))
            self.gui.show(snap, action_names=s.action_set.names, status=status)

    # -- what the controls do (viser's threads: queue the work, never do it here) -------------

    def _connect(self) -> None:
        assert self.server is not None
        gui, api = self.gui, self.server.gui
        gui.play.on_click(lambda _: self.play(not self._playing.is_set()))
        gui.step.on_click(lambda _: self._queue(self._step_now))
        gui.reset.on_click(lambda _: self._queue(self.reset))
        gui.load.on_click(self._on_load)
        gui.picker.on_update(self._on_pick)
        gui.source.on_update(self._on_source)
        for group, moves in gui.moves:
            group.on_click(functools.partial(self._on_move, moves))
        for key, direction in HOTKEYS:
            command = api.add_command(f"Move the eye {direction}", hotkey=key)  # type: ignore[arg-type]
            command.on_trigger(functools.partial(self._on_hotkey, direction))
        api.add_command("Step", hotkey="N").on_trigger(lambda _: self._queue(self._step_now))
        api.add_command("Play / pause", hotkey="P").on_trigger(
            lambda _: self.play(not self._playing.is_set())
        )
        self.server.scene.on_click()(self._on_click)

    def _step_now(self) -> None:
        self._step(self.gui.controls())

    def _on_move(self, moves: dict[str, str], event: viser.GuiEvent) -> None:
        self._queue(functools.partial(self._move, moves[event.target.value]))

    def _on_hotkey(self, direction: str, _: object) -> None:
        self._queue(functools.partial(self._move, direction))

    def _on_load(self, _: viser.GuiEvent) -> None:
        path = self.gui.path.value.strip() or None
        self._queue(functools.partial(self.load_from_box, path))

    def _on_pick(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # set by the viewer itself
        path = self.gui.checkpoints.get(self.gui.picker.value)
        self._queue(functools.partial(self._load_one, path))

    def _on_source(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        index = self.session.sources.index(self.gui.source.value)
        self._queue(functools.partial(self.select_source, index))

    def _on_click(self, event: viser.SceneClickEvent) -> None:
        if not self.gui.click_target.value or self.session.mode != "search":
            return
        hit = self.scene.click_to_gaze(event)
        if hit is not None:
            self._queue(functools.partial(self.set_target, *hit))


__all__ = ["GazeViewer", "ViewerConfig", "ViewerHostError", "is_loopback"]
