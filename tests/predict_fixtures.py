"""Fixtures shared by the predictor's tests: a random-weight checkpoint of a real model, one torch thread."""
from __future__ import annotations

import pytest
import torch

import acvstereo
from acvstereo.checkpoint import save_checkpoint

MODEL = "acvnet"  # a real registered model with random weights; tiny inputs keep it fast on CPU
EPOCH = 7


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """On a shared 2-core machine, torch's spinning worker threads make tiny CPU runs ~50x slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """``MODEL`` with seeded random weights, saved with ``save_checkpoint`` (epoch ``EPOCH``)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / f"{MODEL}.ckpt"
    return save_checkpoint(path, acvstereo.create_model(MODEL), epoch=EPOCH)
