"""``acvstereo.serve.cache.FileCache``: what the server's folder keeps, by age and size (no server)."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from acvstereo.serve.cache import FileCache

KB = 1000


def _write(path: Path, size: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\0" * size)
    return path


def _served(cache: FileCache, size: int = 100 * KB, uploads: tuple[str, ...] = ()) -> Path:
    """One request that writes ``size`` bytes of results; its result folder."""
    with cache.request(uploads) as folder:
        _write(folder / "disparity.pfm", size)
    time.sleep(0.01)  # the next entry is strictly newer
    return folder


def test_above_the_cap_the_oldest_go_first_never_the_examples(tmp_path):
    examples = _write(tmp_path / "examples" / "left.png", 100 * KB)
    # Room for the examples and two results (each ~100 KB plus its folder), not three.
    cache = FileCache(tmp_path, max_bytes=350 * KB, keep_seconds=3600)
    results = []
    for _ in range(5):
        results.append(_served(cache))
        assert cache.size() <= cache.max_bytes
    assert examples.is_file()
    assert [folder.is_dir() for folder in results] == [False, False, False, True, True]


def test_a_running_request_keeps_its_uploads_and_the_latest_result_survives(tmp_path):
    cache = FileCache(tmp_path, max_bytes=0, keep_seconds=3600)
    upload = _write(tmp_path / "0a1b2c" / "left.png", 10 * KB)
    other = _write(tmp_path / "3d4e5f" / "right.png", 10 * KB)
    with cache.request([str(upload), None]) as folder:
        cache.trim()
        assert upload.is_file() and folder.is_dir() and not other.exists()
        _write(folder / "disparity.pfm", 10 * KB)
    assert not upload.exists() and (folder / "disparity.pfm").is_file(), "the latest result must stay"
    with pytest.raises(RuntimeError), cache.request([]) as failed:
        raise RuntimeError("the network failed")
    assert not failed.exists() and folder.is_dir(), "a failed request leaves nothing and is not the latest"
    assert _served(cache).is_dir() and not folder.exists()


def test_files_past_the_retention_time_go_even_under_the_cap(tmp_path):
    cache = FileCache(tmp_path, max_bytes=10**9, keep_seconds=0.2)
    old = _write(tmp_path / "0a1b2c" / "left.png", KB)
    first = _served(cache)
    assert old.is_file() and first.is_dir()
    time.sleep(0.3)
    latest = _served(cache)
    assert not old.exists() and not first.exists() and latest.is_dir()
