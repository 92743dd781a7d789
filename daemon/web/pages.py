"""mowerd-web's HTML: one layout (navigation, the machine's state, STOP on every page) and
the body of each page.  Plain HTML with ids the scripts in static/ fill in; nothing is
built at install time and nothing is fetched from outside."""

from __future__ import annotations

from collections.abc import Callable
from html import escape

from starlette.requests import Request

from daemon.web.auth import Session

NAV = (("map", "Map"), ("status", "Status"), ("control", "Control"), ("paths", "Paths"),
       ("runs", "Runs"))


def layout(page: str, session: Session | None, body: str, title: str) -> str:
    nav = "".join(f'<a href="/{name}"{" class=here" if name == page else ""}>{label}</a>'
                  for name, label in NAV) if session else ""
    user = "" if session is None else (
        f'<span class="user">{escape(session.user)} ({escape(session.role)})</span>'
        '<button id="logout" class="plain">log out</button>')
    bar = "" if session is None else (
        '<div id="livebar"><span id="state" class="badge">…</span>'
        '<span id="fault"></span><span id="link" class="badge">connecting</span></div>'
        '<button id="stop" class="stop" title="controlled stop, end the run">STOP</button>')
    csrf = "" if session is None else f'<meta name="csrf" content="{escape(session.csrf)}">'
    role = "" if session is None else f'<meta name="role" content="{escape(session.role)}">'
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
{csrf}{role}<title>mowerd · {escape(title)}</title>
<link rel="stylesheet" href="/static/style.css"></head>
<body data-page="{page}">
<header><span class="brand">mowerd</span><nav>{nav}</nav>{bar}{user}</header>
<div id="alerts"></div>
<main>{body}</main>
<div id="toast" role="status"></div>
<script src="/static/app.js"></script>
</body></html>"""


def login(token: str, error: str | None) -> str:
    message = f'<p class="error" id="login-error">{escape(error)}</p>' if error else ""
    return layout("login", None, f"""<form method="post" action="/login" class="login">
<h1>Log in</h1>{message}
<input type="hidden" name="csrf" value="{escape(token)}">
<label>User <input name="username" autocomplete="username" required></label>
<label>Password <input name="password" type="password" autocomplete="current-password"
 required></label>
<button type="submit" id="login-submit">Log in</button></form>""", "log in")


MAP_BODY = """<div class="maptools"><button id="fit">fit</button><button id="zoom-in">+</button>
<button id="zoom-out">−</button><span id="pose-text">no pose</span>
<span id="progress-text"></span><span id="coverage-text"></span></div>
<canvas id="map" width="900" height="600" data-pose-e="" data-pose-n=""></canvas>
<p class="legend"><span class="k boundary"></span>field <span class="k keepout"></span>keep-out
<span class="k tree"></span>tree <span class="k path"></span>active path
<span class="k preview"></span>preview <span class="k trail"></span>trail
<span class="k pose"></span>machine <span class="k mown"></span>mown</p>
<p class="legend">mission: <span class="k mow"></span>mow <span class="k headland"></span>headland
<span class="k turn"></span>turn <span class="k transit"></span>transit
<span class="k reverse"></span>reverse (dashed) <span class="k pivot"></span>pivot</p>"""

STATUS_BODY = """<table class="status" id="status-table"><tbody>
<tr><th>state</th><td id="s-state"></td></tr>
<tr><th>fault</th><td id="s-fault"></td></tr>
<tr><th>reasons</th><td id="s-reasons"></td></tr>
<tr><th>fix</th><td id="s-fix"></td></tr>
<tr><th>correction age</th><td id="s-corr"></td></tr>
<tr><th>speed (measured)</th><td id="s-speed"></td></tr>
<tr><th>tracks commanded</th><td id="s-cmd"></td></tr>
<tr><th>cross-track error</th><td id="s-xte"></td></tr>
<tr><th>progress</th><td id="s-progress"></td></tr>
<tr><th>deck</th><td id="s-deck"></td></tr>
<tr><th>coverage (live)</th><td id="s-coverage"></td></tr>
<tr><th>loop</th><td id="s-loop"></td></tr>
<tr><th>links</th><td id="s-links"></td></tr>
<tr><th>GNSS port</th><td id="s-gnss"></td></tr>
<tr><th>telemetry</th><td id="s-telemetry"></td></tr>
<tr><th>active path</th><td id="s-path"></td></tr>
</tbody></table>"""

CONTROL_BODY = """<div class="controls">
<button id="cmd-start" data-cmd="start" class="op">Start</button>
<button id="cmd-pause" data-cmd="pause" class="op">Pause</button>
<button id="cmd-resume" data-cmd="resume" class="op">Resume</button>
<button id="cmd-stop" data-cmd="stop">Stop</button>
<button id="cmd-reset" data-cmd="reset" class="op">Reset</button></div>
<p id="command-result"></p>
<dialog id="confirm-start"><form method="dialog"><h2>Start following?</h2>
<p id="confirm-text"></p><ul id="confirm-problems"></ul>
<button value="cancel">Cancel</button> <button value="ok" id="confirm-ok">Start</button>
</form></dialog>"""

PATHS_BODY = """<form id="upload-form" class="op">
<input type="file" name="file" id="upload-file" accept=".json,application/json">
<label><input type="checkbox" name="select" id="upload-select" checked> select it</label>
<button type="button" id="upload-check">Check &amp; preview</button>
<button type="submit" id="upload-submit">Upload</button></form>
<p id="upload-result"></p>
<table class="list" id="paths-table"><thead><tr><th>id</th><th>points</th><th>length</th>
<th>planner</th><th>stored</th><th></th></tr></thead><tbody></tbody></table>
<canvas id="map" width="900" height="500"></canvas>"""

RUNS_BODY = """<table class="list" id="runs-table"><thead><tr><th>run</th><th>started</th>
<th>path</th><th>controller</th><th>duration</th><th>distance</th><th>outcome</th></tr>
</thead><tbody></tbody></table><section id="run-detail"></section>"""


def _page(name: str, title: str, body: str) -> Callable[[Session, Request], str]:
    return lambda session, _request: layout(name, session, body, title)


PAGES = {
    "map": _page("map", "map", MAP_BODY),
    "status": _page("status", "status", STATUS_BODY),
    "control": _page("control", "control", CONTROL_BODY),
    "paths": _page("paths", "paths", PATHS_BODY),
    "runs": _page("runs", "runs", RUNS_BODY),
}
