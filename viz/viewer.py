"""The Rerun viewer as a child process: the web viewer served on 127.0.0.1, or the native viewer where a
display exists. Nothing it opens listens beyond loopback, and it sends no usage data: it runs with a
configuration directory of its own in which Rerun's analytics are switched off (the user's own Rerun
configuration is left alone). The web viewer page itself runs in the user's browser.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO
from urllib.parse import quote

from voltswarm.runtime.lifetime import die_with_parent
from voltswarm.runtime.timeouts import VIEWER_START_S


class ViewerError(Exception):
    """The viewer could not start; the message says why and what to do."""


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_cli() -> str:
    """The `rerun` binary installed with rerun-sdk (the binary itself, not the Python wrapper on PATH, which
    would leave it running if it were killed)."""
    try:
        import rerun_cli as pkg

        binary = Path(pkg.__file__).parent / "rerun"
    except ImportError:
        binary = Path("/nonexistent")
    if not binary.is_file():
        raise ViewerError(f"the rerun viewer binary is not at {binary}; reinstall voltswarm (pip install -e .), "
                          "which installs rerun-sdk with it")
    return str(binary)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


@dataclass
class Viewer:
    """A running viewer process (its own process group); `stop` ends it and removes its configuration."""

    proc: subprocess.Popen[bytes]
    grpc_port: int
    web_port: int | None
    home: tempfile.TemporaryDirectory[str] = field(repr=False)
    log: IO[bytes] | None = field(default=None, repr=False)

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str | None:
        if self.web_port is None:
            return None
        return f"http://127.0.0.1:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait(self) -> None:
        self.proc.wait()

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self.log is not None:
            self.log.close()
        self.home.cleanup()


def _private_env(home: Path) -> dict[str, str]:
    """The environment of a viewer: its own config and data directories, analytics off in them."""
    env = {**os.environ, "XDG_CONFIG_HOME": str(home / "config"), "XDG_DATA_HOME": str(home / "data")}
    subprocess.run([rerun_cli(), "analytics", "disable"], env=env, capture_output=True, timeout=60, check=False)
    return env


def start(web: bool, files: tuple[Path, ...] = ()) -> Viewer:
    """The web viewer with its gRPC server on 127.0.0.1 (web), or the native viewer (not web; needs a
    display), showing `files` and whatever streams to its gRPC port. Raises ViewerError."""
    if not web and not has_display():
        raise ViewerError("there is no display here (DISPLAY and WAYLAND_DISPLAY are unset) for the native viewer; "
                          "use --viz serve for the web viewer on 127.0.0.1, or --viz save and open the recording "
                          "elsewhere")
    home = tempfile.TemporaryDirectory(prefix="voltswarm-viewer-")
    env = _private_env(Path(home.name))
    grpc = free_port()
    web_port = free_port() if web else None
    cmd = [rerun_cli(), "--bind", "127.0.0.1", "--port", str(grpc), "--hide-welcome-screen", "--expect-data-soon"]
    if web_port is not None:
        cmd += ["--serve-web", "--web-viewer-port", str(web_port)]
    cmd += [str(f) for f in files]
    log = open(Path(home.name) / "viewer.log", "wb")  # noqa: SIM115 (Viewer.stop closes it)
    # its own process group (Ctrl-C in the terminal is the launcher's to handle), dying with the launcher
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, process_group=0,
                            preexec_fn=die_with_parent)
    viewer = Viewer(proc, grpc, web_port, home, log)
    deadline = time.monotonic() + VIEWER_START_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            text = (Path(home.name) / "viewer.log").read_text(errors="replace")[-600:]
            viewer.stop()
            raise ViewerError(f"the rerun viewer exited at start (status {proc.returncode}): {text.strip()}")
        if _listening(grpc) and (web_port is None or _listening(web_port)):
            return viewer
        time.sleep(0.05)
    viewer.stop()
    raise ViewerError(f"the rerun viewer did not listen on 127.0.0.1:{grpc} within {VIEWER_START_S:g} s")


def screenshot(rrd: Path, png: Path, size: str = "1400x900", timeout_s: float = 120.0) -> None:
    """A picture of the dashboard of a saved recording, from the headless native viewer (software Vulkan
    where there is no GPU: Debian's mesa-vulkan-drivers). The recording goes in on stdin, so that the
    viewer has all of it before it draws. Raises ViewerError."""
    with tempfile.TemporaryDirectory(prefix="voltswarm-shot-") as home:
        env = {**_private_env(Path(home)), "WGPU_BACKEND": os.environ.get("WGPU_BACKEND", "vulkan")}
        with rrd.open("rb") as fh:
            done = subprocess.run([rerun_cli(), "-", "--headless", "--window-size", size, "--screenshot-to", str(png)],
                                  stdin=fh, env=env, capture_output=True, timeout=timeout_s, preexec_fn=die_with_parent)
    if done.returncode != 0 or not png.is_file():
        tail = (done.stdout + done.stderr).decode(errors="replace").strip()[-600:]
        raise ViewerError(f"the headless viewer made no picture (status {done.returncode}): {tail}; it needs a "
                          "Vulkan driver (on Debian: apt-get install mesa-vulkan-drivers)")
