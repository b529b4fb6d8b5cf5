"""One ``viser.ViserServer`` inside the app, with a scene per browser client bound to an execution.

Binding. viser listens on 127.0.0.1 only, checks no Origin and has no authentication, so pages never
reach it directly: they embed the app's proxy (``server.viewer.proxy``, which checks access, a
per-view capability and the Origin), and the proxy's websocket to viser has a *path* naming what it
shows: ``/knotlab/e/{execution_id}/{view_key}/{secret}`` (``upstream_path``), ``secret`` an HMAC of
the execution and view keyed by a random per-process key that never leaves this process (viser's
server accepts a websocket on any path). When a client connects, the bridge checks that path and
draws the execution's current state into ``client.scene`` for that client only; a client that
connected to viser's port itself (any other path, a wrong secret) is bound to nothing and sees an
empty table. ``view_key`` (chosen by the page, e.g. one per
tab) lets the API address "the viewer of this tab" (play a replay there). After a server restart
the page's viser client reconnects through the proxy (whose path stays valid with the same token;
without one the page fetches a new URL, ``web/js/player.js`` ``refreshView``) and is bound again.
``bind(client_id, ...)`` rebinds a client explicitly, ``bind_view(view_key, ...)`` the clients of a page's view when the
page moves on to another execution (without reloading viser). Such a client's path still names the
page's first execution: after a server restart it shows that one until the page plays a candidate
(``play`` addresses the view key and rebinds it).

Playback. ``play`` loads a candidate's replay (rope nodes, gripper poses and openings, frame times;
the action, then the pull test's frames if it was pulled) and animates it at real speed in the
client's scene, interpolating between the stored frames; the page's own timeline drives it (play /
control: pause, resume, seek), and the client's GUI only gets a label saying what plays and which
frames are the pull (steps and frames counted from 1, as on the page).

Framing and layers. When a client is shown a state (bound, or its execution moved on) its camera is
set to frame the rope (``scene.rope_camera``); a replay keeps the camera the labeller has. Each view
key has the labeller's layer visibility (``server.viewer.layers``: current / demo / warped cloud,
warped gripper paths; ``set_layers``, ``POST /api/viewer/layers``); a replay draws its candidate's
layers as soon as their warp is computed (on the bridge's own thread, cached), and the current cloud
of the step beside it. ``ClientView.drawn`` says the client shows a state (the page covers the view
with a message until it does).

The connection path is read from viser's websocket server (``_live_connections``, private in viser
1.1.1: its public API, ``ViserServer.get_clients()`` and ``ClientHandle``, says nothing of a client's
websocket request); ``connection_path`` is the one place that does it and
``tests/server/test_viewer.py`` checks that it still works.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import re
import secrets
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from core.sim.state import RopeState
from db.models import Execution, Step
from server.labeling import views as labeling_views
from server.labeling.libraries import LibraryRegistry
from server.labeling.simulator import state_digest
from server.labeling.task_info import task_info
from server.settings import Settings
from server.viewer import scene as draw
from server.viewer.layers import DEFAULT_VISIBLE, CandidateLayers, LayerCache, LayerName, candidate_layers

log = logging.getLogger(__name__)

VIEW_KEY_PATTERN = r"^[A-Za-z0-9_\-]{1,64}$"
PATH_RE = re.compile(r"^/knotlab/e/(\d+)/([A-Za-z0-9_\-]{1,64})/([0-9a-f]{64})/?$")
FPS = 30.0


def connection_path(server: viser.ViserServer, client_id: int) -> str | None:
    """The URL path the client's websocket connected to, if viser lets us see it."""
    websock = getattr(server, "_websock_server", None)
    connection = getattr(websock, "_live_connections", {}).get(client_id)
    request = getattr(connection, "request", None)
    return getattr(request, "path", None)


@dataclass
class Player:
    """A candidate replay animating in one client's scene."""

    segment: str
    step: int
    times_t: np.ndarray
    rope_tk3: np.ndarray
    hmats_tg44: np.ndarray
    opening_tg: np.ndarray
    pull_from: int | None = None  # frames from here on are the pull test's
    t: float = 0.0
    playing: bool = True
    speed: float = 1.0
    handles: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return float(self.times_t[-1])

    def frame_index(self) -> int:
        return int(np.clip(np.searchsorted(self.times_t, self.t, side="right") - 1, 0, len(self.times_t) - 1))


@dataclass
class ClientView:
    client: viser.ClientHandle
    verified: bool = False  # connected on the bridge's secret path (through the app's proxy)
    execution_id: int | None = None
    view_key: str | None = None
    player: Player | None = None
    gui: dict[str, Any] = field(default_factory=dict)
    lock: threading.RLock = field(default_factory=threading.RLock)
    drawn: bool = False  # a state (or a replay) is in its scene
    layer_handles: dict[LayerName, list[Any]] = field(default_factory=dict)  # what set_layers shows / hides


@dataclass(frozen=True)
class StepScene:
    """What the layers of a step's candidates are computed from."""

    cloud_n3: np.ndarray
    state_sha: str
    task: str
    library_id: int | None


class ViewerBridge:
    def __init__(self, server: viser.ViserServer, session_factory: sessionmaker[Session],
                 libraries: LibraryRegistry | None = None) -> None:
        self.server = server
        self.session_factory = session_factory
        self.libraries = libraries
        self.layer_cache = LayerCache()
        self._layer_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-layers")
        self._visible: dict[str, dict[LayerName, bool]] = {}  # view key -> the labeller's layer choice
        self._views: dict[int, ClientView] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._secret = secrets.token_bytes(32)  # keys upstream_path; never leaves this process
        # Labellers get the scene, not viser's tools: no share button (it would publish the scene
        # through viser's public relay), no logo, and its control panel (scene tree, developer
        # settings) starts minimized; viser 1.1.1 has no public switch to remove those two.
        server.gui.configure_theme(show_share_button=False, show_logo=False)
        server.gui.main_panel.minimize()
        server.scene.set_up_direction("+z")
        # Default lights only: the HDRI environment map costs a software-rendering browser ~5 CPU-s
        # per connection (measured with headless chromium) and adds nothing visible to this scene.
        server.scene.configure_environment_map(hdri=None)
        server.initial_camera.position = (0.0, -1.0, 0.9)  # the whole table, from the robot's side
        server.initial_camera.look_at = (0.0, 0.0, 0.0)
        draw.draw_table(server.scene)  # shared by every client
        server.on_client_connect(self._connected)
        server.on_client_disconnect(self._disconnected)
        self._animator = threading.Thread(target=self._animate, name="viser-animator", daemon=True)
        self._animator.start()

    @classmethod
    def start(cls, *, settings: Settings, session_factory: sessionmaker[Session],
              libraries: LibraryRegistry | None = None) -> ViewerBridge:
        server = viser.ViserServer(host="127.0.0.1", port=settings.viser_port, label="knotlab", verbose=False)
        bridge = cls(server, session_factory, libraries)
        log.info("viser viewer on http://127.0.0.1:%d", bridge.port)
        return bridge

    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        self._stop.set()
        self._animator.join(2)
        self._layer_pool.shutdown(wait=False, cancel_futures=True)
        self.server.stop()

    # -- clients ----------------------------------------------------------------------------------

    def _view_secret(self, execution_id: int, view_key: str) -> str:
        return hmac.new(self._secret, f"{execution_id}/{view_key}".encode(), hashlib.sha256).hexdigest()

    def upstream_path(self, execution_id: int, view_key: str) -> str:
        """The websocket path on viser's port that shows ``execution_id`` in view ``view_key`` (for the proxy)."""
        return f"/knotlab/e/{execution_id}/{view_key}/{self._view_secret(execution_id, view_key)}"

    def _connected(self, client: viser.ClientHandle) -> None:
        view = ClientView(client)
        with self._lock:
            self._views[client.client_id] = view
        path = connection_path(self.server, client.client_id)
        match = PATH_RE.match(path or "")
        if match and hmac.compare_digest(match.group(3), self._view_secret(int(match.group(1)), match.group(2))):
            view.verified = True
            self.bind(client.client_id, int(match.group(1)), view_key=match.group(2))
        else:
            log.warning("viser client %s connected without a valid view secret: it is shown no execution",
                        client.client_id)

    def _disconnected(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._views.pop(client.client_id, None)

    def view(self, client_id: int) -> ClientView | None:
        """What that client shows (None if it is not connected)."""
        with self._lock:
            return self._views.get(client_id)

    def clients(self) -> list[dict[str, Any]]:
        with self._lock:
            views = list(self._views.values())
        return [{"client_id": v.client.client_id, "execution_id": v.execution_id, "view_key": v.view_key,
                 "drawn": v.drawn,
                 "playing": None if v.player is None else {"segment": v.player.segment, "step": v.player.step,
                                                          "t": v.player.t, "playing": v.player.playing}}
                for v in views]

    def _targets(self, *, client_id: int | None = None, view_key: str | None = None,
                 execution_id: int | None = None) -> list[ClientView]:
        with self._lock:
            views = [v for v in self._views.values() if v.verified]  # never show a scene to any other client
        if client_id is not None:
            views = [v for v in views if v.client.client_id == client_id]
        if view_key is not None:
            views = [v for v in views if v.view_key == view_key]
        if execution_id is not None:
            views = [v for v in views if v.execution_id == execution_id]
        return views

    def bind(self, client_id: int, execution_id: int, *, view_key: str | None = None) -> bool:
        """Show ``execution_id``'s current state to that client; False if no such client."""
        views = self._targets(client_id=client_id)
        if not views:
            return False
        view = views[0]
        with view.lock:
            view.execution_id = execution_id
            if view_key is not None:
                view.view_key = view_key
        self._redraw(view)
        return True

    def bind_view(self, view_key: str, execution_id: int) -> int:
        """Show ``execution_id`` in every client of ``view_key``; returns how many there were."""
        views = self._targets(view_key=view_key)
        for view in views:
            self.bind(view.client.client_id, execution_id)
        return len(views)

    def execution_changed(self, execution_id: int) -> None:
        for view in self._targets(execution_id=execution_id):
            self._redraw(view)

    def _redraw(self, view: ClientView) -> None:
        try:
            state = self._current_state(view.execution_id) if view.execution_id is not None else None
            with view.lock:
                scene = view.client.scene
                scene.reset()
                view.player = None  # its handles are gone (a replay started since the caller's check, too)
                self._clear_gui(view)
                view.layer_handles = {}
                view.drawn = False
                if state is None:
                    return
                nodes, cloud, radius = state
                with view.client.atomic():
                    handles = draw.draw_state(scene, nodes_k3=nodes, cloud_n3=cloud, radius=radius,
                                              cloud_visible=self.visible(view)["current_cloud"])
                    self._frame_rope(view, nodes, radius)
                if "cloud" in handles:
                    view.layer_handles["current_cloud"] = [handles["cloud"]]
                view.drawn = True
        except Exception:  # noqa: BLE001 - a broken viewer must never break a labeling request
            log.exception("could not draw execution %s for viser client %s", view.execution_id,
                          view.client.client_id)

    def _current_state(self, execution_id: int) -> tuple[np.ndarray, np.ndarray, float] | None:
        with self.session_factory() as session:
            task = session.scalar(select(Execution.task).where(Execution.id == execution_id))
            if task is None:
                return None
            last = session.scalar(select(func.max(Step.index)).where(Step.execution_id == execution_id))
            row = session.execute(select(Step.state, Step.cloud_xyz).where(
                Step.execution_id == execution_id, Step.index == last)).one_or_none()
        if row is None:
            return None
        rope = task_info(task).rope
        nodes = RopeState.from_array(row[0], link_length=rope.link_length).nodes()
        return nodes, np.asarray(row[1]), rope.radius

    def _frame_rope(self, view: ClientView, nodes_k3: np.ndarray, radius: float) -> None:
        camera = view.client.camera
        try:
            aspect = camera.image_width / max(camera.image_height, 1)
            position, look_at = draw.rope_camera(nodes_k3, fov=camera.fov, aspect=aspect, radius=radius)
            camera.up_direction = (0.0, 0.0, 1.0)
            camera.position = position  # (moves look_at along with it: set look_at after)
            camera.look_at = look_at
        except Exception:  # noqa: BLE001 - the state is drawn all the same, seen from where the camera is
            log.warning("could not frame the rope for viser client %s", view.client.client_id, exc_info=True)

    # -- layers -----------------------------------------------------------------------------------

    def visible(self, view: ClientView) -> dict[LayerName, bool]:
        """The layer visibility of the view's key (the defaults until its labeller chooses)."""
        with self._lock:
            return {**DEFAULT_VISIBLE, **self._visible.get(view.view_key or "", {})}

    def set_layers(self, visible: dict[LayerName, bool], *, client_id: int | None = None,
                   view_key: str | None = None) -> list[ClientView]:
        """Show / hide layers in the matching clients (and in what they draw later); returns them."""
        views = self._targets(client_id=client_id, view_key=view_key)
        with self._lock:
            for key in {view_key, *(v.view_key for v in views)} - {None}:
                self._visible[str(key)] = {**self._visible.get(str(key), {}), **visible}
        for view in views:
            with view.lock, view.client.atomic():
                for name, shown in visible.items():
                    for handle in view.layer_handles.get(name, []):
                        handle.visible = shown
        return views

    def _step_scene(self, session: Session, execution_id: int, step: int) -> StepScene | None:
        row = session.execute(select(Step.cloud_xyz, Step.state, Execution.task, Execution.library_id)
                              .join(Execution, Execution.id == Step.execution_id)
                              .where(Step.execution_id == execution_id, Step.index == step)).one_or_none()
        if row is None:
            return None
        return StepScene(np.asarray(row[0], np.float64), state_digest(row[1]), row[2], row[3])

    def layers_of(self, execution_id: int, step: int, segment: str, where: StepScene) -> CandidateLayers | None:
        """The candidate's layers (cached); None if its library is not loaded here."""
        lib = self.libraries.by_row_id(where.library_id) if self.libraries is not None else None
        if lib is None or segment not in lib.library.names:
            return None
        mdp = task_info(where.task).mdp
        return self.layer_cache.get((execution_id, step, segment, where.state_sha),
                                    lambda: candidate_layers(lib.library[segment], where.cloud_n3, mdp))

    def _draw_candidate_layers(self, view: ClientView, player: Player, execution_id: int, where: StepScene) -> None:
        try:
            layers = self.layers_of(execution_id, player.step, player.segment, where)
            if layers is None:
                return
            with view.lock:
                if view.player is not player:  # another candidate or state meanwhile
                    return
                visible = self.visible(view)
                scene = view.client.scene
                with view.client.atomic():
                    view.layer_handles["demo_cloud"] = [draw.draw_demo_cloud(
                        scene, demo_cloud_n3=layers.demo_cloud_n3, visible=visible["demo_cloud"])]
                    view.layer_handles["warped_cloud"] = [draw.draw_warped_cloud(
                        scene, warped_cloud_n3=layers.warped_cloud_n3, visible=visible["warped_cloud"])]
                    view.layer_handles["warped_paths"] = draw.draw_gripper_paths(
                        scene, paths_gt3=layers.paths_gt3, visible=visible["warped_paths"])
        except Exception:  # noqa: BLE001 - the replay plays without its layers
            log.exception("could not draw the layers of %s (execution %s, step %s)", player.segment, execution_id,
                          player.step)

    # -- playback ---------------------------------------------------------------------------------

    def play(self, *, execution_id: int, step: int, segment: str, client_id: int | None = None,
             view_key: str | None = None) -> int:
        """Animate a candidate's replay on the matching clients (by default: all showing the execution).
        Returns the number of clients; ``server.labeling.errors`` NotFound / Conflict if there is no replay."""
        with self.session_factory() as session:
            replay = labeling_views.replay(session, execution_id, step, segment)
            where = self._step_scene(session, execution_id, step)
        radius = task_info(where.task).rope.radius if where else 0.005
        views = self._targets(client_id=client_id, view_key=view_key,
                              execution_id=execution_id if client_id is None and view_key is None else None)
        for view in views:
            player = Player(segment=segment, step=step, times_t=np.asarray(replay["time"], np.float64),
                            rope_tk3=np.asarray(replay["rope"], np.float64),
                            hmats_tg44=np.asarray(replay["gripper_hmats"], np.float64),
                            opening_tg=np.asarray(replay["opening"], np.float64), pull_from=replay["pull_from"])
            with view.lock:
                view.execution_id = execution_id
                scene = view.client.scene
                scene.reset()
                self._clear_gui(view)
                with view.client.atomic():
                    player.handles = draw.draw_state(scene, nodes_k3=player.rope_tk3[0],
                                                     cloud_n3=where.cloud_n3 if where else None, radius=radius,
                                                     cloud_visible=self.visible(view)["current_cloud"])
                    player.handles["grippers"] = draw.draw_grippers(scene, hmats_g44=player.hmats_tg44[0],
                                                                    opening_g=player.opening_tg[0])
                view.layer_handles = {"current_cloud": [player.handles["cloud"]]} if "cloud" in player.handles else {}
                self._add_player_gui(view, player)
                view.player = player
                view.drawn = True
            if where is not None:
                self._layer_pool.submit(self._draw_candidate_layers, view, player, execution_id, where)
        return len(views)

    def control(self, *, action: str, frame: int | None = None, client_id: int | None = None,
                view_key: str | None = None, execution_id: int | None = None) -> int:
        """pause / resume / seek (to ``frame``) the players of the matching clients."""
        n = 0
        for view in self._targets(client_id=client_id, view_key=view_key, execution_id=execution_id):
            with view.lock:
                player = view.player
                if player is None:
                    continue
                if action == "pause":
                    player.playing = False
                elif action == "resume":
                    if player.t >= player.duration:
                        player.t = 0.0
                    player.playing = True
                elif action == "seek" and frame is not None:
                    player.playing = False
                    player.t = float(player.times_t[int(np.clip(frame, 0, len(player.times_t) - 1))])
                try:
                    self._show_frame(view, player)
                except RuntimeError:  # viser: the client left meanwhile, and its scene's handles with it
                    log.debug("viser client %s is gone", view.client.client_id, exc_info=True)
                    continue
                n += 1
        return n

    def _clear_gui(self, view: ClientView) -> None:
        for handle in view.gui.values():
            handle.remove()
        view.gui.clear()

    def _add_player_gui(self, view: ClientView, player: Player) -> None:
        # The page owns the timeline (its slider and play button drive play / control): the viser panel
        # only says what is playing, steps and frames counted from 1 as on the page.
        n = len(player.times_t)
        label = f"**{player.segment}**, step {player.step + 1}"
        if player.pull_from is not None:
            label += f"; frames {player.pull_from + 1}–{n}: the pull test"
        view.gui = {"label": view.client.gui.add_markdown(label)}

    def _show_frame(self, view: ClientView, player: Player) -> None:
        rope = draw.interpolate(player.times_t, player.rope_tk3, player.t)
        hmats = draw.interpolate(player.times_t, player.hmats_tg44, player.t)
        opening = draw.interpolate(player.times_t, player.opening_tg, player.t)
        with view.client.atomic():
            player.handles["rope"].points = rope.astype(np.float32)
            draw.set_grippers(player.handles["grippers"], hmats_g44=hmats, opening_g=opening)

    def _animate(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(1.0 / FPS):
            now = time.monotonic()
            dt, last = now - last, now
            for view in self._targets():
                with view.lock:
                    player = view.player
                    if player is None or not player.playing:
                        continue
                    player.t = min(player.t + dt * player.speed, player.duration)
                    if player.t >= player.duration:
                        player.playing = False
                    try:
                        self._show_frame(view, player)
                    except Exception:  # noqa: BLE001 - e.g. the client disconnected meanwhile
                        log.debug("viser frame update failed", exc_info=True)
