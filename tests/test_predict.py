"""StereoMatcher / Prediction: every input type and dtype, any size, scale, batches and bad input."""
from __future__ import annotations

import contextlib

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

import acvstereo
from acvstereo.checkpoint import CheckpointError, save_checkpoint
from acvstereo.errors import AcvStereoError, InputError
from acvstereo.geometry import intrinsics_matrix
from acvstereo.predict import (IMAGENET_MEAN, IMAGENET_STD, Prediction, StereoMatcher, bundled_checkpoint,
                               resized_disparity)

from predict_fixtures import MODEL, checkpoint, one_thread  # noqa: F401  (fixtures)


@pytest.fixture(scope="module")
def matcher(checkpoint):
    return StereoMatcher(MODEL, checkpoint=checkpoint)


class EchoModel(nn.Module):
    """Stand-in network: disparity = the left input's red channel as the network saw it (padded,
    normalised), confidence = 0.25. Checks divisibility and records whether inference mode was on."""

    def __init__(self, multiple: int):
        super().__init__()
        self.multiple = multiple
        self.seen: list[tuple[tuple[int, ...], bool]] = []

    def forward(self, left, right, return_confidence=False):
        assert return_confidence
        assert left.shape[-2] % self.multiple == 0 and left.shape[-1] % self.multiple == 0
        self.seen.append((tuple(left.shape), torch.is_inference_mode_enabled()))
        return [left[:, 0].clone(), torch.full_like(left[:, 0], 0.25)]


@contextlib.contextmanager
def network_replaced(matcher: StereoMatcher, network: nn.Module):
    """``matcher`` running ``network`` instead of its model, for the duration of the block."""
    original, matcher.model = matcher.model, network
    try:
        yield matcher
    finally:
        matcher.model = original


@pytest.fixture()
def echo(matcher):
    with network_replaced(matcher, EchoModel(matcher.input_multiple)) as replaced:
        yield replaced


def normalised_red(rgb01: np.ndarray) -> np.ndarray:
    return (rgb01[..., 0] - IMAGENET_MEAN[0]) / IMAGENET_STD[0]


def random_rgb(height: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


# ----------------------------------------------------------------------------- sizes and padding

@pytest.mark.parametrize("height,width", [(500, 741), (33, 65), (16, 16), (48, 64)])
def test_any_size_is_padded_and_cropped_back_exactly(echo, height, width):
    image = random_rgb(height, width)
    result = echo.predict(image, image)
    assert result.disparity.shape == result.confidence.shape == (height, width)
    assert result.disparity.dtype == np.float32
    np.testing.assert_allclose(result.disparity, normalised_red(image / 255.0), atol=1e-5)
    assert np.all(result.confidence == 0.25)


def test_padding_is_zero_on_top_and_right_after_normalisation(echo):
    image = random_rgb(33, 65)
    echo.predict(image, image)
    (shape, inference_mode), = echo.model.seen
    assert shape == (1, 3, 48, 80) and inference_mode
    captured = {}
    echo.model.register_forward_hook(lambda module, inputs, output: captured.update(left=inputs[0]))
    echo.predict(image, image)
    padded = captured["left"][0]
    assert torch.all(padded[:, :15] == 0) and torch.all(padded[:, :, 65:] == 0)
    assert torch.all(padded[:, 15:, :65] != 0)


# Random noise has no true disparity; what the weights make of it may come near the limit.
@pytest.mark.filterwarnings("ignore::acvstereo.predict.DisparityRangeWarning")
def test_real_model_odd_size_matches_manual_padding(matcher):
    left, right = random_rgb(17, 40, 1), random_rgb(17, 40, 2)  # padded to 32x48
    result = matcher.predict(left, right)
    mean, std = torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1)

    def prepare(image):
        tensor = (torch.from_numpy(image).permute(2, 0, 1).float() / 255.0 - mean) / std
        return nn.functional.pad(tensor, (0, 8, 15, 0))[None]

    with torch.no_grad():
        expected, confidence = matcher.model(prepare(left), prepare(right), return_confidence=True)
    np.testing.assert_allclose(result.disparity, expected[0, 15:, :40].numpy(), atol=1e-4)
    np.testing.assert_allclose(result.confidence, confidence[0, 15:, :40].numpy(), atol=1e-5)
    assert 0.0 <= result.confidence.min() and result.confidence.max() <= 1.0


# ----------------------------------------------------------------------------- input types

def _as_types(image: np.ndarray, tmp_path) -> dict[str, object]:
    path = tmp_path / "image.png"
    Image.fromarray(image).save(path)
    tensor = torch.from_numpy(image).permute(2, 0, 1)
    return {
        "path": path,
        "str path": str(path),
        "PIL RGB": Image.fromarray(image),
        "uint8 HxWx3": image,
        "uint8 HxWx4 (alpha dropped)": np.dstack([image, np.full(image.shape[:2], 7, np.uint8)]),
        "uint16 HxWx3": image.astype(np.uint16) * 257,
        "float32 HxWx3": image.astype(np.float32) / 255.0,
        "float64 HxWx3": image.astype(np.float64) / 255.0,
        "tensor uint8 CHW": tensor,
        "tensor float CHW": tensor.float() / 255.0,
    }


def test_every_colour_input_type_gives_the_same_result(echo, tmp_path):
    image = random_rgb(20, 36)
    expected = normalised_red(image / 255.0)
    for label, value in _as_types(image, tmp_path).items():
        result = echo.predict(value, value)
        assert result.disparity.shape == (20, 36), label
        np.testing.assert_allclose(result.disparity, expected, atol=1e-5, err_msg=label)


def test_palette_and_gray_alpha_pil_images_are_converted_to_rgb(echo):
    indices = np.random.default_rng(0).integers(0, 4, (20, 36), dtype=np.uint8)
    palette = np.array([[10, 20, 30], [200, 100, 0], [0, 255, 0], [90, 90, 250]], np.uint8)
    image = Image.fromarray(indices, mode="P")
    image.putpalette(palette.ravel().tolist())
    expected = normalised_red(palette[indices] / 255.0)
    np.testing.assert_allclose(echo.predict(image, image).disparity, expected, atol=1e-5)
    gray_alpha = Image.fromarray(np.dstack([indices * 60, indices]), mode="LA")
    expected = normalised_red(np.repeat((indices * 60)[..., None], 3, 2) / 255.0)
    np.testing.assert_allclose(echo.predict(gray_alpha, gray_alpha).disparity, expected, atol=1e-5)


def test_grayscale_inputs_are_replicated_to_three_channels(echo, tmp_path):
    gray = random_rgb(20, 36)[..., 0]
    path = tmp_path / "gray.png"
    Image.fromarray(gray).save(path)
    path16 = tmp_path / "gray16.png"
    Image.fromarray(gray.astype(np.uint16) * 257).save(path16)
    expected = normalised_red(np.repeat(gray[..., None], 3, 2) / 255.0)
    sources = [gray, gray.astype(np.uint16) * 257, gray / 255.0, path, path16, Image.fromarray(gray),
               torch.from_numpy(gray), torch.from_numpy(gray)[None]]
    for source in sources:
        np.testing.assert_allclose(echo.predict(source, source).disparity, expected, atol=1e-5)


def test_prediction_image_is_the_left_view(echo):
    left, right = random_rgb(20, 36, 1), random_rgb(20, 36, 2)
    result = echo.predict(left, right)
    np.testing.assert_allclose(result.image, left / 255.0, atol=1e-6)


# ----------------------------------------------------------------------------- batches

def test_batches_of_lists_and_4d_arrays(echo):
    images = [random_rgb(20, 36, seed) for seed in range(3)]
    expected = [normalised_red(image / 255.0) for image in images]
    tensor = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2)
    for batch in (images, tuple(images), np.stack(images), tensor):
        results = echo.predict(batch, batch, batch_size=2)
        assert isinstance(results, list) and len(results) == 3
        for result, want in zip(results, expected):
            np.testing.assert_allclose(result.disparity, want, atol=1e-5)
    assert [shape[0] for shape, _ in echo.model.seen[-2:]] == [2, 1]


def test_batch_of_mixed_sizes_keeps_the_order(echo):
    images = [random_rgb(20, 36, 1), random_rgb(33, 17, 2), random_rgb(20, 36, 3)]
    results = echo.predict(images, images)
    for result, image in zip(results, images):
        np.testing.assert_allclose(result.disparity, normalised_red(image / 255.0), atol=1e-5)


def test_real_model_batch_equals_single_pairs(matcher):
    lefts = [random_rgb(32, 48, seed) for seed in (1, 2)]
    rights = [np.roll(image, -2, axis=1) for image in lefts]
    batch = matcher.predict(lefts, rights)
    for index in range(2):
        single = matcher.predict(lefts[index], rights[index])
        np.testing.assert_allclose(batch[index].disparity, single.disparity, atol=1e-3)


# ----------------------------------------------------------------------------- scale

def test_scale_resizes_and_rescales_the_disparity(echo):
    image = np.full((40, 64, 3), 200, np.uint8)
    result = echo.predict(image, image, scale=0.5)
    (shape, _), = echo.model.seen
    assert shape == (1, 3, 32, 32)  # 20x32 padded to the multiple
    assert result.disparity.shape == (40, 64)
    np.testing.assert_allclose(result.disparity, normalised_red(image / 255.0) * 2.0, atol=1e-4)


def test_real_model_scale_keeps_input_size(matcher):
    image = random_rgb(40, 72)
    result = matcher.predict(image, np.roll(image, -4, axis=1), scale=0.8)
    assert result.disparity.shape == result.confidence.shape == (40, 72)
    assert np.isfinite(result.disparity).all()


# ----------------------------------------------------------------------------- errors

@pytest.mark.parametrize("left,right,message", [
    (np.full((20, 36, 3), np.nan, np.float32), None, "NaN"),
    (np.zeros((20, 36, 3), np.int32), None, "dtype int32"),
    (np.zeros((20, 36, 3), bool), None, "dtype bool"),
    (np.zeros((20, 36, 2), np.uint8), None, "H×W×3"),
    (np.full((20, 36, 3), 2.0, np.float32), None, r"\[0, 1\]"),
    (np.zeros((20, 36, 3), np.uint8), np.zeros((20, 37, 3), np.uint8), "differ in size"),
    (np.zeros((1, 1, 3), np.uint8), None, "too small"),
    (np.zeros((8, 200, 3), np.uint8), None, "at least 16 px"),
    (12, None, "got int"),
    ([np.zeros((20, 36), np.uint8)], np.zeros((20, 36), np.uint8), "not one of each"),
    ([np.zeros((20, 36), np.uint8)] * 2, [np.zeros((20, 36), np.uint8)], "equally long"),
    ([], [], "non-empty"),
])
def test_bad_input_raises_one_line_input_error(echo, left, right, message):
    with pytest.raises(InputError, match=message) as info:
        echo.predict(left, left if right is None else right)
    assert "\n" not in str(info.value)
    assert echo.model.seen == []  # rejected before the network runs


def test_missing_and_corrupt_files(echo, tmp_path):
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    for path, message in ((tmp_path / "missing.png", "not found"), (corrupt, "cannot decode")):
        with pytest.raises(InputError, match=message):
            echo.predict(path, path)


@pytest.mark.parametrize("scale", [0, -1.0, float("nan"), float("inf"), "abc"])
def test_bad_scale(echo, scale):
    image = np.zeros((20, 36, 3), np.uint8)
    with pytest.raises(InputError, match="scale"):
        echo.predict(image, image, scale=scale)


def test_unknown_model_name():
    with pytest.raises(ValueError, match="unknown model 'acvnet_huge'"):
        StereoMatcher("acvnet_huge", checkpoint="whatever.ckpt")


def test_checkpoint_of_another_architecture_fails_early(tmp_path):
    other = save_checkpoint(tmp_path / "small.ckpt", acvstereo.create_model("acvnet_small"))
    with pytest.raises(CheckpointError, match="it is a 'acvnet_small' checkpoint"):
        StereoMatcher(MODEL, checkpoint=other)


def test_missing_bundled_weights_say_a_checkpoint_is_required():
    assert not bundled_checkpoint(MODEL).exists()
    with pytest.raises(CheckpointError, match=rf"a checkpoint is required: no weights are bundled for '{MODEL}' "
                                              r"\(bundled: fast_acvnet\)"):
        StereoMatcher(MODEL)


def test_bundled_checkpoint_location():
    path = bundled_checkpoint("fast_acvnet_plus")
    assert path.name == "fast_acvnet_plus.safetensors"
    assert path.parent.name == "weights" and path.parent.parent == type(path)(acvstereo.__file__).parent


@pytest.mark.parametrize("kwargs,message", [
    ({"precision": "int8"}, "precision must be one of"),
    ({"device": "gpu0"}, "unknown device"),
])
def test_bad_matcher_options(checkpoint, kwargs, message):
    with pytest.raises(InputError, match=message):
        StereoMatcher(MODEL, checkpoint=checkpoint, **kwargs)


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA present")
def test_cuda_requested_without_cuda(checkpoint):
    with pytest.raises(InputError, match="CUDA is not available"):
        StereoMatcher(MODEL, checkpoint=checkpoint, device="cuda")


def test_reduced_precision_runs_under_autocast(checkpoint):
    matcher = StereoMatcher(MODEL, checkpoint=checkpoint, precision="bf16")
    matcher.model = EchoModel(matcher.input_multiple)
    image = random_rgb(16, 16)
    result = matcher.predict(image, image)
    assert result.disparity.dtype == np.float32
    # bfloat16 keeps ~3 significant digits of the echoed input
    np.testing.assert_allclose(result.disparity, normalised_red(image / 255.0), atol=2e-2)


def test_fp32_fast_stays_within_1px_of_the_exact_path_with_the_bundled_weights():
    from acvstereo.data.synthetic import SyntheticStereo

    left, right, _, _ = SyntheticStereo(1, size=(64, 128), seed=3, max_disp=32)[0]
    left, right = (image.permute(1, 2, 0).numpy() for image in (left, right))
    exact = StereoMatcher().predict(left, right).disparity
    fast_matcher = StereoMatcher(precision="fp32-fast")
    assert fast_matcher.precision == "fp32-fast"
    fast = fast_matcher.predict(left, right).disparity
    assert fast.shape == exact.shape and np.mean(np.abs(fast - exact) <= 1.0) >= 0.99


# ----------------------------------------------------------------------------- Prediction helpers

def test_prediction_helpers_use_geometry():
    disparity = np.array([[2.0, 4.0], [0.0, 8.0]], np.float32)
    image = np.array([[[1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 1, 1]]], np.float32)
    result = Prediction(disparity, np.ones_like(disparity), image)
    np.testing.assert_allclose(result.depth(100.0, 0.5), [[25.0, 12.5], [0.0, 6.25]])
    K = intrinsics_matrix(100.0, 0.5, 0.5)
    points = result.point_cloud(K, 0.5)
    assert points.shape == (3, 6)  # the zero disparity is dropped
    np.testing.assert_allclose(points[0], [-0.125, -0.125, 25.0, 255, 0, 0], atol=1e-5)
    assert result.point_cloud(K, 0.5, colors=False).shape == (3, 3)
    colours = result.colorize()
    assert colours.shape == (2, 2, 3) and colours.dtype == np.uint8 and np.all(colours[1, 0] == 0)
    np.testing.assert_allclose(result.default_intrinsics(100.0), K)


# ----------------------------------------------------------------------------- reference parity

def test_released_checkpoint_through_the_api_matches_the_reference(reference_dir):
    from conftest import assert_parity

    model = "fast_acvnet_plus"
    case = torch.load(reference_dir / "fixtures" / f"{model}_cases.pt", weights_only=True)["cases"]["real_160x288"]
    matcher = StereoMatcher(model, checkpoint=reference_dir / "fixtures" / f"{model}.ckpt")
    mean, std = torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1)
    left, right = (case[side][0] * std + mean for side in ("left", "right"))  # back to [0, 1] RGB
    result = matcher.predict(left, right)
    assert_parity([torch.from_numpy(result.disparity)[None]], case["eval_out"], f"{model} via StereoMatcher")


class NaNModel(EchoModel):
    def forward(self, left, right, return_confidence=False):
        disparity, confidence = super().forward(left, right, return_confidence)
        return [disparity * float("nan"), confidence]


def test_non_finite_network_output_is_a_clear_error(matcher):
    image = random_rgb(16, 16)
    with network_replaced(matcher, NaNModel(matcher.input_multiple)):
        with pytest.raises(AcvStereoError, match="produced non-finite disparities"):
            matcher.predict(image, image)


def test_resized_disparity_rescales_values_to_the_new_width():
    plane = torch.arange(8.0).repeat(2, 3, 1)  # [2, 3, 8]: disparity equal to the column
    doubled = resized_disparity(plane, (6, 16))
    assert doubled.shape == (2, 6, 16)
    # Bilinear between the columns' centres, values in the new width's pixels (x2).
    assert torch.allclose(doubled[0, 0, 1:-1], (torch.arange(1, 15) - 0.5) / 2 * 2)
    assert resized_disparity(plane, (3, 8)) is plane

