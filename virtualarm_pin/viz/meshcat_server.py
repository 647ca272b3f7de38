"""A private Meshcat server bound to 127.0.0.1, started and stopped by us.

meshcat 0.3.2's own ``Visualizer()`` spawns a server whose web side listens on every interface
and silently moves to the next port when one is busy. :class:`MeshcatServer` instead runs this
module in a child process: both the ZeroMQ socket and the web server listen on 127.0.0.1 only,
on ports chosen free by the OS, and ``stop()`` (or leaving the ``with`` block) ends it.

    python -m virtualarm_pin.viz.meshcat_server --zmq-port 0 --web-port 0
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from types import TracebackType

from virtualarm_pin.net import HOST, free_port


class MeshcatServer:
    """A Meshcat server in a child process, on loopback.

    Attributes:
        zmq_url: where a ``meshcat.Visualizer(zmq_url=...)`` connects.
        web_url: the page to open in a browser.

    """

    def __init__(self, *, web_port: int = 0, zmq_port: int = 0, timeout: float = 20.0) -> None:
        web_port = web_port or free_port()
        zmq_port = zmq_port or free_port()
        self.zmq_url = f"tcp://{HOST}:{zmq_port}"
        self.web_url = f"http://{HOST}:{web_port}/static/"
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "virtualarm_pin.viz.meshcat_server",
                "--zmq-port",
                str(zmq_port),
                "--web-port",
                str(web_port),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        deadline = time.monotonic() + timeout
        while self.process.stdout is not None and time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if line.startswith("ready"):
                return
            if not line and self.process.poll() is not None:
                break
        self.stop()
        raise RuntimeError(f"the Meshcat server did not start on {HOST}:{web_port} (port in use?)")

    def stop(self) -> None:
        """End the server process and wait for it."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.stop()


def _end_with_parent(every: float = 0.5) -> None:
    """End this process once its parent is gone (killed with -9, say), checked every ``every`` s."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every)
        os._exit(0)

    threading.Thread(target=watch, daemon=True).start()


def serve(zmq_port: int, web_port: int) -> None:
    """Run a Meshcat bridge on 127.0.0.1 until the process is ended."""
    import tornado.web
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self) -> tornado.web.Application:
            app = super().make_app()
            listen = app.listen

            def listen_on_loopback(port: int, address: str = "", **kwargs: object) -> object:
                return listen(port, address=HOST, **kwargs)

            app.listen = listen_on_loopback  # type: ignore[method-assign]
            return app

    bridge = LoopbackBridge(zmq_url=f"tcp://{HOST}:{zmq_port}", host=HOST, port=web_port)
    _end_with_parent()
    print("ready", bridge.zmq_url, bridge.web_url, flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


def main(argv: list[str] | None = None) -> None:
    """Command line of the server process."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--zmq-port", type=int, required=True)
    parser.add_argument("--web-port", type=int, required=True)
    args = parser.parse_args(argv)
    serve(args.zmq_port, args.web_port)


if __name__ == "__main__":
    main()
