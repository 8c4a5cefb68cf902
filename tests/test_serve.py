"""``acvstereo serve`` through its API, with ``gradio_client``: start-up and security, bad inputs,
the outputs against the CLI's, and a load test (4 concurrent clients × 5 requests).

One server for the module (``server``): 1 torch thread like the references computed here, a 0.02 MP
size limit (small pairs are 64×128 = 0.008 MP) and a 20 MB upload limit.
"""
from __future__ import annotations

import json
import statistics
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gradio", reason="acvstereo serve needs the web extra (pip install -e '.[web]')")
gradio_client = pytest.importorskip("gradio_client")
httpx = pytest.importorskip("httpx")  # gradio_client's HTTP library

from predict_fixtures import one_thread  # noqa: E402,F401  (autouse fixture: one torch thread)
from serve_fixtures import (STARTUP_LIMIT_S, folder_bytes, free_port, listening_addresses, save_as,  # noqa: E402
                            shifted_pair, start_server)

from acvstereo import StereoMatcher  # noqa: E402
from acvstereo.checkpoint import bundled_checkpoint  # noqa: E402
from acvstereo.cli import main as cli_main  # noqa: E402
from acvstereo.geometry import read_ply  # noqa: E402
from acvstereo.io import read_disparity, read_pfm, write_pfm  # noqa: E402
from acvstereo.pairs import pairs_from_side_by_side  # noqa: E402

SIZE = (64, 128)
KINDS = ("rgb", "gray", "gray16", "rgba", "sbs")
CLIENTS, REQUESTS = 4, 5
FILE_INPUTS = ("left", "right", "checkpoint_file", "ground_truth", "calib")
# Memory the server may keep after the load test, beyond its warmed-up baseline.
MEMORY_SLACK_MB = 200


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    server = start_server(tmp_path_factory.mktemp("serve"), "--max-megapixels", "0.02", "--max-upload-mb", "20",
                          threads=1)
    yield server
    server.stop()


@pytest.fixture(scope="module")
def client(server, tmp_path_factory):
    return gradio_client.Client(server.url, verbose=False, download_files=str(tmp_path_factory.mktemp("downloads")))


@pytest.fixture(scope="module")
def matcher():
    return StereoMatcher()


def ask(client, left: Path | None, right: Path | None = None, **options):
    """One request through the API: the images and the ``options`` given, the page's defaults for the rest."""
    values = {"left": left, "right": right, **options}
    return client.predict(**{name: gradio_client.handle_file(str(value)) if name in FILE_INPUTS and value else value
                             for name, value in values.items()}, api_name="/match")


def outputs(result) -> dict:
    names = ("disparity", "colorbar", "confidence", "error", "cloud", "downloads", "summary")
    return dict(zip(names, result))


def download(result, suffix: str) -> Path:
    return next(Path(path) for path in outputs(result)["downloads"] if path.endswith(suffix))


def write_pair(folder: Path, name: str, kind: str, seed: int, shift: int, size=SIZE) -> tuple[Path, Path | None]:
    """A pair saved as ``kind``; ``sbs`` is one side-by-side file (right None)."""
    folder.mkdir(parents=True, exist_ok=True)
    left, right = shifted_pair(*size, seed=seed, shift=shift)
    if kind == "sbs":
        return save_as(folder / f"{name}_sbs.png", np.hstack([left, right]), "rgb"), None
    return save_as(folder / f"{name}_left.png", left, kind), save_as(folder / f"{name}_right.png", right, kind)


def reference(matcher, left: Path, right: Path | None) -> np.ndarray:
    """What the CLI computes for these files (side-by-side split as `predict --sbs` splits it)."""
    if right is None:
        pair = pairs_from_side_by_side(left)[0]
        return matcher.predict(pair.left, pair.right).disparity
    return matcher.predict(left, right).disparity


def test_serve_starts_fast_on_localhost_only_with_a_private_folder(server):
    print(f"start-up: {server.startup_s:.1f} s wall, {server.startup_cpu_s:.1f} s CPU")
    assert server.startup_cpu_s < STARTUP_LIMIT_S, f"took {server.startup_cpu_s:.1f} CPU s to answer on /"
    with urllib.request.urlopen(server.url) as response:
        assert response.status == 200 and b"acvstereo" in response.read()
    assert listening_addresses(server.port) == {"0100007F"}, "must listen on 127.0.0.1 only"
    assert server.folder.is_dir() and server.folder.stat().st_mode & 0o777 == 0o700
    assert "share" not in server.log.read_text().lower()


def test_a_bad_checkpoint_stops_serve_before_it_serves(tmp_path, capsys, monkeypatch):
    for name in ("GRADIO_TEMP_DIR", "GRADIO_ANALYTICS_ENABLED"):  # `serve` sets them; restored afterwards
        monkeypatch.setenv(name, "")
    folders = set(Path(tempfile.gettempdir()).glob("acvstereo-serve-*"))
    bad = tmp_path / "weights.ckpt"
    bad.write_text("not a checkpoint")
    assert cli_main(["serve", "--checkpoint", str(bad), "--port", str(free_port())]) == 2
    error = capsys.readouterr().err
    assert error.startswith("acvstereo serve: error:") and "weights.ckpt" in error and len(error.splitlines()) == 1
    assert set(Path(tempfile.gettempdir()).glob("acvstereo-serve-*")) == folders, "private folder left behind"


def test_outputs_are_the_cli_outputs_with_ground_truth_and_camera(client, matcher, tmp_path):
    left, right = write_pair(tmp_path, "pair", "rgb", seed=1, shift=6)
    truth = tmp_path / "truth.pfm"
    write_pfm(truth, np.full(SIZE, 6.0, np.float32))
    result = ask(client, left, right, ground_truth=truth, focal=100.0, baseline=0.5)
    cli = tmp_path / "cli"
    assert cli_main(["predict", str(left), str(right), "-o", str(cli), "--pfm", "--png16", "--ply",
                     "--focal", "100", "--baseline", "0.5"]) == 0
    np.testing.assert_allclose(read_pfm(download(result, ".pfm")), read_pfm(cli / "pair_left.pfm"), atol=1e-4)
    np.testing.assert_allclose(read_disparity(download(result, ".png"))[0], read_disparity(cli / "pair_left.png")[0],
                               atol=1 / 256)
    np.testing.assert_allclose(read_ply(download(result, ".ply")), read_ply(cli / "pair_left.ply"), atol=1e-3)
    out = outputs(result)
    disparity = read_pfm(download(result, ".pfm"))
    epe = float(np.abs(disparity - 6.0).mean())
    assert f"EPE {epe:.2f} px" in out["summary"] and "focal 100 px, baseline 0.5" in out["summary"]
    assert out["error"] and Path(out["error"]).is_file() and Path(out["cloud"]).is_file()
    assert 'data-vmin="' in out["colorbar"] and "px" in out["colorbar"]


def test_downscale_on_request_keeps_the_input_size(client, tmp_path):
    left, right = write_pair(tmp_path, "large", "rgb", seed=2, shift=8, size=(128, 256))
    result = ask(client, left, right, downscale=True)
    assert read_pfm(download(result, ".pfm")).shape == (128, 256)
    assert "downscaled ×0.781" in outputs(result)["summary"]


def test_enlarge_matches_a_small_pair_enlarged_within_the_limit(client, matcher, tmp_path):
    left, right = write_pair(tmp_path, "small", "rgb", seed=2, shift=8)
    result = ask(client, left, right, enlarge=True)
    disparity = read_pfm(download(result, ".pfm"))
    assert disparity.shape == SIZE and "enlarged ×1.50" in outputs(result)["summary"]  # 0.02 MP allows 1.56
    np.testing.assert_allclose(disparity, matcher.predict(left, right, scale=1.5).disparity, atol=1e-3)


def _bad_inputs(folder: Path) -> dict[str, tuple[dict, str]]:
    """Case -> (request, a piece of the message the page shows)."""
    left, right = write_pair(folder, "ok", "rgb", seed=3, shift=4)
    other, _ = write_pair(folder, "other", "rgb", seed=4, shift=4, size=(64, 96))
    large, large_right = write_pair(folder, "large", "rgb", seed=5, shift=4, size=(128, 256))
    text = folder / "notes.png"
    text.write_text("not an image")
    truncated = folder / "truncated.png"
    truncated.write_bytes(left.read_bytes()[:200])
    truth = folder / "truth.npy"
    np.save(truth, np.ones((10, 10), np.float32))
    return {
        "mismatched sizes": ({"left": left, "right": other}, "differ in size"),
        "not an image": ({"left": text, "right": right}, "cannot decode image notes.png"),
        "corrupt image": ({"left": left, "right": truncated}, "right image: cannot decode image truncated.png"),
        "right image missing": ({"left": left, "right": None}, "give the right image"),
        "too large": ({"left": large, "right": large_right}, "above this server's limit of 0.02 MP"),
        "wrong architecture": ({"left": left, "right": right, "model": "fast_acvnet_plus",
                                "checkpoint_file": bundled_checkpoint("fast_acvnet")}, "it is a 'fast_acvnet' checkpoint"),
        "unknown checkpoint": ({"left": left, "right": right, "checkpoint": "/etc/passwd"}, "unknown checkpoint"),
        "ground truth of another size": ({"left": left, "right": right, "ground_truth": truth}, "is 10x10 px"),
    }


def test_bad_inputs_get_a_message_and_the_server_keeps_serving(client, server, tmp_path):
    for case, (request, message) in _bad_inputs(tmp_path).items():
        request = dict(request)
        with pytest.raises((gradio_client.exceptions.AppError, ValueError)) as error:
            ask(client, request.pop("left"), request.pop("right"), **request)
        assert message in str(error.value), f"{case}: {error.value}"
        assert server.process.poll() is None, f"the server died on {case}"
    left, right = write_pair(tmp_path, "after", "rgb", seed=6, shift=4)
    assert read_pfm(download(ask(client, left, right), ".pfm")).shape == SIZE


def test_uploads_above_the_limit_are_refused_by_the_server(server):
    """The server's own check (gradio_client and the page refuse such files before sending them)."""
    upload = server.url + "gradio_api/upload"
    refused = httpx.post(upload, files={"files": ("huge.png", b"\0" * 20_000_001)})
    assert refused.status_code == 413 and "maximum allowed size of 20000000 bytes" in refused.text
    assert httpx.post(upload, files={"files": ("small.png", b"\0" * 1000)}).status_code == 200


def test_a_server_file_that_was_not_uploaded_cannot_be_named(server, tmp_path):
    """The event takes uploads unprocessed, so Gradio's own check must still refuse any path outside
    its upload folder (raw protocol: gradio_client would upload the file first)."""
    secret, _ = write_pair(tmp_path, "secret", "rgb", seed=7, shift=4)
    config = httpx.get(server.url + "config").json()
    fn_index = next(dep["id"] for dep in config["dependencies"] if dep.get("api_name") == "match")
    named = {"path": str(secret), "orig_name": secret.name, "meta": {"_type": "gradio.FileData"}}
    data = [named, named, False, "fast_acvnet", "bundled weights", None, "fp32", False, None, None, None, None]
    results = set(server.folder.glob("result-*"))
    joined = httpx.post(server.url + "gradio_api/queue/join",
                        json={"data": data, "fn_index": fn_index, "session_hash": "not-uploaded"})
    assert joined.status_code == 200
    with httpx.stream("GET", server.url + "gradio_api/queue/data", params={"session_hash": "not-uploaded"},
                      timeout=120) as events:
        done = next(json.loads(line[5:]) for line in events.iter_lines() if "process_completed" in line)
    assert done["success"] is False
    assert set(server.folder.glob("result-*")) == results, "the request reached the matcher"


def test_the_folder_stays_under_max_cache_mb_and_the_latest_download_still_works(tmp_path):
    """A server of its own with a cap of the examples (~2.8 MB) and about three requests' files
    (~0.35 MB each): eight requests never take the folder above it, and the latest result's download
    links still work while the first result's are gone."""
    cap_mb = 4.0
    server = start_server(tmp_path, "--max-megapixels", "0.02", "--max-cache-mb", str(cap_mb), threads=1)
    try:
        client = gradio_client.Client(server.url, verbose=False, download_files=False)
        links = []
        for index in range(8):
            left, right = write_pair(tmp_path / "pairs", f"p{index}", "rgb", seed=200 + index, shift=4)
            links.append(next(file["url"] for file in outputs(ask(client, left, right))["downloads"]
                              if file["path"].endswith(".pfm")))
            assert folder_bytes(server.folder) <= cap_mb * 1e6
        latest = httpx.get(links[-1])
        assert latest.status_code == 200
        pfm = tmp_path / "latest.pfm"
        pfm.write_bytes(latest.content)
        assert read_pfm(pfm).shape == SIZE
        assert httpx.get(links[0]).status_code in (403, 404), "the first result should have been removed"
    finally:
        server.stop()


def _client_loop(server, folder: Path, index: int, expected: dict, latencies: list, failures: list) -> None:
    """One client's requests, in sequence; every result is checked against its own pair's reference."""
    client = gradio_client.Client(server.url, verbose=False, download_files=str(folder / f"downloads{index}"))
    for request in range(REQUESTS):
        name = f"c{index}r{request}"
        left, right = expected[name][0]
        start = time.perf_counter()
        try:
            result = ask(client, left, right, split=right is None)
            latencies.append(time.perf_counter() - start)
            np.testing.assert_allclose(read_pfm(download(result, ".pfm")), expected[name][1], atol=1e-4)
        except Exception as exc:  # every failure is reported, none stops the other clients
            failures.append(f"{name}: {type(exc).__name__}: {exc}")


def test_load_4_clients_x_5_requests_all_correct_and_memory_back_to_baseline(server, client, matcher, tmp_path):
    expected = {}
    for index in range(CLIENTS):
        for request in range(REQUESTS):
            # Every request its own pair (seed, shift) and image kind: a mixed-up result cannot pass.
            kind = KINDS[(index + request) % len(KINDS)]
            name = f"c{index}r{request}"
            files = write_pair(tmp_path / "pairs", name, kind, seed=100 + 10 * index + request, shift=2 + index + request)
            expected[name] = (files, reference(matcher, *files))
    ask(client, *expected["c0r0"][0])  # warm up: the baseline is the server as it is after serving
    before, cpu_before = server.rss_mb(), server.cpu_s()
    latencies, failures = [], []
    threads = [threading.Thread(target=_client_loop, args=(server, tmp_path, i, expected, latencies, failures))
               for i in range(CLIENTS)]
    start = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    wall = time.perf_counter() - start
    time.sleep(1.0)
    after = server.rss_mb()
    figures = {"requests": CLIENTS * REQUESTS, "concurrency": CLIENTS, "answered": len(latencies),
               "median_s": statistics.median(latencies) if latencies else None,
               "max_s": max(latencies, default=None), "wall_s": wall, "server_cpu_s": server.cpu_s() - cpu_before,
               "rss_before_mb": before, "rss_after_mb": after}
    print("load test:", json.dumps(figures))
    (tmp_path / "load.json").write_text(json.dumps(figures, indent=2))
    assert not failures, "\n".join(failures)
    assert len(latencies) == CLIENTS * REQUESTS
    assert after - before < MEMORY_SLACK_MB, f"server memory {before:.0f} -> {after:.0f} MiB"
    assert server.process.poll() is None


def test_zz_stopping_the_server_removes_its_private_folder(server):
    """Last in the module: stops the module's server."""
    assert server.folder.is_dir()
    assert server.stop() == 0
    assert not server.folder.exists()
