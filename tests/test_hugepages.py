"""acvstereo asks PyTorch for huge-page-backed tensors when imported first, and respects the user."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from acvstereo.hugepages import THP_VARIABLE, kernel_offers_thp, request_torch_hugepages


def _setting(tmp_path, text):
    path = tmp_path / f"enabled-{len(list(tmp_path.iterdir()))}"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, offered", [
    ("always [madvise] never\n", True), ("[always] madvise never\n", True), ("always madvise [never]\n", False),
])
def test_kernel_setting_is_read(tmp_path, text, offered):
    assert kernel_offers_thp(_setting(tmp_path, text)) is offered


def test_no_kernel_setting_means_no_thp(tmp_path):
    assert kernel_offers_thp(tmp_path / "missing") is False


def test_request_sets_the_variable_only_before_torch_and_when_unset(tmp_path, monkeypatch):
    offered = _setting(tmp_path, "always [madvise] never\n")
    monkeypatch.setenv(THP_VARIABLE, "0")
    assert request_torch_hugepages(offered) is False and os.environ[THP_VARIABLE] == "0"
    monkeypatch.delenv(THP_VARIABLE)
    assert request_torch_hugepages(offered) is False  # torch is imported in this process
    assert THP_VARIABLE not in os.environ
    monkeypatch.delitem(sys.modules, "torch")
    assert request_torch_hugepages(_setting(tmp_path, "always madvise [never]\n")) is False
    assert request_torch_hugepages(offered) is True and os.environ[THP_VARIABLE] == "1"


def _imported_value(environment):
    code = "import acvstereo, os; print(os.environ.get('THP_MEM_ALLOC_ENABLE'))"
    done = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True, check=True)
    return done.stdout.strip()


def test_importing_acvstereo_first_turns_it_on_and_an_opt_out_stays():
    environment = {k: v for k, v in os.environ.items() if k != THP_VARIABLE}
    expected = "1" if kernel_offers_thp() else "None"
    assert _imported_value(environment) == expected
    assert _imported_value({**environment, THP_VARIABLE: "0"}) == "0"
