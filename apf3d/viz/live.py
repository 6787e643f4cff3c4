"""A live meshcat viewer for notebooks and scripts: a server subprocess that listens on 127.0.0.1
only, nothing started before :meth:`LiveViewer.start` (or a first :meth:`LiveViewer.show`)."""

from __future__ import annotations

import contextlib
import ipaddress
import os
import select
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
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

__all__ = ["LiveViewer"]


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


class LiveViewer:
    """A meshcat server on the local machine only, for notebooks and scripts.

    Nothing starts at construction: :meth:`start` (called by :meth:`show` when needed)
    launches the server as a subprocess that listens on ``host`` (127.0.0.1 by default,
    not meshcat's 0.0.0.0), connects a meshcat client and exposes :attr:`url`.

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
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: Any = None
        self._vis: meshcat.Visualizer | None = None
        self._scene: tuple[pin.Model, pin.GeometryModel, SceneOptions] | None = None
        self.zmq_url: str | None = None
        self.web_url: str | None = None

    @property
    def started(self) -> bool:
        """Whether the server subprocess is running."""
        return self._proc is not None and self._proc.poll() is None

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
        env = dict(os.environ)
        pkg_parent = str(Path(__file__).resolve().parents[2])  # the directory holding apf3d/
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [pkg_parent, env.get("PYTHONPATH")]))
        self._log = tempfile.TemporaryFile()  # the server's stderr (websocket messages)
        self._proc = subprocess.Popen(
            self.server_command(), stdout=subprocess.PIPE, stderr=self._log,
            env=env, start_new_session=True,
        )  # fmt: skip
        self.zmq_url, self.web_url = self._read_urls()
        with contextlib.redirect_stdout(None):  # meshcat prints the URL
            self._vis = meshcat.Visualizer(zmq_url=self.zmq_url)
        return self

    def _read_urls(self) -> tuple[str, str]:
        """Read ``zmq_url=...`` and ``web_url=...`` from the server, within the timeout."""
        assert self._proc is not None and self._proc.stdout is not None
        fd, buf = self._proc.stdout.fileno(), b""
        deadline = time.monotonic() + self.start_timeout
        while buf.count(b"\n") < 2:
            left = deadline - time.monotonic()
            chunk = os.read(fd, 4096) if left > 0 and select.select([fd], [], [], left)[0] else b""
            if not chunk:  # timeout or the server exited
                log = self._server_log()
                self.close()
                raise RuntimeError(f"the meshcat server did not start: {log}")
            buf += chunk
        urls = dict(line.split("=", 1) for line in buf.decode().splitlines() if "=" in line)
        return urls["zmq_url"], urls["web_url"]

    def _server_log(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        return self._log.read()[-2000:].decode("utf-8", "replace")

    @property
    def visualizer(self) -> meshcat.Visualizer:
        """The connected :class:`meshcat.Visualizer` (starts the server if needed)."""
        if self._vis is None or not self.started:
            self.start()
        assert self._vis is not None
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
        vis[ROOT].delete()
        q0 = pin.neutral(model) if q is None else q
        opt = SceneOptions(
            obstacles=list(obstacles), goal_position=goal_position, trail=False,
            robot_color=robot_color,
        )  # fmt: skip
        motion = prepare_motion(model, geometry_model, q0, None, None, opt, MAX_FRAMES)
        points = build_scene(vis, geometry_model, motion, opt)
        set_camera(vis, *fit_camera(points, target=np.zeros(3)))  # orbit target = origin
        self._scene = (model, geometry_model, opt)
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
        model, geometry_model, shown = self._scene
        opt = SceneOptions(
            obstacles=shown.obstacles, goal_position=shown.goal_position, trail=trail,
            control_points=control_points, obstacle_placements=obstacle_placements,
            robot_color=shown.robot_color, play=play,
        )  # fmt: skip
        motion = prepare_motion(model, geometry_model, q_path, t, end_effector, opt, MAX_FRAMES)
        vis = self.visualizer
        vis[ROOT].delete()
        build_scene(vis, geometry_model, motion, opt)
        return self

    def close(self) -> None:
        """Stop the server subprocess started by this viewer."""
        proc, self._proc, self._vis = self._proc, None, None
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

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
