"""The 3-D viewer, opened in a real headless browser (Debian's ``chromium``; skipped with the reason where it
is missing): the robot is drawn (pixels that are not the background gradient, in the middle of the picture),
the animation moves (two times give two pictures), and the page asks for nothing: every request the browser
makes outside 127.0.0.1 goes through a recording proxy, and the page may add no host to what Chromium asks
for by itself on a blank page (its sign-in and search preconnects, which no flag turns off in Chromium 150).
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import GEPETTO, needs_external

from pkpmp.cli import main
from pkpmp.errors import InputFileError, PkpmpWarning
from pkpmp.robot.loader import load_robot
from pkpmp.viewer import viewer_page
from pkpmp.viewer.page import serve

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
browser = pytest.mark.skipif(CHROMIUM is None, reason="no chromium on this machine (apt-get install chromium)")


class _Proxy:
    """A TCP listener posing as an HTTP proxy: it records the first line of every request and answers 502."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.requests: list[str] = []
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with conn:
                data = conn.recv(4096).decode(errors="replace")
                self.requests.append(data.split("\r\n", 1)[0])
                conn.sendall(b"HTTP/1.1 502 Bad Gateway\r\nContent-Length: 0\r\n\r\n")

    def close(self) -> None:
        self.sock.close()


def _screenshot(url: str, out: Path, proxy: _Proxy) -> np.ndarray:
    from PIL import Image

    cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
           "--use-angle=swiftshader", "--window-size=640,480", "--virtual-time-budget=4000",
           "--disable-background-networking", "--disable-component-update", "--no-first-run", "--disable-sync",
           "--disable-features=NetworkTimeServiceQuerying,OptimizationHints,MediaRouter,Translate,AutofillServerCommunication",
           f"--user-data-dir={out.parent / ('profile-' + out.stem)}",
           f"--proxy-server=http://127.0.0.1:{proxy.port}", f"--screenshot={out}", url]  # fmt: skip
    subprocess.run(cmd, capture_output=True, timeout=90, check=False)
    assert out.is_file(), f"chromium wrote no screenshot of {url}"
    return np.asarray(Image.open(out).convert("RGB")).astype(int)


def _hosts(requests: list[str]) -> set[str]:
    """``CONNECT host:443`` or ``GET http://host/...`` -> host."""
    out = set()
    for r in requests:
        target = r.split(" ")[1] if " " in r else r
        out.add(target.split("//")[-1].split("/")[0].split(":")[0])
    return out


@pytest.fixture(scope="module")
def browser_own_hosts(tmp_path_factory) -> set[str]:
    """What Chromium asks for by itself (sign-in, search preconnects) on a blank page, with the same flags:
    the viewer's page must add nothing to it."""
    if CHROMIUM is None:
        return set()
    proxy = _Proxy()
    try:
        _screenshot("about:blank", tmp_path_factory.mktemp("blank") / "blank.png", proxy)
    finally:
        proxy.close()
    return _hosts(proxy.requests)


#: Chromium's own background services (sign-in, component updates, safe browsing), whose requests come and go
#: from run to run whatever the page (``android.clients.google.com`` appeared in a later run than the blank page's)
_GOOGLE_SERVICES = (".google.com", ".googleapis.com", ".gstatic.com", ".gvt1.com")


def _page_hosts(requests: list[str], browser_own: set[str]) -> set[str]:
    """The hosts the page asked for: every host but the blank page's and Chromium's own services."""
    return {h for h in _hosts(requests) - browser_own if not h.endswith(_GOOGLE_SERVICES)}


def _drawn(img: np.ndarray) -> int:
    """Pixels of the middle half that are not the background (a vertical gradient: each row's edge colour)."""
    h, w, _ = img.shape
    mid = img[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4]
    edge = img[h // 4 : 3 * h // 4, 5:15].mean(axis=1, keepdims=True)
    return int((np.abs(mid - edge).sum(-1) > 40).sum())


@pytest.fixture(scope="module")
def trajectory(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("move")
    assert main(["move", "stewart_sim", "--target-pose", "0.03", "0.02", "0.48", "6", "-4", "8", "--duration", "3",
                 "--out", str(out)]) == 0  # fmt: skip
    return out / "trajectory.npz"


@pytest.mark.slow
@browser
def test_the_offline_page_draws_the_robot_and_moves_it(trajectory, tmp_path, browser_own_hosts):
    page = tmp_path / "view.html"
    assert main(["view", "stewart_sim", str(trajectory), "--html", str(page)]) == 0
    proxy = _Proxy()
    try:
        a = _screenshot(f"file://{page}#t=0", tmp_path / "a.png", proxy)
        b = _screenshot(f"file://{page}#t=2.5", tmp_path / "b.png", proxy)
    finally:
        proxy.close()
    assert _drawn(a) > 500 and _drawn(b) > 500  # the robot is there
    assert (np.abs(a - b).sum(-1) > 40).sum() > 300  # and it moved between the two times
    assert not _page_hosts(proxy.requests, browser_own_hosts)  # the page asked for nothing


@browser
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_the_served_page_is_the_same_scene_on_localhost(tmp_path, browser_own_hosts):
    html, _ = viewer_page(load_robot("delta_rotary"))
    server, url, _ = serve(html, port=7410)
    proxy = _Proxy()
    try:
        assert url.startswith("http://127.0.0.1:")
        img = _screenshot(url, tmp_path / "s.png", proxy)
    finally:
        server.shutdown()
        proxy.close()
    assert _drawn(img) > 300 and not _page_hosts(proxy.requests, browser_own_hosts)


def test_a_busy_port_is_skipped_and_said():
    html, _ = viewer_page(load_robot("delta_rotary"))
    first, url1, _ = serve(html, port=7430)
    try:
        busy = int(url1.rsplit(":", 1)[1].strip("/"))
        second, url2, notes = serve(html, port=busy)
        second.shutdown()
    finally:
        first.shutdown()
    assert url2 != url1 and notes and f"port {busy} is in use" in notes[0]


def test_bad_inputs_are_one_line(trajectory, tmp_path, capsys):
    other = load_robot("delta_rotary")
    with pytest.raises(InputFileError, match="made for another robot"):
        viewer_page(other, trajectory)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a trajectory")
    assert main(["view", "stewart_sim", str(junk), "--html", str(tmp_path / "v.html")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and not (tmp_path / "v.html").exists()


@needs_external
def test_meshes_that_exist_are_drawn_and_imported_robots_work(tmp_path):
    import base64
    import re

    src = GEPETTO / "5bar_linkage"  # a description with visual meshes, none of whose files is here
    (tmp_path / "robot.urdf").write_text((src / "robot.urdf").read_text())
    (tmp_path / "robot.yaml").write_text((src / "robot.yaml").read_text())
    facet = "facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 0.05 0 0\nvertex 0 0.05 0\nendloop\nendfacet\n"
    stl = f"solid t\n{facet}endsolid t\n"
    (tmp_path / "built.stl").write_text(stl)  # one of the files the description names (package:///built.stl)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        html, _ = viewer_page(load_robot(tmp_path / "robot.urdf"))
    commands = [base64.b64decode(c) for c in re.findall(r'"([A-Za-z0-9+/=]{40,})"', html.split("var commands")[1])]
    assert sum(b"_meshfile" in c for c in commands) == 1  # the mesh that exists is drawn
    said = [str(w.message) for w in seen if issubclass(w.category, PkpmpWarning)]
    assert len(said) == 1 and " visual mesh files not found (first: package:///" in said[0]  # the others: one
    assert "http://" not in html.split("<script>")[0] and "fetch(" not in html.split("var viewer")[1]
