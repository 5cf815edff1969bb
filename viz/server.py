"""A meshcat server bound to 127.0.0.1 only, started as a child process and always shut down.

meshcat's own ``meshcat.Visualizer()`` starts ``meshcat.servers.zmqserver``, whose ZMQ socket binds
127.0.0.1 but whose HTTP/websocket server (tornado ``app.listen(port)``) binds every interface. This
module runs the same server class with the HTTP listener forced onto 127.0.0.1, and
:func:`meshcat_server` is a context manager that kills the process on exit (no leftovers)::

    with meshcat_server() as vis:          # a meshcat.Visualizer connected to it
        vis["box"].set_object(...)
        html = vis.static_html()           # self-contained HTML (the JS bundle is inlined)

Run as ``python -m fastron_ompl.viz.server`` it prints ``zmq_url=...`` and ``web_url=...`` like meshcat's server.
"""
from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

HOST = "127.0.0.1"


def _serve() -> None:  # runs in the child process
    import tornado.web
    from meshcat.servers import zmqserver

    class LocalApplication(tornado.web.Application):
        def listen(self, port, address=HOST, **kwargs):  # noqa: D401 - tornado signature
            return super().listen(port, address=HOST, **kwargs)

    class LocalBridge(zmqserver.ZMQWebSocketBridge):
        def make_app(self):
            return LocalApplication([
                (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
                 {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
                (r"/", zmqserver.WebSocketHandler, {"bridge": self}),
            ])

    bridge = LocalBridge(host=HOST)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


class MeshcatServer:
    """A running server process; ``visualizer()`` connects a ``meshcat.Visualizer`` to it."""

    def __init__(self):
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen([sys.executable, "-u", "-m", "fastron_ompl.viz.server"], stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, env=env, cwd=root, start_new_session=True)
        self.zmq_url = self.web_url = None
        try:
            for line in self.proc.stdout:
                line = line.decode("utf-8", "replace").strip()
                if line.startswith("zmq_url="):
                    self.zmq_url = line.split("=", 1)[1]
                elif line.startswith("web_url="):
                    self.web_url = line.split("=", 1)[1]
                    break
        except BaseException:
            self.close()
            raise
        if self.zmq_url is None or self.web_url is None:
            code = self.proc.poll()
            self.close()
            raise RuntimeError(f"the meshcat server exited before reporting its URLs (exit code {code})")

    def visualizer(self):
        import contextlib as _cl
        import io

        import meshcat

        with _cl.redirect_stdout(io.StringIO()):      # meshcat prints the URL on connect
            return meshcat.Visualizer(zmq_url=self.zmq_url)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@contextlib.contextmanager
def meshcat_server():
    """Start a 127.0.0.1-only meshcat server; yield a connected ``meshcat.Visualizer``; kill it."""
    with MeshcatServer() as server:
        vis = server.visualizer()
        try:
            yield vis
        finally:
            with contextlib.suppress(Exception):
                vis.window.zmq_socket.close(linger=0)


if __name__ == "__main__":
    _serve()
