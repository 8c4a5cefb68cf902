"""Precision paths: fp32/bf16 resolution and fallback, fp32 islands under autocast, channels-last-3d
preparation, and the bf16 path on the real fixture crops (runs, deterministic, close to fp32)."""
from __future__ import annotations

import copy
import os

import pytest
import torch
from torch import nn

from acvstereo import create_model
from acvstereo import precision as precision_module
from acvstereo.precision import (autocast, cpu_supports_bf16, describe_hardware, full_precision, prepare_model,
                                 resolve_precision)


def test_fp32_and_cuda_precisions_resolve_unchanged():
    assert resolve_precision("fp32") == "fp32"
    assert resolve_precision("fp32-fast") == "fp32-fast"
    assert resolve_precision("bf16", "cuda") == "bf16"
    assert resolve_precision("fp16", "cuda:0") == "fp16"


def test_unknown_precision_is_a_value_error():
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("int8")


def test_bf16_without_hardware_support_falls_back_with_one_warning(monkeypatch):
    monkeypatch.setattr(precision_module, "cpu_supports_bf16", lambda: False)
    with pytest.warns(RuntimeWarning, match="running fp32-fast") as caught:
        assert resolve_precision("bf16", "cpu") == "fp32-fast"
    assert len(caught) == 1 and "\n" not in str(caught[0].message)


def test_fp16_on_cpu_falls_back_to_fp32_fast():
    with pytest.warns(RuntimeWarning, match="fp16"):
        assert resolve_precision("fp16", "cpu") == "fp32-fast"


def test_cpu_support_is_read_from_cpuinfo_flags(monkeypatch, tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse avx512f amx_bf16 amx_tile\n")
    assert precision_module._cpuinfo_flags(str(info)) >= {"amx_bf16", "avx512f"}
    assert precision_module._cpuinfo_flags(str(tmp_path / "missing")) == set()
    for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        monkeypatch.setattr(torch.cpu, probe, lambda: False, raising=False)
    monkeypatch.setattr(precision_module, "_cpuinfo_flags", lambda: {"avx512f"})
    assert not cpu_supports_bf16()
    monkeypatch.setattr(precision_module, "_cpuinfo_flags", lambda: {"avx512_bf16"})
    assert cpu_supports_bf16()


def test_autocast_is_a_no_op_for_fp32_and_bf16_for_bf16():
    layer = nn.Linear(4, 4)
    x = torch.randn(2, 4)
    with autocast("fp32"):
        assert layer(x).dtype == torch.float32
    with autocast("bf16"):
        assert layer(x).dtype == torch.bfloat16


def test_full_precision_runs_in_float32_under_autocast():
    seen = []

    @full_precision
    def softmax_of_product(a, b, scale=None):
        seen.append((a.dtype, b.dtype, scale.dtype, torch.is_autocast_enabled("cpu")))
        return torch.softmax(a @ b, dim=-1) * scale

    a, b = torch.randn(3, 3), torch.randn(3, 3)
    scale = torch.tensor(2.0, dtype=torch.bfloat16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = softmax_of_product(a.bfloat16(), b, scale=scale)
    assert out.dtype == torch.float32
    assert seen[-1] == (torch.float32, torch.float32, torch.float32, False)
    plain = softmax_of_product(a, b, scale=scale)  # outside autocast: untouched arguments
    assert seen[-1] == (torch.float32, torch.float32, torch.bfloat16, False)
    assert plain.dtype == torch.float32


@pytest.mark.parametrize("precision", ["fp32-fast", "bf16"])
def test_prepare_model_puts_3d_convs_in_channels_last_for_fast_paths(precision):
    def build():
        torch.manual_seed(0)
        return nn.Sequential(nn.Conv3d(2, 4, 3, padding=1), nn.ConvTranspose3d(4, 2, 2, stride=2))

    volume = torch.randn(1, 2, 4, 6, 6)
    untouched = prepare_model(build(), "fp32")
    assert untouched[0].weight.is_contiguous()
    fast = prepare_model(build(), precision)
    assert fast[0].weight.is_contiguous(memory_format=torch.channels_last_3d)
    assert fast[1].weight.is_contiguous(memory_format=torch.channels_last_3d)
    seen = []
    fast[1].register_forward_pre_hook(lambda module, inputs: seen.append(inputs[0]))
    out = fast(volume)
    assert seen[0].is_contiguous(memory_format=torch.channels_last_3d)
    torch.testing.assert_close(out, untouched(volume), rtol=1e-5, atol=1e-5)


# ------------------------------------------------------------------------ bf16 on real crops
# The fixture weights are random, and such networks are chaotic: an fp32 run whose weights were merely
# rounded to bf16 already moves most pixels by more than 1 px. So the bf16 path is held to the error
# that bf16 rounding itself causes: its end-point error against the fp32 reference may be at most
# twice that of the rounded-weights fp32 run (plus 1 px). A broken path (wrong layout, a softmax in
# bf16 over a flat distribution, mixed-up channels) lands near the disparity spread instead.
def _end_point_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return (a - b).abs().mean().item()


# Without AMX / AVX-512-BF16 autocast emulates bf16: same rounding, but minutes per case on 2 cores,
# so such a CPU checks the cheapest case only.
_NATIVE_BF16_ONLY = pytest.mark.skipif(not cpu_supports_bf16(),
                                       reason="emulated bf16 is slow; one case runs on this CPU")


@pytest.mark.parametrize("name, case_name", [
    pytest.param("fast_acvnet", "real_160x288", marks=_NATIVE_BF16_ONLY),
    ("fast_acvnet_plus", "real_160x288"),
    pytest.param("acvnet", "real_96x208", marks=_NATIVE_BF16_ONLY),
])
def test_bf16_path_is_deterministic_and_close_to_fp32(reference_dir, name, case_name):
    case = torch.load(reference_dir / "fixtures" / f"{name}_cases.pt", weights_only=True)["cases"][case_name]
    checkpoint = str(reference_dir / "fixtures" / f"{name}.ckpt")
    reference = case["eval_out"][0]
    rounded = create_model(name, checkpoint=checkpoint).eval()
    rounded.load_state_dict({k: v.bfloat16().float() if v.is_floating_point() else v
                             for k, v in rounded.state_dict().items()})
    fast = prepare_model(create_model(name, checkpoint=checkpoint).eval(), "bf16")
    with torch.inference_mode():
        rounding_error = _end_point_error(rounded(case["left"], case["right"])[0], reference)
        with autocast("bf16"):
            first = fast(case["left"], case["right"])[0]
            second = fast(case["left"], case["right"])[0]
    assert first.dtype == torch.float32  # the regression ran in fp32
    assert torch.equal(first, second)
    error = _end_point_error(first, reference)
    within = ((first - reference).abs() <= 1.0).float().mean().item()
    print(f"{name}/{case_name}: bf16 within 1 px of fp32 on {within:.2%} of pixels, EPE {error:.2f} px "
          f"(fp32 with bf16-rounded weights: EPE {rounding_error:.2f} px)")
    assert error <= 2 * rounding_error + 1.0


# ------------------------------------------------------------------------ fp32-fast on real crops
# fp32 arithmetic in oneDNN's channels-last kernels: each convolution moves by ~1e-5 relative, which
# flips a few F2I Top-K near-ties (measured: 0.99-1.0 of pixels within 1 px of the reference).
@pytest.mark.parametrize("name, case_name", [
    ("fast_acvnet", "real_160x288"), ("fast_acvnet_plus", "real_160x288"), ("acvnet", "real_96x208"),
])
def test_fp32_fast_path_is_deterministic_and_within_1px_of_the_reference(reference_dir, name, case_name):
    case = torch.load(reference_dir / "fixtures" / f"{name}_cases.pt", weights_only=True)["cases"][case_name]
    checkpoint = str(reference_dir / "fixtures" / f"{name}.ckpt")
    fast = prepare_model(create_model(name, checkpoint=checkpoint).eval(), "fp32-fast")
    with torch.inference_mode():
        first = fast(case["left"], case["right"])[0]
        second = fast(case["left"], case["right"])[0]
    assert torch.equal(first, second)
    within = ((first - case["eval_out"][0]).abs() <= 1.0).float().mean().item()
    print(f"{name}/{case_name}: fp32-fast within 1 px of the reference on {within:.2%} of pixels")
    assert within >= 0.99


def test_strided_depthwise_convs_train_in_fp32_under_cpu_autocast():
    model = nn.Sequential(nn.Conv2d(4, 4, 3, stride=2, padding=1, groups=4), nn.Conv2d(4, 4, 3, padding=1))
    prepare_model(model, "bf16")
    x = torch.randn(1, 4, 8, 8, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        strided = model[0](x)
        with torch.no_grad():
            inference = model[0](x)
    assert strided.dtype == torch.bfloat16 and strided.requires_grad
    expected = torch.nn.functional.conv2d(x, model[0].weight, model[0].bias, 2, 1, 1, 4)
    torch.testing.assert_close(strided.float(), expected, atol=1e-2, rtol=1e-2)  # fp32 math, rounded once
    assert inference.dtype == torch.bfloat16
    strided.float().sum().backward()
    assert x.grad is not None
    copied = copy.deepcopy(model)  # the forward stays bound to its own module
    assert copied[0].forward.__self__ is copied[0]


def test_describe_hardware_names_the_cpu_its_cores_and_native_bf16(monkeypatch, tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t\t: fpu avx2 amx_bf16\n")
    real_field = precision_module._cpuinfo_field
    monkeypatch.setattr(precision_module, "_cpuinfo_field", lambda name, path=None: real_field(name, str(info)))
    text = describe_hardware("cpu")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert text == f"Test CPU 9000, {cores} cores ({torch.backends.cpu.get_cpu_capability()}; AMX)"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2\n")
    assert "no AMX / AVX-512-BF16" in describe_hardware("cpu")
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device: "Test GPU")
    assert describe_hardware("cuda:0") == "Test GPU"
