"""The disk use of ``acvstereo serve``: one private folder for Gradio's copies of the uploads and the
results of every request, kept within a retention time and a size cap (no Gradio needed).

Gradio serves the files inside its cache folder as they are, so results written there are stored
once; the server makes the private folder that cache (``GRADIO_TEMP_DIR``).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

__all__ = ["FileCache"]


@dataclass(frozen=True)
class _Entry:
    """A child of the cache folder (a Gradio upload folder, a request's result folder), its size in
    bytes and the time of its newest change."""

    path: Path
    size: int
    changed: float


def _entry(path: Path) -> _Entry:
    """``path`` measured, as ``du`` does (every file and folder in it); what Gradio's own clean-up
    removes meanwhile counts for nothing."""
    items = [path]
    for folder, folders, files in os.walk(path):  # nothing to walk for a file
        items += [Path(folder, name) for name in (*folders, *files)]
    size, changed = 0, 0.0
    for item in items:
        with contextlib.suppress(FileNotFoundError):
            stat = item.lstat()
            size += stat.st_size
            # Gradio ages its files by the later of ctime and mtime (a copy handed out again is touched).
            changed = max(changed, stat.st_ctime, stat.st_mtime)
    return _Entry(path, size, changed)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


class FileCache:
    """The server's files in ``root``, removed by entry (a direct child of ``root``): an entry whose
    newest file is older than ``keep_seconds``, then, oldest first, entries while the folder holds more
    than ``max_bytes``. :meth:`trim` runs after every request.

    Never removed: what ``root`` held when the cache was made (the page's examples), the uploads and
    result folder of a request in progress, and the latest result, so that its downloads still work.
    A cap below a few requests' files may remove the uploads of a request still waiting in the queue,
    or a result before a slow client fetched it.
    """

    def __init__(self, root: Path, max_bytes: int, keep_seconds: float):
        self.root = root.resolve()
        self.max_bytes = max_bytes
        self.keep_seconds = keep_seconds
        self._pinned = set(self.root.iterdir())
        self._busy: Counter[Path] = Counter()
        self._latest: Path | None = None
        self._lock = threading.Lock()

    def size(self) -> int:
        """Bytes in the folder now."""
        return sum(_entry(path).size for path in self.root.iterdir())

    def _entry_of(self, upload: str) -> Path | None:
        """The entry holding ``upload`` (None for a file outside the cache)."""
        path = Path(upload).resolve()
        return self.root / path.relative_to(self.root).parts[0] if path.is_relative_to(self.root) else None

    @contextlib.contextmanager
    def request(self, uploads: Iterable[str | None]) -> Iterator[Path]:
        """A fresh result folder for one request, kept with the request's ``uploads`` (paths, None for
        none given) while it runs. A request that fails leaves no results; one that succeeds becomes
        the latest result. The cache is trimmed on the way out either way."""
        folder = Path(tempfile.mkdtemp(prefix="result-", dir=self.root))
        busy = Counter({folder, *filter(None, (self._entry_of(path) for path in uploads if path))})
        with self._lock:
            self._busy += busy
        try:
            yield folder
        except BaseException:
            _remove(folder)
            raise
        else:
            self._latest = folder
        finally:
            with self._lock:
                self._busy -= busy
            self.trim()

    def trim(self) -> None:
        """Remove the expired entries, then the oldest ones while the folder is above the cap."""
        with self._lock:
            keep = self._pinned | set(self._busy) | {self._latest}
            entries = sorted((_entry(path) for path in self.root.iterdir()), key=lambda entry: entry.changed)
            total = sum(entry.size for entry in entries)
            expired = time.time() - self.keep_seconds
            for entry in entries:
                if entry.path not in keep and (entry.changed < expired or total > self.max_bytes):
                    _remove(entry.path)
                    total -= entry.size
