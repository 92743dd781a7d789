"""mowerd-web's Starlette application: pages, the JSON API, the live WebSocket.

mowerd is reached only through its control socket (``send_request``, mowerctl's client;
run in worker threads so the event loop never blocks on it) and the telemetry database,
read-only.  ``status`` is polled by one :class:`~daemon.web.poller.StatusPoller` for all
clients.  Every page and API call needs a session; every state-changing request (POST)
needs the session's CSRF token (``X-CSRF-Token`` header, or a ``csrf`` form field) and is
refused 403 without it.  ``stop`` is allowed to every role; the other commands, uploads
and selects need ``operator``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import dataclasses
import math
import secrets
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import structlog
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    RedirectResponse,
    Response,
)
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from starlette.websockets import WebSocket, WebSocketDisconnect

from daemon.cli.ctl import refusal, upload_problem
from daemon.commands import LOOP_COMMANDS, OperatorCommand
from daemon.config import Config
from daemon.core.safety import FAULT_TABLE
from daemon.service.control_socket import ControlClientError, send_request
from daemon.telemetry.store import StoreError
from daemon.web import geometry, pages, runs
from daemon.web.auth import (
    LoginLimiter,
    Session,
    Sessions,
    User,
    csrf_ok,
    same_token,
    verify_password,
)
from daemon.web.poller import StatusPoller
from drivers.gnss.enu import GeoOrigin

STATIC = Path(__file__).resolve().parent / "static"
COOKIE = "mowerd_session"
LOGIN_COOKIE = "mowerd_login"
COMMAND_TIMEOUT_S = 5.0
UPLOAD_TIMEOUT_S = 60.0
WS_SEND_TIMEOUT_S = 2.0  # a client that takes longer for one snapshot is closed

log = structlog.get_logger("mowerd.web")


@dataclasses.dataclass(frozen=True)
class WebSettings:
    config: Config  # mowerd's: the socket, the upload limits, telemetry's db, the origin
    users: dict[str, User]
    field: Path | None = None
    cache_dir: Path = Path("/var/lib/mowerd-web")
    poll_hz: float = 10.0
    secure_cookie: bool = False  # set behind a TLS proxy: the cookie only over https

    @property
    def socket(self) -> str:
        return self.config.files.control_socket

    @property
    def db(self) -> Path:
        return Path(self.config.files.state_dir) / self.config.telemetry.db

    @property
    def origin(self) -> GeoOrigin | None:
        g = self.config.gnss
        return None if math.isnan(g.origin_lat_deg) else GeoOrigin(
            g.origin_lat_deg, g.origin_lon_deg, g.origin_alt_m)


Handler = Callable[[Request], Awaitable[Response]]

SECURITY_HEADERS = [
    (b"content-security-policy", b"default-src 'self'; img-src 'self'; frame-ancestors 'none'; "
     b"base-uri 'none'; form-action 'self'"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"cache-control", b"no-store"),
]


class SecurityHeaders:
    """Every HTTP response: same-origin scripts, styles, images and sockets only, never in a
    frame, never cached (ASGI middleware; WebSockets pass untouched)."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), *SECURITY_HEADERS]
            await send(message)

        await self.app(scope, receive, with_headers)


class WebApp:
    def __init__(self, settings: WebSettings):
        self.s = settings
        self.sessions = Sessions()
        self.limiter = LoginLimiter()
        self.poller = StatusPoller(settings.socket, settings.poll_hz)
        (settings.cache_dir / "paths").mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------ sessions

    def session(self, request: Request | WebSocket) -> Session | None:
        return self.sessions.get(request.cookies.get(COOKIE), time.monotonic())

    def page(self, render: Callable[[Session, Request], str]) -> Handler:
        async def handler(request: Request) -> Response:
            session = self.session(request)
            if session is None:
                return RedirectResponse("/login", status_code=303)
            return HTMLResponse(render(session, request))
        return handler

    def api(self, fn: Callable[[Session, Request], Awaitable[Response]], *,
            changes: bool = False, operator: bool = False) -> Handler:
        async def handler(request: Request) -> Response:
            session = self.session(request)
            if session is None:
                return JSONResponse({"ok": False, "error": "not logged in"}, status_code=401)
            if changes:
                token = request.headers.get("x-csrf-token")
                if token is None and request.headers.get("content-type", "").startswith(
                        "multipart/form-data"):
                    token = str((await request.form()).get("csrf") or "") or None
                if not csrf_ok(session, token):
                    log.warning("csrf_refused", user=session.user, path=request.url.path)
                    return JSONResponse({"ok": False, "error": "missing or wrong CSRF token"},
                                        status_code=403)
            if operator and not session.may_operate:
                return JSONResponse({"ok": False, "error": f"user {session.user} is read-only"
                                     " (role viewer): only stop is allowed"}, status_code=403)
            return await fn(session, request)
        return handler

    # ------------------------------------------------------------------ login

    async def login_page(self, request: Request) -> Response:
        token = secrets.token_urlsafe(24)
        response = HTMLResponse(pages.login(token, request.query_params.get("error")))
        response.set_cookie(LOGIN_COOKIE, token, httponly=True, samesite="strict",
                            secure=self.s.secure_cookie, path="/login")
        return response

    async def login(self, request: Request) -> Response:
        form = await request.form()
        name, password = str(form.get("username", "")), str(form.get("password", ""))
        client = request.client.host if request.client else "?"
        if not request.cookies.get(LOGIN_COOKIE) or not same_token(
                request.cookies.get(LOGIN_COOKIE, ""), str(form.get("csrf", ""))):
            log.warning("login_refused", reason="csrf", user=name, client=client)
            return PlainTextResponse("missing or wrong CSRF token", status_code=403)
        keys = (f"addr:{client}", f"user:{name}")
        now = time.monotonic()
        wait = self.limiter.locked_for(keys, now)
        if wait > 0:
            log.warning("login_refused", reason="rate_limited", user=name, client=client)
            return HTMLResponse(pages.login(str(form.get("csrf")),
                                            f"too many failed logins: try again in "
                                            f"{math.ceil(wait)} s"), status_code=429)
        user = self.s.users.get(name)
        ok = await run_in_threadpool(verify_password, password,
                                     user.password_hash if user else _DUMMY_HASH)
        if user is None or not ok:
            locked = self.limiter.failed(keys, now)
            log.warning("login_failed", user=name, client=client, locked_out=locked)
            return RedirectResponse("/login?error=wrong+user+name+or+password", 303)
        self.limiter.succeeded(keys)
        log.info("login", user=name, role=user.role, client=client)
        response = RedirectResponse("/map", status_code=303)
        response.set_cookie(COOKIE, self.sessions.create(user, now), httponly=True,
                            samesite="strict", secure=self.s.secure_cookie)
        response.delete_cookie(LOGIN_COOKIE, path="/login")
        return response

    async def logout(self, session: Session, request: Request) -> Response:
        self.sessions.drop(request.cookies.get(COOKIE))
        log.info("logout", user=session.user)
        response = JSONResponse({"ok": True})
        response.delete_cookie(COOKIE)
        return response

    # ------------------------------------------------------------------ mowerd

    async def ask(self, request: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        try:
            return await run_in_threadpool(send_request, self.s.socket, request,
                                           timeout_s=timeout_s)
        except ControlClientError as exc:
            return {"ok": False, "error": f"mowerd cannot be reached: {exc}"}

    async def command(self, session: Session, request: Request) -> Response:
        name = request.path_params["cmd"]
        try:
            cmd = OperatorCommand(name)
        except ValueError:
            cmd = None
        if cmd not in LOOP_COMMANDS:
            return JSONResponse({"ok": False, "error": f"unknown command {name!r}"}, 404)
        if cmd is not OperatorCommand.STOP and not session.may_operate:
            return JSONResponse({"ok": False, "error": f"user {session.user} is read-only "
                                 "(role viewer): only stop is allowed"}, status_code=403)
        reply = await self.ask({"cmd": cmd.value}, COMMAND_TIMEOUT_S)
        log.info("command", user=session.user, cmd=cmd.value, ok=reply.get("ok"),
                 error=reply.get("error"))
        if not reply.get("ok"):
            reply = {**reply, "error": refusal(cmd.value, reply)}
        return JSONResponse(reply)

    async def status(self, session: Session, request: Request) -> Response:
        return Response(self.poller.latest_text, media_type="application/json")

    # ------------------------------------------------------------------ paths

    async def paths(self, session: Session, request: Request) -> Response:
        return JSONResponse(await self.ask({"cmd": "paths"}, COMMAND_TIMEOUT_S))

    async def check_path(self, session: Session, request: Request) -> Response:
        """Validate an uploaded file as mowerctl upload does; its points for the preview."""
        data = await self._file(request)
        problem = await run_in_threadpool(upload_problem, self.s.config, data)
        if problem is not None:
            return JSONResponse({"ok": False, "error": problem})
        return JSONResponse({"ok": True, "preview": geometry.path_json(data)})

    async def upload(self, session: Session, request: Request) -> Response:
        data = await self._file(request)
        problem = await run_in_threadpool(upload_problem, self.s.config, data)
        if problem is not None:
            log.info("upload_refused", user=session.user, error=problem)
            return JSONResponse({"ok": False, "error": problem})
        select = str((await request.form()).get("select", "")) in ("1", "true", "on")
        reply = await self.ask({"cmd": "upload", "data_b64": base64.b64encode(data).decode(),
                                "select": select}, UPLOAD_TIMEOUT_S)
        log.info("upload", user=session.user, ok=reply.get("ok"), error=reply.get("error"))
        if reply.get("ok"):
            path_id = reply["path"]["path_id"]
            (self.s.cache_dir / "paths" / f"{path_id}.json").write_bytes(data)
        return JSONResponse(reply)

    async def _file(self, request: Request) -> bytes:
        form = await request.form()
        upload = form.get("file")
        if upload is None or isinstance(upload, str):
            return b""
        return await upload.read(self.s.config.files.max_upload_bytes + 1)

    async def select(self, session: Session, request: Request) -> Response:
        reply = await self.ask({"cmd": "select", "path_id": request.path_params["path_id"]},
                               UPLOAD_TIMEOUT_S)
        log.info("select", user=session.user, ok=reply.get("ok"), error=reply.get("error"))
        return JSONResponse(reply)

    async def path_geometry(self, session: Session, request: Request) -> Response:
        """A stored path's points: from the web app's copy of its upload, else from the
        telemetry of a run that followed it."""
        path_id = request.path_params["path_id"]
        if not path_id.isalnum():
            return JSONResponse({"ok": False, "error": "bad path id"}, status_code=404)
        copy = self.s.cache_dir / "paths" / f"{path_id}.json"
        if copy.is_file():
            return JSONResponse({"ok": True, **geometry.path_json(copy.read_bytes())})
        xy = await run_in_threadpool(runs.run_path_xy, self.s.db, path_id)
        if xy is None:
            return JSONResponse({"ok": False, "error": "not uploaded here and not followed "
                                 "in a recorded run: no geometry to show"}, status_code=404)
        return JSONResponse({"ok": True, **geometry.xy_json(*xy, path_id)})

    async def field(self, session: Session, request: Request) -> Response:
        if self.s.field is None:
            return JSONResponse({"ok": False, "error": "no field given (--field)"})
        doc = await run_in_threadpool(geometry.field_json, self.s.field, self.s.origin)
        return JSONResponse({"ok": True, **doc})

    async def faults(self, session: Session, request: Request) -> Response:
        return JSONResponse({row.code.name: {"condition": row.condition.replace("`", ""),
                                             "reaction": row.reaction.replace("`", ""),
                                             "reset": row.reset.value.replace("`", "")}
                             for row in FAULT_TABLE})

    # ------------------------------------------------------------------ runs

    async def runs_list(self, session: Session, request: Request) -> Response:
        return JSONResponse({"ok": True, "runs": await run_in_threadpool(runs.list_runs,
                                                                         self.s.db)})

    async def run_detail(self, session: Session, request: Request) -> Response:
        run_id = request.path_params["run_id"]
        try:
            summary = await run_in_threadpool(runs.run_report, self.s.db, run_id,
                                              self.s.cache_dir)
        except StoreError as exc:  # no database yet (mowerd has not run), or not usable
            return JSONResponse({"ok": False, "error": str(exc)}, status_code=404)
        if summary is None:
            return JSONResponse({"ok": False, "error": f"no run {run_id}"}, status_code=404)
        pngs = [n for n in runs.REPORT_PNGS if runs.report_png(self.s.cache_dir, run_id, n)]
        return JSONResponse({"ok": True, "summary": summary, "pngs": pngs,
                             "exports": list(runs.EXPORTS)})

    async def run_png(self, session: Session, request: Request) -> Response:
        png = runs.report_png(self.s.cache_dir, request.path_params["run_id"],
                              request.path_params["name"])
        return FileResponse(png) if png else PlainTextResponse("no such plot", 404)

    async def run_export(self, session: Session, request: Request) -> Response:
        what, fmt = request.path_params["what"], request.path_params["fmt"]
        if what not in runs.EXPORTS or fmt not in ("csv", "json"):
            return PlainTextResponse("no such export", status_code=404)
        run_id = request.path_params["run_id"]
        try:
            text = await run_in_threadpool(runs.export_text, self.s.db, run_id, what, fmt)
        except StoreError as exc:
            return PlainTextResponse(str(exc), status_code=404)
        suffix = "csv" if fmt == "csv" else "jsonl"
        return Response(text, media_type="text/csv" if fmt == "csv" else "application/x-ndjson",
                        headers={"content-disposition":
                                 f'attachment; filename="run-{run_id}-{what}.{suffix}"'})

    # ------------------------------------------------------------------ live

    async def live(self, ws: WebSocket) -> None:
        """Snapshots of the poller, the newest each time (a slow client skips, never queues)."""
        session = self.session(ws)
        origin, host = ws.headers.get("origin"), ws.headers.get("host")
        if session is None or (origin is not None and origin.split("://", 1)[-1] != host):
            await ws.close(code=4401)
            return
        await ws.accept()
        seq = 0
        try:
            await ws.send_json({"type": "trail", "points": list(self.poller.trail),
                                "mown": list(self.poller.mown),
                                "mown_path": self.poller.mown_path,
                                "mown_joined": self.poller.deck_was_on,
                                "deck_width_m": self.s.config.vehicle.deck_width_m})
            while True:
                seq, text = await self.poller.next_after(seq)
                await asyncio.wait_for(ws.send_text(text), WS_SEND_TIMEOUT_S)
        except (TimeoutError, WebSocketDisconnect, RuntimeError, OSError):
            with contextlib.suppress(Exception):
                await ws.close()


_DUMMY_HASH = "scrypt$16384$8$1$AAAAAAAAAAAAAAAAAAAAAA==$" + "A" * 43 + "="  # same work


def create_app(settings: WebSettings) -> Starlette:
    web = WebApp(settings)

    @contextlib.asynccontextmanager
    async def lifespan(_app: Starlette) -> AsyncIterator[None]:
        web.poller.start(asyncio.get_running_loop())
        try:
            yield
        finally:
            await run_in_threadpool(web.poller.stop)

    api, page = web.api, web.page
    routes = [
        Route("/", lambda r: RedirectResponse("/map", 303)),
        Route("/login", web.login_page, methods=["GET"]),
        Route("/login", web.login, methods=["POST"]),
        Route("/logout", api(web.logout, changes=True), methods=["POST"]),
        *[Route(f"/{name}", page(render)) for name, render in pages.PAGES.items()],
        Route("/api/status", api(web.status)),
        Route("/api/faults", api(web.faults)),
        Route("/api/field", api(web.field)),
        Route("/api/command/{cmd}", api(web.command, changes=True), methods=["POST"]),
        Route("/api/paths", api(web.paths)),
        Route("/api/paths/check", api(web.check_path, changes=True, operator=True),
              methods=["POST"]),
        Route("/api/paths/upload", api(web.upload, changes=True, operator=True),
              methods=["POST"]),
        Route("/api/paths/{path_id}/select", api(web.select, changes=True, operator=True),
              methods=["POST"]),
        Route("/api/paths/{path_id}/geometry", api(web.path_geometry)),
        Route("/api/runs", api(web.runs_list)),
        Route("/api/runs/{run_id:int}", api(web.run_detail)),
        Route("/api/runs/{run_id:int}/{name}.png", api(web.run_png)),
        Route("/api/runs/{run_id:int}/export/{what}.{fmt}", api(web.run_export)),
        WebSocketRoute("/ws", web.live),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan, middleware=[Middleware(SecurityHeaders)])
    app.state.web = web
    return app
