"""The viewer page: one self-contained HTML file, and a local server for it (``pkpmp view``).

The page inlines meshcat's viewer script (three.js, msgpack and dat.gui in one file, ~850 kB, from the
``meshcat`` package) and the scene's commands as base64 text decoded synchronously (no ``fetch``): it makes no
request at all when opened, from disk or from the server. ``#t=SECONDS`` in the address shows the animation
at that time, paused (tests and screenshots use it); without it the animation plays, looping.

The server (:func:`serve`) is Python's ``http.server`` bound to 127.0.0.1 only, serving that one page; a
port in use is skipped for the next one, and the message says so.
"""

from __future__ import annotations

import base64
import errno
import http.server
import importlib.resources
import threading
from pathlib import Path
from typing import Any

from pkpmp.errors import ConfigError
from pkpmp.outputs import atomic_write

__all__ = ["page_html", "serve", "write_page"]

_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#pkpmp-caption {{ position: absolute; left: 8px; bottom: 8px; font: 13px sans-serif; color: #eee;
  background: rgba(0, 0, 0, 0.35); padding: 4px 8px; border-radius: 3px; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="pkpmp-caption">{caption}</div>
<script>{viewer_js}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var commands = [{commands}];
for (var i = 0; i < commands.length; i++) {{
  var raw = atob(commands[i]);
  var bytes = new Uint8Array(raw.length);
  for (var k = 0; k < raw.length; k++) bytes[k] = raw.charCodeAt(k);
  viewer.handle_command_bytearray(bytes);
}}
var at = /[#&]t=([0-9.]+)/.exec(window.location.hash);
if (viewer.animator.actions.length) {{
  viewer.animator.play();  // activates the clips; paused at the asked time when there is one
  if (at) {{ viewer.animator.pause(); viewer.animator.seek(parseFloat(at[1])); }}
}}
</script>
</body>
</html>
"""


def _viewer_js() -> str:
    return importlib.resources.files("meshcat").joinpath("viewer").joinpath("dist").joinpath("main.min.js").read_text()


def page_html(commands: list[bytes], title: str, caption: str = "") -> str:
    """The self-contained page of recorded meshcat ``commands``."""
    js = _viewer_js().replace("</script", "<\\/script")
    cmds = ",".join(f'"{base64.b64encode(c).decode()}"' for c in commands)
    esc = {"&": "&amp;", "<": "&lt;", ">": "&gt;"}
    caption = "".join(esc.get(ch, ch) for ch in caption)
    title = "".join(esc.get(ch, ch) for ch in title)
    return _PAGE.format(title=title, caption=caption, viewer_js=js, commands=cmds)


def write_page(path: str | Path, html: str, force: bool = False) -> Path:
    """Write the page atomically (never over a file pkpmp did not write, unless ``force``)."""
    path = Path(path)
    with atomic_write(path, "w", force=force) as f:
        f.write(html)
    return path


def serve(html: str, port: int = 7010, tries: int = 20) -> tuple[http.server.ThreadingHTTPServer, str, list[str]]:
    """Serve ``html`` at ``http://127.0.0.1:PORT/`` from a background thread.

    Returns the server (``shutdown()`` it), its URL and the notes to print (the ports found in use).

    Raises:
        ConfigError: a port outside 1024..65535, or ``tries`` ports in use from ``port`` on.
    """
    if not 1024 <= int(port) <= 65535:
        raise ConfigError(f"--port {port}: give a port in 1024..65535")
    body = html.encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (the http.server interface)
            if self.path.split("#")[0].split("?")[0] not in ("/", "/index.html"):
                self.send_error(404)
                return
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:  # quiet: the command prints what matters
            pass

    notes = []
    for p in range(int(port), min(int(port) + tries, 65536)):
        try:
            server = http.server.ThreadingHTTPServer(("127.0.0.1", p), Handler)
        except OSError as e:
            if e.errno != errno.EADDRINUSE:
                raise
            notes.append(f"port {p} is in use; trying {p + 1}")
            continue
        threading.Thread(target=server.serve_forever, daemon=True).start()
        return server, f"http://127.0.0.1:{p}/", notes
    raise ConfigError(f"ports {port}..{int(port) + tries - 1} are all in use: give another with --port")
