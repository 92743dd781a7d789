"""The web app's cost to the guidance loop, and how late a browser sees a state change.

One ``mowerctl sil-live --scenario straight`` (the real service against the plant, the
machine following a row; after a fault, which a loaded machine brings, it is reset and
follows a fresh 100 m row from where it stands: the table says where) and one
``mowerd-web`` (polling ``status`` at its default 10 Hz) run for the whole benchmark;
browsers are Debian's chromium through Playwright, each page the live map (the map redrawn
on every snapshot).

* **Loop**: the longest iteration (``status.loop.iteration_max_s``: the last 500 iterations,
  10 s at 50 Hz) at the end of each window of one window's length, with 0, 1 and 3 live map
  clients connected, in ``--rounds`` rounds in one run (the 0-client windows are the
  reference); for each window the CPU the clients (every chromium process this script
  started), mowerd-web and sil-live used, in cores (CPU seconds per wall second).
* **Latency**: with one map client, ``--cycles`` pause/resume cycles; for each state change
  the time from the command's send (and from its reply: the loop has changed the state by
  then) until the page's state badge shows it (a MutationObserver stamps it with the
  browser's ``Date.now()``, the same clock as this script's ``time.time()``).

Usage: ``python benchmarks/web.py [--rounds 2] [--cycles 20]``
"""

from __future__ import annotations

import argparse
import base64
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from live_sil import LiveSil  # noqa: E402
from vcan.silproc import straight_path  # noqa: E402
from web_rig import USERS, WebProcess, chromium  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")
OBSERVE_STATE = """() => {
  window.__changes = [];
  new MutationObserver(() => window.__changes.push(
      [Date.now(), document.getElementById('state').textContent]))
    .observe(document.getElementById('state'), {childList: true, characterData: true,
                                                subtree: true});
}"""


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU seconds) of a process, None if it has gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / TICKS


def descendants(root: int) -> dict[int, float]:
    """CPU seconds of every living descendant of ``root`` (not ``root`` itself), by pid."""
    stats = {int(p.name): s for p in Path("/proc").iterdir() if p.name.isdigit()
             if (s := _stat(int(p.name))) is not None}
    found = {}
    for pid, (_ppid, cpu) in stats.items():
        up = pid
        while up in stats and up != root:
            up = stats[up][0]
        if up == root and pid != root:
            found[pid] = cpu
    return found


class Meter:
    """CPU used by the browsers, mowerd-web and sil-live (each with its children) over one
    window: per process, what it used since the window began (a process that ended within
    the window is not counted, one that began is counted from zero)."""

    def __init__(self, sil: LiveSil, web: WebProcess):
        self.groups = {"web": web.proc.pid, "sil": sil.proc.pid}
        self.t0, self.start = time.monotonic(), self._read()

    def _read(self) -> dict[int, float]:
        return descendants(os.getpid())

    def cores(self) -> dict[str, float]:
        wall = time.monotonic() - self.t0
        end = self._read()
        used = {pid: cpu - self.start.get(pid, 0.0) for pid, cpu in end.items()}
        out = {}
        for name, root in self.groups.items():
            pids = {root, *descendants(root)}
            out[name] = sum(used.get(pid, 0.0) for pid in pids) / wall
        out["browsers"] = sum(used.values()) / wall - out["web"] - out["sil"]
        return out


def open_map(browser: Any, web: WebProcess) -> Any:
    page = browser.new_page(viewport={"width": 1280, "height": 800}, bypass_csp=True)
    page.goto(web.url + "/login")
    page.fill("input[name=username]", "op")
    page.fill("input[name=password]", USERS["op"][1])
    page.click("#login-submit")
    page.wait_for_url("**/map")
    page.wait_for_function("document.getElementById('state').textContent !== '…'")
    return page


def loop_window(sil: LiveSil, web: WebProcess, clients: int, window_s: float
                ) -> dict[str, Any]:
    meter = Meter(sil, web)
    time.sleep(window_s)
    status = sil.status()
    cores = meter.cores()
    state = status["state"] if status["fault"] == "NONE" else status["fault"]
    ensure_following(sil)
    return {"clients": clients, "max_ms": 1000 * status["loop"]["iteration_max_s"],
            "p99_ms": 1000 * status["loop"]["iteration_p99_s"], **cores, "state": state}


def ensure_following(sil: LiveSil) -> None:
    """After a fault (a loaded machine): reset, and follow a fresh row from where it is."""
    if sil.status()["state"] == "FOLLOWING":
        return
    wait_at_rest(sil)
    sil.ask(cmd="reset")
    here = sil.truth.last or {}
    row = straight_path(100.0, start=(here.get("e", 0.0), here.get("n", 0.0)),
                        heading_rad=here.get("heading", 0.0), name="bench-row")
    reply = sil.ask(cmd="upload", data_b64=base64.b64encode(row).decode(), select=True)
    assert reply["ok"], reply
    reply = sil.ask(cmd="start")
    assert reply["ok"], reply


def wait_at_rest(sil: LiveSil, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while abs((sil.truth.last or {}).get("vx", 1.0)) > 0.01 and time.monotonic() < deadline:
        time.sleep(0.05)


def latency(page: Any, sil: LiveSil, cycles: int
            ) -> tuple[list[float], list[float], list[str]]:
    """(send -> seen, reply -> seen) in ms for each state change of the pause/resume cycles,
    and the states that refused a command (a fault first)."""
    from_send, from_reply, faults = [], [], []
    page.evaluate(OBSERVE_STATE)
    for _ in range(cycles):
        ensure_following(sil)
        for cmd, state in (("pause", "PAUSED"), ("resume", "FOLLOWING")):
            seen_before = page.evaluate("window.__changes.length")
            sent = time.time()
            reply = sil.ask(cmd=cmd)
            replied = time.time()
            if not reply["ok"]:  # a fault came first: this cycle is not measured
                faults.append(reply.get("state", "?"))
                break
            page.wait_for_function(
                f"window.__changes.slice({seen_before}).some((c) => c[1] === '{state}')")
            seen = next(t for t, s in page.evaluate("window.__changes")[seen_before:]
                        if s == state) / 1000.0
            from_send.append(1000 * (seen - sent))
            from_reply.append(1000 * (seen - replied))
            if state == "PAUSED":  # resume needs the machine at rest on the path
                wait_at_rest(sil)
    return from_send, from_reply, faults


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--cycles", type=int, default=20)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmp:
        sil = LiveSil(Path(tmp) / "sil", "--scenario", "straight")
        web = WebProcess(sil, Path(tmp) / "web")
        try:
            status = sil.wait_ready()
            window_s = 500 / status["loop"]["rate_hz"] + 1.0
            assert sil.ask(cmd="start")["ok"]
            rows: list[dict[str, Any]] = []
            with sync_playwright() as p:
                browser = chromium(p)
                pages: list[Any] = []
                for _ in range(args.rounds):
                    for clients in (0, 1, 3):
                        while len(pages) > clients:
                            pages.pop().close()
                        while len(pages) < clients:
                            pages.append(open_map(browser, web))
                        rows.append(loop_window(sil, web, clients, window_s))
                while len(pages) > 1:
                    pages.pop().close()
                page = pages[0] if pages else open_map(browser, web)
                from_send, from_reply, refused = latency(page, sil, args.cycles)
                browser.close()
        finally:
            web.close()
            sil.close()
    load = os.getloadavg()[0]
    print(f"web app benchmark: sil-live --scenario straight (following), mowerd-web polling at "
          f"10 Hz, live map clients in chromium; load average {load:.1f} on "
          f"{os.cpu_count()} cores\n")
    print(f"longest loop iteration over each {window_s:.0f} s window (the last 500 "
          "iterations), CPU in cores")
    print("| round | map clients | longest iteration ms | ratio to 0 clients | p99 ms | "
          "browsers CPU | mowerd-web CPU | sil-live CPU | state at the end |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, row in enumerate(rows):
        ref = rows[k - k % 3]["max_ms"]
        print(f"| {k // 3 + 1} | {row['clients']:.0f} | {row['max_ms']:.1f} | "
              f"{row['max_ms'] / ref:.2f} | {row['p99_ms']:.1f} | {row['browsers']:.2f} | "
              f"{row['web']:.2f} | {row['sil']:.2f} | {row['state']} |")
    print(f"\nstatus latency, state change -> the browser's map page shows it "
          f"({len(from_send)} changes, pause/resume, one client; {len(refused)} cycles cut by a "
          f"fault first: {', '.join(refused) or 'none'})")
    print("| measured from | p50 ms | p99 ms | max ms | mean ms |")
    print("|---|---|---|---|---|")
    for name, values in (("command sent", from_send), ("command's reply", from_reply)):
        print(f"| {name} | {pct(values, 0.5):.0f} | {pct(values, 0.99):.0f} | "
              f"{max(values):.0f} | {statistics.fmean(values):.0f} |")
    print("\nreference: the poll period is 100 ms, so a change waits 50 ms for the next "
          "poll on average, 100 ms at most, plus the poll's and the page's own time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
