"""A live meshcat viewer for notebooks and scripts: a server subprocess that listens on 127.0.0.1
only, nothing started before :meth:`LiveViewer.start` (or a first :meth:`LiveViewer.show`)."""

from __future__ import annotations

import contextlib
import dataclasses
import ipaddress
import os
import select
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from apf3d.exceptions import InvalidParameter
from apf3d.viz.replay import (
    MAX_FRAMES,
    ROOT,
    ControlSegment,
    Obstacle,
    SceneOptions,
    build_scene,
    fit_camera,
    prepare_motion,
    set_camera,
)

with warnings.catch_warnings():  # meshcat imports the deprecated zmq.eventloop.ioloop
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat

__all__ = ["LiveServer", "LiveViewer"]


def _is_loopback(host: str) -> bool:
    """``localhost`` or an IPv4 loopback address (meshcat's server cannot bind IPv6)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        return False


def _local_bridge_class() -> type:
    """A meshcat ZMQ/websocket bridge whose web server listens on ``self.host`` only.

    meshcat's own bridge binds its ZMQ socket to the host but calls ``app.listen(port)``
    without an address, which makes tornado listen on every interface (0.0.0.0:7000).
    """
    import tornado.web
    from meshcat.servers import zmqserver as zs

    class _LocalApp(tornado.web.Application):
        bind_address = "127.0.0.1"

        def listen(self, port: int, address: str | None = None, **kwargs: Any):
            return super().listen(port, address=self.bind_address, **kwargs)

    class _LocalBridge(zs.ZMQWebSocketBridge):
        def make_app(self) -> tornado.web.Application:
            static = {"path": zs.VIEWER_ROOT, "default_filename": zs.VIEWER_HTML}
            app = _LocalApp(
                [
                    (r"/static/(.*)", zs.StaticFileHandlerNoCache, static),
                    (r"/", zs.WebSocketHandler, {"bridge": self}),
                ]
            )
            app.bind_address = self.host
            return app

    return _LocalBridge


def _serve_main(argv: Sequence[str] | None = None) -> None:
    """Entry point of the server subprocess: ``<host> [port]``; prints the two URLs."""
    args = list(sys.argv[1:] if argv is None else argv)
    host = args[0] if args else "127.0.0.1"
    port = int(args[1]) if len(args) > 1 and args[1] else None
    bridge = _local_bridge_class()(host=host, port=port)
    sys.stdout.write(f"zmq_url={bridge.zmq_url}\nweb_url={bridge.web_url}\n")
    sys.stdout.flush()
    with contextlib.suppress(KeyboardInterrupt):
        bridge.run()


def _server_env() -> dict[str, str]:
    """The server's environment: this one, with the directory holding apf3d/ on PYTHONPATH."""
    env = dict(os.environ)
    pkg_parent = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [pkg_parent, env.get("PYTHONPATH")]))
    return env


def _read_urls(proc: subprocess.Popen[bytes], timeout: float) -> tuple[str, str] | None:
    """Read ``zmq_url=...`` and ``web_url=...`` from the server within ``timeout`` seconds;
    None when it timed out or the server exited first."""
    if proc.stdout is None:
        return None
    fd, buf = proc.stdout.fileno(), b""
    deadline = time.monotonic() + timeout
    while buf.count(b"\n") < 2:
        left = deadline - time.monotonic()
        chunk = os.read(fd, 4096) if left > 0 and select.select([fd], [], [], left)[0] else b""
        if not chunk:
            return None
        buf += chunk
    urls = dict(line.split("=", 1) for line in buf.decode().splitlines() if "=" in line)
    return urls["zmq_url"], urls["web_url"]


class LiveServer:
    """One meshcat server subprocess (:func:`_serve_main`): the process, its stderr log and the
    two URLs it announced. :meth:`launch` starts it; :meth:`stop` ends it.

    Attributes:
        zmq_url: the ZMQ address a :class:`meshcat.Visualizer` connects to.
        web_url: the viewer's web URL.
    """

    def __init__(self, proc: subprocess.Popen[bytes], log: Any, zmq_url: str,
                 web_url: str) -> None:
        self._proc: subprocess.Popen[bytes] | None = proc
        self._log = log
        self.zmq_url, self.web_url = zmq_url, web_url

    @classmethod
    def launch(cls, command: Sequence[str], timeout: float) -> LiveServer:
        """Run ``command`` and wait up to ``timeout`` seconds for its URLs.

        Raises:
            RuntimeError: The server exited or stayed silent (the message holds its log).
        """
        log = tempfile.TemporaryFile()  # the server's stderr (websocket messages)
        proc = subprocess.Popen(
            list(command), stdout=subprocess.PIPE, stderr=log, env=_server_env(),
            start_new_session=True,
        )  # fmt: skip
        urls = _read_urls(proc, timeout)
        if urls is None:  # timeout or the server exited
            server = cls(proc, log, "", "")
            tail = server.log_tail()
            server.stop()
            raise RuntimeError(f"the meshcat server did not start: {tail}")
        return cls(proc, log, *urls)

    @property
    def running(self) -> bool:
        """Whether the subprocess is still running."""
        return self._proc is not None and self._proc.poll() is None

    def log_tail(self) -> str:
        """The last 2000 bytes of the server's stderr."""
        if self._log is None:
            return ""
        self._log.seek(0)
        return self._log.read()[-2000:].decode("utf-8", "replace")

    def stop(self) -> None:
        """Terminate the subprocess (kill it after 5 s) and close its pipe and log."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc is not None and proc.stdout is not None:
            proc.stdout.close()
        if self._log is not None:
            self._log.close()
            self._log = None


@dataclass(frozen=True, eq=False)
class _ShownScene:
    """What :meth:`LiveViewer.show` drew, which :meth:`LiveViewer.animate` animates."""

    model: pin.Model
    geometry_model: pin.GeometryModel
    options: SceneOptions


def _draw(vis: meshcat.Visualizer, shown: _ShownScene, q: ArrayLike, t: ArrayLike | None,
          end_effector: str | None) -> np.ndarray:
    """Replace the scene under ``ROOT`` by ``shown`` at ``q`` (one configuration or a path);
    return the world points to frame."""
    motion = prepare_motion(shown.model, shown.geometry_model, q, t, end_effector,
                            shown.options, MAX_FRAMES)
    vis[ROOT].delete()
    return build_scene(vis, shown.geometry_model, motion, shown.options)


class LiveViewer:
    """A meshcat server on the local machine only, for notebooks and scripts.

    Nothing starts at construction: :meth:`start` (called by :meth:`show` when needed)
    launches the server (a :class:`LiveServer`) that listens on ``host`` (127.0.0.1 by
    default, not meshcat's 0.0.0.0), connects a meshcat client and exposes :attr:`url`.

    Example:
        >>> viewer = LiveViewer()  # doctest: +SKIP
        >>> viewer.show(model, collision_model, q0, obstacles=obstacles)  # doctest: +SKIP
        >>> viewer.animate(q_path)  # doctest: +SKIP
        >>> viewer.close()  # doctest: +SKIP
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int | None = None,
        *,
        allow_remote: bool = False,
        start_timeout: float = 20.0,
    ) -> None:
        """Configure (not start) the viewer.

        Args:
            host: Address the server listens on; must be ``localhost`` or an IPv4
                loopback address unless ``allow_remote`` is set (IPv6 is not supported by
                meshcat's server).
            port: Web port; default the first free port from 7000.
            allow_remote: Accept a non-loopback ``host`` (exposes the viewer on the network).
            start_timeout: Seconds to wait for the server to announce its URLs.

        Raises:
            InvalidParameter: A non-loopback host without ``allow_remote``, or a bad port.
        """
        if not _is_loopback(host) and not allow_remote:
            raise InvalidParameter(
                f"host {host!r} is not a loopback address; pass allow_remote=True to expose it"
            )
        if port is not None and not 0 < int(port) < 65536:
            raise InvalidParameter(f"port must be in 1..65535, got {port}")
        self.host, self.port, self.start_timeout = host, port, float(start_timeout)
        self._server: LiveServer | None = None
        self._vis: meshcat.Visualizer | None = None
        self._scene: _ShownScene | None = None
        self.zmq_url: str | None = None
        self.web_url: str | None = None

    @property
    def started(self) -> bool:
        """Whether the server subprocess is running."""
        return self._server is not None and self._server.running

    @property
    def url(self) -> str | None:
        """The viewer's web URL once started."""
        return self.web_url

    def server_command(self) -> list[str]:
        """The command line :meth:`start` runs (no server is started by calling this)."""
        code = "from apf3d.viz.live import _serve_main; _serve_main()"
        return [sys.executable, "-u", "-c", code, self.host, str(self.port or "")]

    def start(self) -> LiveViewer:
        """Start the server subprocess and connect to it (no-op if already started)."""
        if self.started:
            return self
        self.close()  # a server that died: its pipe and log
        self._server = LiveServer.launch(self.server_command(), self.start_timeout)
        self.zmq_url, self.web_url = self._server.zmq_url, self._server.web_url
        with contextlib.redirect_stdout(None):  # meshcat prints the URL
            self._vis = meshcat.Visualizer(zmq_url=self.zmq_url)
        return self

    @property
    def visualizer(self) -> meshcat.Visualizer:
        """The connected :class:`meshcat.Visualizer` (starts the server if needed)."""
        if self._vis is None or not self.started:
            self.start()
        if self._vis is None:  # pragma: no cover - start() sets it or raises
            raise RuntimeError("the meshcat visualizer is not connected")
        return self._vis

    def show(
        self,
        model: pin.Model,
        geometry_model: pin.GeometryModel,
        q: ArrayLike | None = None,
        *,
        obstacles: Sequence[Obstacle] = (),
        goal_position: ArrayLike | None = None,
        robot_color: Sequence[float] | None = None,
    ) -> LiveViewer:
        """(Re)load the robot at ``q`` (default neutral), the obstacles and the goal."""
        vis = self.visualizer
        opt = SceneOptions(
            obstacles=list(obstacles), goal_position=goal_position, trail=False,
            robot_color=robot_color,
        )  # fmt: skip
        shown = _ShownScene(model, geometry_model, opt)
        points = _draw(vis, shown, pin.neutral(model) if q is None else q, None, None)
        set_camera(vis, *fit_camera(points, target=np.zeros(3)))  # orbit target = origin
        self._scene = shown
        return self

    def animate(
        self,
        q_path: ArrayLike,
        *,
        t: ArrayLike | None = None,
        end_effector: str | None = None,
        trail: bool = True,
        control_points: Sequence[Sequence[ControlSegment]] | None = None,
        obstacle_placements: Sequence[Sequence[pin.SE3]] | None = None,
        play: bool = True,
    ) -> LiveViewer:
        """Send ``q_path`` as a meshcat animation of the scene given to :meth:`show`."""
        if self._scene is None:
            raise InvalidParameter("call show(model, geometry_model, ...) before animate()")
        opt = dataclasses.replace(
            self._scene.options, trail=trail, control_points=control_points,
            obstacle_placements=obstacle_placements, play=play,
        )  # fmt: skip
        _draw(self.visualizer, dataclasses.replace(self._scene, options=opt), q_path, t,
              end_effector)
        return self

    def close(self) -> None:
        """Stop the server subprocess started by this viewer."""
        server, self._server, self._vis = self._server, None, None
        if server is not None:
            server.stop()

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
