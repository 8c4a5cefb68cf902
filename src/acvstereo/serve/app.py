"""The Gradio page of ``acvstereo serve``: inputs, outputs and the one event that runs a request.

The event takes the raw upload payloads (``preprocess=False``) so that every file is decoded by
``acvstereo.io`` as the CLI decodes it and every bad input becomes one readable message in the page;
the choices of the drop-downs are checked here for the same reason (an API client can send anything).
"""
from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import gradio as gr
import numpy as np

from ..checkpoint import bundled_models
from ..cli import USER_ERRORS, _one_line
from ..errors import InputError
from ..registry import list_models
from ..visualize import colorize
from .cache import FileCache
from .inference import (DOWNLOAD_SUFFIXES, ENLARGE_LIMIT, VIEW_SUFFIX, Budget, MatcherPool, MatchRequest,
                        MatchResult, run_request)

__all__ = ["ServeSettings", "build_app", "write_examples", "BUNDLED", "API_NAME"]

BUNDLED = "bundled weights"
API_NAME = "match"
_CHECKPOINT_TYPES = [".ckpt", ".pth", ".pt", ".tar", ".safetensors"]
_PANEL_HEIGHT = 260
# An upload as the event receives it unprocessed: Gradio's FileData payload, or None.
Upload = dict | None


@dataclass(frozen=True)
class ServeSettings:
    """What the page offers: the default model, checkpoints given on the command line (besides the
    bundled weights), the default and the available precisions, the size limits, how many requests
    run at once, the folder of uploads and results and the examples (label -> left, right, ground
    truth, calibration)."""

    model: str
    checkpoints: tuple[str, ...]
    precision: str
    precisions: tuple[str, ...]
    budget: Budget
    max_upload_mb: float
    concurrency: int
    cache: FileCache
    examples: Mapping[str, tuple[str, str, str, str]] = field(default_factory=dict)


def _path(payload: Upload) -> str | None:
    """The server path of an upload payload (None when nothing was uploaded)."""
    return payload.get("path") if payload else None


def _choice(value: Any, allowed: tuple[str, ...] | list[str], what: str) -> str:
    if value not in allowed:
        raise InputError(f"unknown {what} {value!r}: choose one of {', '.join(allowed)}")
    return value


def colorbar_html(low: float, high: float, stops: int = 11) -> str:
    """A colour bar of the disparity picture's map over ``[low, high]`` px, with its range."""
    rgb = colorize(np.linspace(low, high, stops, dtype=np.float32)[None], low, high)[0]
    gradient = ", ".join(f"rgb({r},{g},{b}) {100 * i / (stops - 1):.0f}%" for i, (r, g, b) in enumerate(rgb))
    return (f'<div id="colorbar-range" data-vmin="{low:.4f}" data-vmax="{high:.4f}">'
            f'<div style="height:14px;border-radius:3px;background:linear-gradient(to right, {gradient})"></div>'
            f'<div style="display:flex;justify-content:space-between;font-size:0.9em">'
            f'<span>{low:.1f} px</span><span>disparity, min to 99th percentile</span><span>{high:.1f} px</span>'
            f'</div></div>')


def summary_markdown(request: MatchRequest, result: MatchResult, device: str) -> str:
    """The result in words: size, time, weights, precision, scale, camera and scores."""
    height, width = result.prediction.disparity.shape
    weights = Path(request.checkpoint).name if request.checkpoint else BUNDLED
    lines = [f"**{width}×{height} px matched in {result.seconds:.2f} s** — {request.model} "
             f"({html.escape(weights)}), {request.precision}, {device}"]
    if result.scale_note:
        lines.append(result.scale_note)
    if result.scores is not None:
        lines.append(f"against the ground truth: **EPE {result.scores.epe:.2f} px, bad-2 {result.scores.bad2:.2f} %**")
    lines.append(result.camera_note)
    return "\n\n".join(lines)


def _results(request: MatchRequest, result: MatchResult, device: str) -> tuple:
    """The values of the output components (see ``_outputs``)."""
    files = result.files
    return (str(files["_color.png"]), colorbar_html(*result.value_range), str(files["_confidence.png"]),
            str(result.error_map) if result.error_map else None, str(files[VIEW_SUFFIX]),
            [str(files[suffix]) for suffix in DOWNLOAD_SUFFIXES], summary_markdown(request, result, device))


def _match_event(settings: ServeSettings, pool: MatcherPool):
    """The event function. Its parameters are the page's inputs (raw: uploads are payload dicts) and
    the API's, with defaults, so that an API client passes only what it needs."""

    def match(left: Upload = None, right: Upload = None, split: bool = False, model: str = settings.model,
              checkpoint: str = BUNDLED, checkpoint_file: Upload = None, precision: str = settings.precision,
              downscale: bool = False, ground_truth: Upload = None, calib: Upload = None,
              focal: float | None = None, baseline: float | None = None, enlarge: bool = False) -> tuple:
        try:
            checkpoint = _choice(checkpoint, (BUNDLED, *settings.checkpoints), "checkpoint")
            request = MatchRequest(
                left=_path(left), right=_path(right), side_by_side=bool(split),
                model=_choice(model, list_models(), "model"),
                checkpoint=_path(checkpoint_file) or (None if checkpoint == BUNDLED else checkpoint),
                precision=_choice(precision, settings.precisions, "precision"), downscale=bool(downscale),
                enlarge=bool(enlarge),
                ground_truth=_path(ground_truth), calib=_path(calib), focal=focal, baseline=baseline,
            )
            uploads = (request.left, request.right, request.checkpoint, request.ground_truth, request.calib)
            with settings.cache.request(uploads) as folder:
                result = run_request(request, pool, settings.budget, folder)
        except USER_ERRORS as exc:
            raise gr.Error(html.escape(_one_line(exc), quote=False), duration=None, print_exception=False) from None
        return _results(request, result, pool.device)

    return match


def _intro(settings: ServeSettings) -> str:
    return (
        "# acvstereo — stereo matching\n"
        "Give a rectified left and right image (or one side-by-side image with *split*) and press **Match**. "
        "Grayscale, 16-bit and RGBA images are accepted. Optional: a ground-truth disparity (PFM, KITTI PNG "
        "or npy) for an error map and EPE / bad-2, and a camera (calibration file, or focal and baseline) "
        "for a metric point cloud.\n\n"
        f"**Limits:** {settings.budget.describe()}; uploads up to {settings.max_upload_mb:g} MB each. "
        f"Requests are queued; {settings.concurrency} run{'s' if settings.concurrency == 1 else ''} at a time."
    )


def _image(label: str, elem_id: str, **kwargs: Any) -> gr.Image:
    return gr.Image(label=label, type="filepath", image_mode=None, height=_PANEL_HEIGHT, elem_id=elem_id, **kwargs)


def _inputs(settings: ServeSettings) -> dict[str, gr.components.Component]:
    """The input components by the event function's parameter names."""
    with gr.Row():
        left = _image("left image", "left", sources=["upload", "clipboard"])
        right = _image("right image", "right", sources=["upload", "clipboard"])
    split = gr.Checkbox(label="split: the left image is a side-by-side pair (left view on the left)",
                        elem_id="split")
    with gr.Accordion("model", open=False):
        with gr.Row():
            model = gr.Dropdown(list_models(), value=settings.model, label="model",
                                info=f"bundled weights: {', '.join(bundled_models()) or 'none'}", elem_id="model")
            checkpoint = gr.Dropdown([BUNDLED, *settings.checkpoints], value=(settings.checkpoints or (BUNDLED,))[0],
                                     label="checkpoint", elem_id="checkpoint")
            precision = gr.Dropdown(list(settings.precisions), value=settings.precision, label="precision",
                                    info="fp32 is exact; the others are the fast paths this machine has",
                                    elem_id="precision")
        checkpoint_file = gr.File(label="or upload a checkpoint (of the model above)", file_types=_CHECKPOINT_TYPES,
                                  elem_id="checkpoint-file")
        downscale = gr.Checkbox(label="downscale pairs above the size limit instead of refusing them",
                                elem_id="downscale")
        enlarge = gr.Checkbox(label=f"enlarge small pairs before matching (up to {ENLARGE_LIMIT:g}×, within the "
                                    f"size limit): finer detail, up to {ENLARGE_LIMIT ** 2:g}× the time",
                              elem_id="enlarge")
    with gr.Accordion("ground truth and camera (optional)", open=False):
        with gr.Row():
            ground_truth = gr.File(label="ground-truth disparity", file_types=[".pfm", ".png", ".npy"],
                                   elem_id="ground-truth")
            calib = gr.File(label="calibration file (Middlebury calib.txt or KITTI)", file_types=[".txt"],
                            elem_id="calib")
        with gr.Row():
            focal = gr.Number(label="focal length in px (--focal)", value=None, elem_id="focal")
            baseline = gr.Number(label="baseline, in the unit wanted for depth (--baseline)", value=None,
                                 elem_id="baseline")
    return {"left": left, "right": right, "split": split, "model": model, "checkpoint": checkpoint,
            "checkpoint_file": checkpoint_file, "precision": precision, "downscale": downscale,
            "ground_truth": ground_truth, "calib": calib, "focal": focal, "baseline": baseline, "enlarge": enlarge}


def _outputs() -> list[gr.components.Component]:
    """The output components, in the event's return order."""
    summary = gr.Markdown(elem_id="summary")
    with gr.Row():
        with gr.Column():
            disparity = _image("disparity (black: invalid)", "disparity", interactive=False)
            colorbar = gr.HTML(elem_id="colorbar")
        confidence = _image("confidence (white: sure)", "confidence", interactive=False)
    with gr.Row():
        error = _image("error vs ground truth (blue: small, red: large)", "error", interactive=False)
        # Seen from the camera's side: the viewer turns the cloud's z axis around.
        cloud = gr.Model3D(label="point cloud", interactive=False, height=_PANEL_HEIGHT, camera_position=(90, 90, None),
                           elem_id="cloud")
    downloads = gr.File(label="downloads: disparity PFM, KITTI 16-bit PNG, point cloud PLY", file_count="multiple",
                        interactive=False, elem_id="downloads")
    return [disparity, colorbar, confidence, error, cloud, downloads, summary]


def write_examples(folder: Path) -> dict[str, tuple[str, str, str, str]]:
    """The page's example: the bundled Motorcycle pair, its ground truth (PFM) and calib.txt."""
    from ..demo import MOTORCYCLE_CALIB, load_motorcycle
    from ..io import write_pfm, write_png_rgb

    folder.mkdir(parents=True, exist_ok=True)
    left, right, truth = load_motorcycle()
    paths = tuple(folder / name for name in ("motorcycle_left.png", "motorcycle_right.png",
                                             "motorcycle_disparity.pfm", "motorcycle_calib.txt"))
    write_png_rgb(paths[0], left)
    write_png_rgb(paths[1], right)
    write_pfm(paths[2], truth)
    paths[3].write_text(MOTORCYCLE_CALIB)
    return {"Middlebury 2014 Motorcycle, with ground truth and calibration": tuple(str(path) for path in paths)}


def build_app(settings: ServeSettings, pool: MatcherPool) -> gr.Blocks:
    """The page; ``pool`` holds the loaded models shared by all requests."""
    # Gradio drops its files past the retention time even while no request comes (checked every ten
    # minutes at most); the cache trims itself, size cap included, after every request.
    keep = max(1, round(settings.cache.keep_seconds))
    with gr.Blocks(title="acvstereo", analytics_enabled=False, delete_cache=(min(600, keep), keep)) as app:
        gr.Markdown(_intro(settings))
        with gr.Row():
            with gr.Column():
                inputs = _inputs(settings)
                button = gr.Button("Match", variant="primary", elem_id="match")
                if settings.examples:
                    gr.Examples([list(row) for row in settings.examples.values()],
                                inputs=[inputs[name] for name in ("left", "right", "ground_truth", "calib")],
                                label="examples", example_labels=list(settings.examples))
            with gr.Column():
                outputs = _outputs()
        button.click(_match_event(settings, pool), inputs_kwargs=inputs, outputs=outputs, api_name=API_NAME,
                     preprocess=False)
    return app
