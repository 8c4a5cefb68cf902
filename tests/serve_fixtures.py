"""For the web tests: a real ``acvstereo serve`` process on a free localhost port, and stereo files."""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

# The acceptance limit for `acvstereo serve` to answer on `/`, in seconds of the server's CPU time: on
# an idle machine that is its wall time (start-up is one busy thread), and unlike the wall time it does
# not grow when other jobs share the cores.
STARTUP_LIMIT_S = 15.0
_FOLDER = re.compile(r"temporary files in (\S+),")


@dataclass
class Server:
    """A running server: its process, URL, private folder and how long it took to answer on ``/``
    (wall-clock and CPU seconds)."""

    process: subprocess.Popen
    port: int
    url: str
    folder: Path
    startup_s: float
    startup_cpu_s: float
    log: Path

    def rss_mb(self) -> float:
        """The server's resident memory in MiB."""
        status = Path(f"/proc/{self.process.pid}/status").read_text()
        return int(re.search(r"VmRSS:\s+(\d+) kB", status).group(1)) / 1024

    def cpu_s(self) -> float:
        """User + system CPU seconds the server has used."""
        fields = Path(f"/proc/{self.process.pid}/stat").read_text().rpartition(")")[2].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self, timeout: float = 30.0) -> int:
        """SIGTERM, as a service manager stops it; the exit status."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=2) as response:
            return response.status == 200
    except OSError:
        return False


def start_server(folder: Path, *options: str, threads: int | None = None, timeout: float = 90.0) -> Server:
    """Start ``acvstereo serve`` with ``options`` and wait until it answers on ``/``."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    log = folder / "server.log"
    env = dict(os.environ, **({"OMP_NUM_THREADS": str(threads)} if threads else {}))
    start = time.perf_counter()
    with open(log, "w") as handle:
        process = subprocess.Popen([sys.executable, "-m", "acvstereo", "serve", "--port", str(port), *options],
                                   stdout=handle, stderr=subprocess.STDOUT, env=env)
    while not _answers(url):
        if process.poll() is not None or time.perf_counter() - start > timeout:
            process.kill()
            raise RuntimeError(f"acvstereo serve did not come up:\n{log.read_text()}")
        time.sleep(0.1)
    startup = time.perf_counter() - start
    while not (match := _FOLDER.search(log.read_text())):
        time.sleep(0.1)
    server = Server(process, port, url, Path(match.group(1)), startup, 0.0, log)
    server.startup_cpu_s = server.cpu_s()
    return server


def folder_bytes(folder: Path) -> int:
    """The bytes under ``folder`` as ``du`` counts them (files and folders), the way the server's cap does."""
    return sum(path.lstat().st_size for path in folder.rglob("*"))


def listening_addresses(port: int) -> set[str]:
    """The IPv4/IPv6 addresses (hex, as /proc/net shows them) with a socket listening on ``port``."""
    addresses = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, _, hex_port = local.partition(":")
            if state == "0A" and int(hex_port, 16) == port:
                addresses.add(address)
    return addresses


def texture(height: int, width: int, seed: int) -> np.ndarray:
    """A random, smoothly varying uint8 RGB texture (matchable: every patch is distinct)."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (height // 4 + 1, width // 4 + 1, 3), dtype=np.uint8)
    return np.asarray(Image.fromarray(coarse).resize((width, height), Image.BILINEAR))


def shifted_pair(height: int, width: int, seed: int, shift: int) -> tuple[np.ndarray, np.ndarray]:
    """A left texture and the right view of it ``shift`` px away (constant disparity ``shift``)."""
    scene = texture(height, width + shift, seed)
    return np.ascontiguousarray(scene[:, :width]), np.ascontiguousarray(scene[:, shift:])


def save_as(path: Path, rgb: np.ndarray, kind: str) -> Path:
    """Write an RGB uint8 image as ``kind``: rgb, gray (8-bit), gray16 (16-bit) or rgba."""
    if kind == "gray":
        image = Image.fromarray(rgb).convert("L")
    elif kind == "gray16":
        image = Image.fromarray(np.asarray(Image.fromarray(rgb).convert("L"), dtype=np.uint16) * 257)
    elif kind == "rgba":
        image = Image.fromarray(np.dstack([rgb, np.full(rgb.shape[:2], 200, np.uint8)]))
    else:
        image = Image.fromarray(rgb)
    image.save(path)
    return path
