"""The 3D view of the ankle in the Anklebot (viser), behind the dashboard's login.

One viser server per *channel*: ``live/{robot_id}`` follows a robot's newest sample and
estimate, ``review/{session_id}`` follows the time cursor of the session review page
(the page posts the pose under the cursor). Each viser server listens on 127.0.0.1 on a
private port chosen by the OS (viser's own default is 0.0.0.0: not here) and is reached
only through this app::

    GET  /viewer/{kind}/{ident}/...      -> http://127.0.0.1:{port}/...   (httpx)
    WS   /viewer/{kind}/{ident}          -> ws://127.0.0.1:{port}         (websockets)
    POST /viewer/review/{session_id}/pose   {"theta_rad", "theta_ref_rad",
                                             "tau_passive_nm", "tau_active_nm"}

All of them require the dashboard's session cookie (the iframe and its WebSocket carry
it by themselves), and the WebSocket also the same Origin, so no unauthenticated port or
path is exposed. viser's client derives its WebSocket address from its page address,
which is why each channel is a path of its own.

The scene (metres; z up, x toward the toes, y to the subject's left): the shank and its
brace, the foot on the robot's foot plate turning about the ankle axis y with the angle
(theta > 0 dorsiflexion lifts the toes), a translucent ghost of the foot at the reference
angle, the Anklebot's two linear actuators from the brace to either side of the foot
plate, and two arrows at the toes for the passive (blue) and active (orange) ankle torque,
drawn as the equivalent vertical force at the toe (length proportional to torque).

The camera (:mod:`server.dashboard.framing`) stands where the shank and the foot over the
robot's whole range of motion (25 deg dorsiflexion to 45 deg plantarflexion) just fill the
panel, seen from the side the foot turns in, so the foot stays in view, large, whatever
angle it follows.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from typing import Annotated
from urllib.parse import urlsplit

import numpy as np
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from estimation.model import DORSIFLEXION_LIMIT_RAD, PLANTARFLEXION_LIMIT_RAD
from server.dashboard import viser_guard
from server.dashboard.cookie_auth import cookie_user, ws_guard
from server.dashboard.framing import ankle_extent, frame_box
from server.dashboard.live_feed import E, S, live_hub
from server.dashboard.quota import QuotaExceeded, may_see
from sessions.ids import ROBOT_ID_RE

KINDS = ("live", "review")
IDLE_STOP_S = 600.0            # a scene nobody watched for this long is stopped
SWEEP_S = 5.0                  # how often idle scenes are looked for
LIVE_HZ = 30.0
ARROW_M_PER_NM = 0.012          # arrow length per N m of torque
SHANK_TOP_M = 0.42
BRACE_Z_M = 0.30
FOOT_ATTACH_X_M = 0.11
ACTUATOR_Y_M = 0.085
TOE_X_M = 0.20
#: The camera: vertical field of view, the panel's aspect (width / height; the dashboard's
#: panel is 580+ x 360 px) and the side it looks from (toes to the right, a little from
#: the front and above, so the foot's rotation about y is seen nearly face on).
CAMERA_FOV_RAD = math.radians(40.0)
CAMERA_ASPECT = 1.6
CAMERA_DIRECTION = (0.45, -1.0, 0.3)
#: The scene's extent over the range of motion (the shank, its label, the foot plate).
SCENE_LO, SCENE_HI = ankle_extent(SHANK_TOP_M + 0.04, 0.05, (-0.09, 0.21), (-0.081, -0.01),
                                  ACTUATOR_Y_M + 0.02, DORSIFLEXION_LIMIT_RAD,
                                  PLANTARFLEXION_LIMIT_RAD)


def _ry(angle: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation of ``angle`` about +y."""
    return (math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0)


def foot_rotation(theta_rad: float) -> tuple[float, float, float, float]:
    """Dorsiflexion (theta > 0) lifts the toes (+x toward +z): a rotation of -theta about y."""
    return _ry(-theta_rad)


def _cone(radius: float, height: float, n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)])
    verts = np.vstack([ring, [[0, 0, height]], [[0, 0, 0]]]).astype(np.float32)
    tip, base = n, n + 1
    faces = [(i, (i + 1) % n, tip) for i in range(n)] + \
            [((i + 1) % n, i, base) for i in range(n)]
    return verts, np.array(faces, dtype=np.uint32)


class AnkleScene:
    """The viser server and scene of one channel; :meth:`set_pose` moves it."""

    def __init__(self, title: str):
        import viser

        viser_guard.install()   # the port answers only the proxy
        self.server = viser.ViserServer(host="127.0.0.1", port=0, label=title, verbose=False)
        self.last_used = time.monotonic()
        self.pose = (0.0, 0.0, 0.0, 0.0)
        s = self.server.scene
        gui = self.server.gui
        gui.configure_theme(show_logo=False, show_share_button=False, dark_mode=False,
                            brand_color=(20, 90, 160))
        gui.main_panel.minimize()
        position, look_at = frame_box(SCENE_LO, SCENE_HI, CAMERA_DIRECTION, CAMERA_FOV_RAD,
                                      CAMERA_ASPECT)
        self.server.initial_camera.fov = CAMERA_FOV_RAD
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        s.set_up_direction("+z")
        s.add_grid("/floor", width=0.6, height=0.4, cell_size=0.05, section_size=0.25,
                   position=(0.06, 0.0, SCENE_LO[2] - 0.01))
        # shank (tibia + calf) and the knee brace the actuators hang from
        s.add_cylinder("/shank", radius=0.045, height=SHANK_TOP_M, color=(226, 196, 170),
                       position=(0.0, 0.0, SHANK_TOP_M / 2))
        s.add_box("/brace", color=(70, 78, 90), dimensions=(0.11, 2 * ACTUATOR_Y_M + 0.03, 0.05),
                  position=(-0.01, 0.0, BRACE_Z_M))
        s.add_icosphere("/ankle_axis", radius=0.022, color=(60, 60, 60))
        # the foot and the foot plate, turning about y at the ankle
        self.foot = s.add_frame("/foot", show_axes=False)
        s.add_box("/foot/plate", color=(55, 65, 80), dimensions=(0.30, 2 * ACTUATOR_Y_M + 0.04,
                                                                   0.012),
                  position=(0.06, 0.0, -0.075))
        s.add_box("/foot/shoe", color=(215, 185, 160), dimensions=(0.26, 0.09, 0.06),
                  position=(0.05, 0.0, -0.04))
        # ghost at the reference angle
        self.ghost = s.add_frame("/ghost", show_axes=False)
        s.add_box("/ghost/plate", color=(40, 160, 90), dimensions=(0.30, 0.2, 0.012),
                  opacity=0.28, position=(0.06, 0.0, -0.075))
        # two actuators (unit-length boxes stretched along z)
        self.actuators = [
            s.add_box(f"/actuator_{side}", color=(150, 158, 170), dimensions=(0.028, 0.028, 1.0))
            for side in ("left", "right")
        ]
        verts, faces = _cone(0.018, 0.04)
        self.arrows = {}
        for name, y, color in (("passive", -0.035, (40, 110, 220)),
                               ("active", 0.035, (240, 130, 20))):
            root = s.add_frame(f"/foot/{name}", show_axes=False, position=(TOE_X_M, y, -0.01))
            shaft = s.add_box(f"/foot/{name}/shaft", color=color,
                              dimensions=(0.012, 0.012, 1.0))
            head = s.add_mesh_simple(f"/foot/{name}/head", verts, faces, color=color)
            self.arrows[name] = (root, shaft, head)
        self.label = s.add_label("/readout", "", position=(0.0, 0.0, SHANK_TOP_M + 0.01),
                                 anchor="bottom-center")
        self.set_pose(0.0, 0.0, 0.0, 0.0)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def set_pose(self, theta_rad: float, theta_ref_rad: float, tau_passive_nm: float,
                 tau_active_nm: float) -> None:
        vals = [v if v is not None and math.isfinite(v) else 0.0
                for v in (theta_rad, theta_ref_rad, tau_passive_nm, tau_active_nm)]
        theta, theta_ref, tau_p, tau_a = vals
        self.pose = (theta, theta_ref, tau_p, tau_a)
        with self.server.atomic():
            self.foot.wxyz = foot_rotation(theta)
            self.ghost.wxyz = foot_rotation(theta_ref)
            c, s_ = math.cos(-theta), math.sin(-theta)
            for handle, y in zip(self.actuators, (ACTUATOR_Y_M, -ACTUATOR_Y_M), strict=True):
                top = np.array([-0.01, y, BRACE_Z_M])
                # foot attach point (FOOT_ATTACH_X_M, y, -0.07) rotated about y by -theta
                lx, lz = FOOT_ATTACH_X_M, -0.07
                bottom = np.array([c * lx + s_ * lz, y, -s_ * lx + c * lz])
                d = top - bottom
                length = float(np.linalg.norm(d))
                handle.position = tuple((top + bottom) / 2)
                handle.wxyz = _ry(math.atan2(d[0], d[2]))
                handle.scale = (1.0, 1.0, length)
            for name, tau in (("passive", tau_p), ("active", tau_a)):
                root, shaft, head = self.arrows[name]
                length = max(abs(tau) * ARROW_M_PER_NM, 1e-4)
                # positive torque (dorsiflexion sense) pushes the toes up (+z of the foot)
                root.wxyz = (1.0, 0.0, 0.0, 0.0) if tau >= 0 else (0.0, 1.0, 0.0, 0.0)
                shaft.scale = (1.0, 1.0, length)
                shaft.position = (0.0, 0.0, length / 2)
                head.position = (0.0, 0.0, length)
                shaft.visible = head.visible = abs(tau) > 0.05
            self.label.text = (f"angle {math.degrees(theta):+.1f}°   "
                               f"passive {tau_p:+.1f} N·m   active {tau_a:+.1f} N·m")

    def stop(self) -> None:
        self.server.stop()


class ViewerHub:
    """The channels' scenes, started on first use and stopped when idle."""

    def __init__(self, live_hub_getter=None, per_user: int = 4, total: int = 16,
                 idle_stop_s: float = IDLE_STOP_S):
        self._scenes: dict[str, AnkleScene] = {}
        self._users: dict[str, set] = {}      # scene key -> users who opened it
        self._lock = threading.Lock()
        self._live_hub_getter = live_hub_getter
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.per_user = per_user
        self.total = total
        self.idle_stop_s = idle_stop_s

    def scene(self, kind: str, ident: str, user: object = None) -> AnkleScene:
        """The channel's scene, started if need be; :class:`QuotaExceeded` when a new one
        would pass the caps (``total`` scenes, ``per_user`` scenes a user opened)."""
        key = f"{kind}/{ident}"
        with self._lock:
            sc = self._scenes.get(key)
            if user is not None and user not in self._users.get(key, ()):
                mine = sum(1 for us in self._users.values() if user in us)
                if mine >= self.per_user:
                    raise QuotaExceeded(f"you have {self.per_user} 3D views open")
            if sc is None:
                if len(self._scenes) >= self.total:
                    raise QuotaExceeded(f"{self.total} 3D views are open on this server")
                sc = self._scenes[key] = AnkleScene(f"Talus {kind} {ident}")
            if user is not None:
                self._users.setdefault(key, set()).add(user)
            sc.last_used = time.monotonic()
            if self._thread is None:  # follows live scenes, stops idle ones
                self._thread = threading.Thread(target=self._follow_live, daemon=True,
                                                name="talus-viewer-live")
                self._thread.start()
            return sc

    def _follow_live(self) -> None:
        """Move every live scene to its robot's newest sample and estimate (~30 Hz); stop
        the scenes nobody has watched for ``IDLE_STOP_S``."""
        last_sweep = time.monotonic()
        while not self._stop.wait(1.0 / LIVE_HZ):
            hub = self._live_hub_getter() if self._live_hub_getter else None
            now = time.monotonic()
            with self._lock:
                items = [(k, v) for k, v in self._scenes.items() if k.startswith("live/")]
                idle = []
                if now - last_sweep >= SWEEP_S:
                    last_sweep = now
                    idle = [k for k, v in self._scenes.items()
                            if now - v.last_used > self.idle_stop_s
                            and not v.server.get_clients()]
                stopping = [self._scenes.pop(k) for k in idle]
                for k in idle:
                    self._users.pop(k, None)
            for sc in stopping:
                sc.stop()
            if hub is None:
                continue
            for key, sc in items:
                feed = hub.feeds.get(key.split("/", 1)[1])
                if feed is None:
                    continue
                with feed.lock:
                    s = feed.samples.last(1)
                    e = feed.estimates.last(1)
                if s.shape[0] == 0:
                    continue
                tau_p = float(e[0, E["tau_passive_nm"]]) if e.shape[0] else 0.0
                tau_a = float(e[0, E["tau_active_nm"]]) if e.shape[0] else 0.0
                try:
                    sc.set_pose(float(s[0, S["theta_rad"]]), float(s[0, S["theta_ref_rad"]]),
                                tau_p, tau_a)
                except Exception:  # noqa: BLE001 - a scene mid-stop; next tick
                    pass

    def stop(self) -> None:
        self._stop.set()
        with self._lock:
            for sc in self._scenes.values():
                sc.stop()
            self._scenes.clear()
            self._users.clear()

    def count(self) -> int:
        with self._lock:
            return len(self._scenes)


def viewer_hub(app) -> ViewerHub:
    hub = getattr(app.state, "talus_viewer_hub", None)
    if hub is None:
        st = app.state.talus_web_settings
        hub = ViewerHub(lambda: live_hub(app), per_user=st.viewers_per_user,
                        total=st.viewers_total, idle_stop_s=st.viewer_idle_s)
        app.state.talus_viewer_hub = hub
    return hub


def _check(kind: str, ident: str, request: Request | WebSocket, user: dict) -> None:
    """404 unless the robot or session exists and the user may see it."""
    if kind not in KINDS or not ROBOT_ID_RE.fullmatch(ident) or not may_see(
            request.app, user, kind, ident):
        raise HTTPException(404, "no such view")


def _user(request: Request) -> dict:
    user = cookie_user(request)
    if user is None:
        raise HTTPException(401, "not logged in")
    return user


def _scene(request, kind: str, ident: str, user: dict) -> AnkleScene:
    try:
        return viewer_hub(request.app).scene(kind, ident, user=user["sub"])
    except QuotaExceeded as exc:
        raise HTTPException(429, str(exc), headers={"Retry-After": "60"}) from None


def _audit(request, user: dict, kind: str, ident: str) -> None:
    store = getattr(request.app.state, "store", None)
    if store is not None:
        target = f"robot:{ident}" if kind == "live" else f"session:{ident}"
        store.audit(_Who(int(user["sub"]), user.get("username")), "view", target,
                    {"viewer": kind})


class _Who:
    def __init__(self, id: int, username: str | None):
        self.id = id
        self.username = username


class PoseIn(BaseModel):
    """The pose the review page posts under its time cursor (finite numbers or absent)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    theta_rad: Annotated[float, Field(ge=-10, le=10)] = 0.0
    theta_ref_rad: Annotated[float, Field(ge=-10, le=10)] = 0.0
    tau_passive_nm: Annotated[float, Field(ge=-1e4, le=1e4)] = 0.0
    tau_active_nm: Annotated[float, Field(ge=-1e4, le=1e4)] = 0.0


def _same_origin_json(request: Request) -> None:
    """CSRF: a cookie-authenticated POST must come from our own pages, as JSON."""
    origin = request.headers.get("origin")
    if origin is not None and urlsplit(origin).netloc != request.headers.get("host", ""):
        raise HTTPException(403, "cross-origin request refused")
    site = request.headers.get("sec-fetch-site")
    if site is not None and site not in ("same-origin", "none"):
        raise HTTPException(403, "cross-site request refused")
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "application/json":
        raise HTTPException(415, "send the pose as application/json")


_HOP = {"connection", "keep-alive", "transfer-encoding", "content-encoding",
        "content-length", "upgrade"}


def router() -> APIRouter:
    r = APIRouter(include_in_schema=False)

    @r.get("/viewer/{kind}/{ident}")
    def bare(request: Request, kind: str, ident: str):
        _check(kind, ident, request, _user(request))
        return Response(status_code=307, headers={"Location": f"/viewer/{kind}/{ident}/"})

    @r.get("/viewer/{kind}/{ident}/{path:path}")
    async def http_proxy(request: Request, kind: str, ident: str, path: str):
        user = _user(request)
        _check(kind, ident, request, user)
        scene = _scene(request, kind, ident, user)
        if not path:
            _audit(request, user, kind, ident)
        import httpx
        url = f"http://127.0.0.1:{scene.port}/{path}"
        async with httpx.AsyncClient() as client:
            up = await client.get(url, params=request.query_params,
                                  headers={"accept-encoding": "identity",
                                           **viser_guard.headers()}, timeout=10.0)
        headers = {k: v for k, v in up.headers.items() if k.lower() not in _HOP}
        headers["cache-control"] = "no-store"
        return Response(up.content, status_code=up.status_code, headers=headers)

    @r.post("/viewer/review/{session_id}/pose")
    async def review_pose(request: Request, session_id: str):
        user = _user(request)
        _same_origin_json(request)
        _check("review", session_id, request, user)
        try:
            pose = PoseIn.model_validate_json(await request.body())
        except ValidationError as exc:
            return JSONResponse(status_code=422, content={"detail": [
                {"loc": ["body", *e["loc"]], "msg": e["msg"], "type": e["type"]}
                for e in exc.errors()]})
        scene = _scene(request, "review", session_id, user)
        scene.set_pose(pose.theta_rad, pose.theta_ref_rad, pose.tau_passive_nm,
                       pose.tau_active_nm)
        return {"ok": True}

    async def ws_proxy(websocket: WebSocket, kind: str, ident: str) -> None:
        user = await ws_guard(websocket)
        if user is None:
            return
        if kind not in KINDS or not ROBOT_ID_RE.fullmatch(ident) or not may_see(
                websocket.app, user, kind, ident):
            await websocket.close(code=1008)
            return
        import websockets
        try:
            scene = viewer_hub(websocket.app).scene(kind, ident, user=user["sub"])
        except QuotaExceeded:
            await websocket.close(code=1013)
            return
        _audit(websocket, user, kind, ident)
        protocols = websocket.scope.get("subprotocols") or []
        try:
            upstream = await websockets.connect(
                f"ws://127.0.0.1:{scene.port}", subprotocols=protocols or None,
                additional_headers=viser_guard.headers(),
                max_size=50 * 1024 * 1024, compression=None, open_timeout=10)
        except (OSError, websockets.WebSocketException):
            await websocket.close(code=1011)
            return
        await websocket.accept(subprotocol=upstream.subprotocol)

        async def down() -> None:
            async for msg in upstream:
                scene.last_used = time.monotonic()
                if isinstance(msg, bytes):
                    await websocket.send_bytes(msg)
                else:
                    await websocket.send_text(msg)

        async def up() -> None:
            while True:
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                if msg.get("bytes") is not None:
                    await upstream.send(msg["bytes"])
                elif msg.get("text") is not None:
                    await upstream.send(msg["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            await upstream.close()
            with contextlib.suppress(Exception):
                await websocket.close()

    @r.websocket("/viewer/{kind}/{ident}")
    async def ws_bare(websocket: WebSocket, kind: str, ident: str):
        await ws_proxy(websocket, kind, ident)

    @r.websocket("/viewer/{kind}/{ident}/")
    async def ws_slash(websocket: WebSocket, kind: str, ident: str):
        await ws_proxy(websocket, kind, ident)

    return r
