"""``acvstereo serve``: the stereo-matching web page (Gradio; ``pip install acvstereo[web]``).

It listens on 127.0.0.1 unless ``--host`` says otherwise and never opens a public share link. Uploads,
results and the examples live in a private temporary folder (mode 0700), Gradio's cache: a request's
files are removed once they are ``--keep-minutes`` old, and the oldest go first while the folder is
above ``--max-cache-mb`` (see :class:`acvstereo.serve.cache.FileCache`); the folder is removed when
the server stops (Ctrl+C or SIGTERM).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Iterator

from ..errors import AcvStereoError, InputError
from ..precision import PRECISIONS
from ..predict import DEFAULT_MODEL

if TYPE_CHECKING:
    import gradio


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve", help="a web page for stereo matching (needs acvstereo[web])",
        description="Serve a Gradio page: upload a stereo pair, see disparity, confidence, error map and a 3D "
                    "point cloud, download PFM / KITTI PNG / PLY. Stop it with Ctrl+C.",
    )
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1: this machine only; 0.0.0.0: every network)")
    parser.add_argument("--port", type=int, default=7860, help="port (default 7860)")
    parser.add_argument("--model", default=DEFAULT_MODEL, help=f"default model (default {DEFAULT_MODEL})")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="FILE",
                        help="weights offered besides the bundled ones (repeatable; the first is the default)")
    parser.add_argument("--precision", default="fp32", choices=list(PRECISIONS), help="default precision")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, …")
    parser.add_argument("--max-megapixels", type=float, default=1.0,
                        help="largest image matched, in megapixels (default 1.0); larger pairs are refused "
                             "unless the page's 'downscale' is ticked")
    parser.add_argument("--max-upload-mb", type=float, default=50.0, help="largest upload in MB (default 50)")
    parser.add_argument("--concurrency", type=int, default=1,
                        help="requests matched at the same time (default 1; the others wait in the queue)")
    parser.add_argument("--queue-size", type=int, default=32,
                        help="requests that may wait (default 32); beyond it the page says the queue is full")
    parser.add_argument("--max-cache-mb", type=float, default=500.0,
                        help="most disk the uploads and results may take, in MB (default 500); above it the "
                             "oldest requests' files are removed (never the latest result)")
    parser.add_argument("--keep-minutes", type=float, default=60.0,
                        help="how long a request's files stay downloadable, in minutes (default 60)")
    parser.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    for option in ("port", "max_megapixels", "max_upload_mb", "concurrency", "queue_size", "max_cache_mb",
                   "keep_minutes"):
        if not getattr(args, option) > 0:
            raise InputError(f"--{option.replace('_', '-')} must be positive, got {getattr(args, option)}")


@contextlib.contextmanager
def _private_folder() -> Iterator[Path]:
    """A temporary folder only this user can read, removed on the way out."""
    folder = Path(tempfile.mkdtemp(prefix="acvstereo-serve-"))
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _import_app() -> ModuleType:
    try:
        from ..serve import app
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] in ("gradio", "gradio_client"):
            raise AcvStereoError("acvstereo serve needs the web extra: pip install 'acvstereo[web]'") from None
        raise
    return app


def _build(args: argparse.Namespace, folder: Path) -> gradio.Blocks:
    """The page; the default weights are loaded first, so that a bad checkpoint fails here, before
    anything is served."""
    # Gradio reads these when it is imported: its cache is the private folder (results written there
    # are served without a copy), nothing is reported home.
    os.environ["GRADIO_TEMP_DIR"] = str(folder)
    os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
    app = _import_app()
    from ..precision import available_precisions
    from ..serve.cache import FileCache
    from ..serve.inference import Budget, MatcherPool

    pool = MatcherPool(args.device)
    matcher = pool.get(args.model, args.checkpoint[0] if args.checkpoint else None, args.precision)
    examples = app.write_examples(folder / "examples")
    settings = app.ServeSettings(
        model=args.model, checkpoints=tuple(args.checkpoint), precision=matcher.precision,
        precisions=tuple(available_precisions(args.device)), budget=Budget(int(args.max_megapixels * 1e6)),
        max_upload_mb=args.max_upload_mb, concurrency=args.concurrency,
        cache=FileCache(folder, int(args.max_cache_mb * 1e6), args.keep_minutes * 60), examples=examples,
    )
    return app.build_app(settings, pool)


def _wait_for_stop() -> None:
    """Block until Ctrl+C or SIGTERM."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    while not stop.wait(1.0):
        pass


def run(args: argparse.Namespace) -> int:
    _check(args)
    with _private_folder() as folder:
        page = _build(args, folder)
        page.queue(default_concurrency_limit=args.concurrency, max_size=args.queue_size)
        try:
            page.launch(server_name=args.host, server_port=args.port, share=False, prevent_thread_lock=True,
                        quiet=True, max_file_size=int(args.max_upload_mb * 1e6), run_history=False,
                        enable_monitoring=False)
        except OSError:
            raise AcvStereoError(f"cannot listen on {args.host}:{args.port} (in use, or not an address of this "
                                 f"machine): choose another --port or --host") from None
        print(f"acvstereo serve: {page.local_url} (temporary files in {folder}, at most {args.max_cache_mb:g} MB, "
              f"kept up to {args.keep_minutes:g} min, removed at exit; Ctrl+C stops)", flush=True)
        try:
            _wait_for_stop()
        finally:
            page.close()
    return 0
