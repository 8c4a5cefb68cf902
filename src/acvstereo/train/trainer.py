"""The training loop: staged schedules, Adam with epoch milestones, AMP, clipping, DDP, an optional
moving average of the weights, resumable.

Stages run in order; each builds the model in its mode (attention only, frozen attention, complete)
and starts from the previous stage's weights, loading the keys that match (as the released scripts'
non-strict ``--loadckpt`` does). A checkpoint holds the model (``{'model': state_dict}``, what the
registry loads; with ``ema_decay`` the averaged weights, which validation measures, and the raw
ones under ``train_weights``), the optimiser, the AMP scaler, the position (stage, epoch, batch, step), the RNG
states and the config; data order and augmentation are functions of (seed, stage, epoch, index), so
a resumed run continues the uninterrupted run's curve exactly.
"""
from __future__ import annotations

import contextlib
import functools
import itertools
import math
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import torch
import yaml
from torch import nn
from torch.utils.data import DataLoader, Dataset

from .. import metrics
from ..checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint
from ..errors import InputError
from ..heap import retain_freed_memory
from ..precision import describe_hardware, prepare_model, training_precision
from ..registry import create_model
from .averaging import TRAIN_WEIGHTS, WeightAverage, build_weight_average
from .checks import validate_config
from .config import StageConfig, TrainConfig, config_to_dict, init_checkpoint_path
from .data import SeededSamples, build_training_set, worker_error_message
from ..distributed import (
    DistributedContext,
    all_reduce_sum,
    barrier,
    init_distributed,
    shutdown_distributed,
)
from .distributed import ResumableDistributedSampler, unwrap_model, wrap_model
from .freezing import freeze_parameters, set_training_modes
from .lineage import describe_training_data
from .losses import default_loss_weights, multi_output_loss
from .observe import DataWait, RunLog, format_epoch_summary
from .progress import BEST, LAST, Progress, find_resume_checkpoint
from .rng import capture_rng, restore_rng, seed_everything
from .schedule import lr_at_epoch, lr_at_step
from .validation import RunValidation

__all__ = ["Trainer", "run_training"]

AMP_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def _load_matching(model: nn.Module, state: dict[str, torch.Tensor]) -> None:
    own = model.state_dict()
    model.load_state_dict({k: v for k, v in state.items() if k in own and own[k].shape == v.shape},
                          strict=False)


def _main_output(outputs: Sequence[torch.Tensor], gt: torch.Tensor, weights: Sequence[float]) -> int:
    """Index of the final prediction: the full-resolution output with the largest loss weight."""
    return max(range(len(outputs)), key=lambda i: (outputs[i].shape[-2:] == gt.shape[-2:], weights[i]))


class Trainer:
    """Runs a :class:`TrainConfig` into ``out_dir``; ``train_set``/``val_set`` replace the configured
    datasets (any Dataset of ``(left, right, disparity, ...)`` samples)."""

    def __init__(self, config: TrainConfig, out_dir: str | Path, context: DistributedContext,
                 *, train_set: Dataset | None = None, val_set: Dataset | None = None) -> None:
        self.config = config
        self.out_dir = Path(out_dir)
        self.context = context
        self.device = context.device
        if config.batch_size % context.world_size:
            raise ValueError(f"batch_size {config.batch_size} is not divisible by the "
                             f"{context.world_size} processes")
        self.rank_batch = config.batch_size // context.world_size
        self.amp, self.channels_last, self.precision_note = training_precision(config.amp, self.device)
        if self.device.type == "cpu":  # every step reallocates the same tensors (acvstereo.heap)
            retain_freed_memory()
        dataset = train_set if train_set is not None else build_training_set(config.train_data, config.seed)
        self.train_set = SeededSamples(dataset, config.seed)
        if len(self.train_set) < config.batch_size:
            raise ValueError(f"the training set has {len(self.train_set)} samples, fewer than one "
                             f"batch of {config.batch_size}")
        self.sampler = ResumableDistributedSampler(
            self.train_set, num_replicas=context.world_size, rank=context.rank, shuffle=True,
            seed=config.seed)
        self.loader = DataLoader(self.train_set, batch_size=self.rank_batch, sampler=self.sampler,
                                 num_workers=config.num_workers, drop_last=True,
                                 pin_memory=self.device.type == "cuda",
                                 worker_init_fn=_yield_to_the_step if self.device.type == "cpu" else None)
        self.validation = RunValidation(config, context, self._autocast, val_set)
        self.progress = Progress()
        self.resume_path: Path | None = None
        self.resume_state: dict[str, Any] | None = None
        self.carried_state: dict[str, torch.Tensor] | None = None
        self.log = RunLog(self.out_dir, enabled=False)  # replaced by the run's log in fit()
        self.average: WeightAverage | None = None  # the current stage's, with ema_decay
        self.last_validation: dict[str, dict[str, float]] = {}

    # ------------------------------------------------------------------ public

    def fit(self, resume: Path | None = None) -> dict[str, Any]:
        """Train every remaining stage; return the final progress and last validation metrics."""
        self._start(resume)
        last_val: dict[str, float] = {}
        try:
            for stage_index in range(self.progress.stage, len(self.config.stages)):
                last_val = self._run_stage(stage_index) or last_val
        finally:
            self.log.close()
        return {"progress": asdict(self.progress), "val": last_val, "val_all": self.last_validation}

    def epoch_batches(self) -> int:
        """Batches per epoch: the whole (per-process) sampler share, capped by ``steps_per_epoch``."""
        full = self.sampler.num_samples // self.rank_batch
        cap = self.config.steps_per_epoch
        return full if cap is None else min(full, cap)

    # ------------------------------------------------------------------ set-up

    def _start(self, resume: Path | None) -> None:
        if resume is None:
            self._check_fresh_out_dir()
            seed_everything(self.config.seed)
        else:
            self._restore(resume)
        if self.context.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "config.yaml").write_text(yaml.safe_dump(config_to_dict(self.config),
                                                                     sort_keys=False))
        barrier(self.context)
        purge = self.progress.global_step if resume is not None else None
        self.log = RunLog(self.out_dir, self.context.is_main, purge_step=purge)
        # Every (re)start says where it ran: a run resumed on other machines is several segments
        # (acvstereo.train.lineage), and weights exported from it describe each one.
        self.log.record({"event": "start", "step": self.progress.global_step,
                         "hardware": describe_hardware(self.device), "precision": self.precision_note,
                         "world_size": self.context.world_size,
                         "data": describe_training_data([asdict(entry) for entry in self.config.train_data])})
        self.log.line(f"training precision: {self.precision_note}")

    def _check_fresh_out_dir(self) -> None:
        taken = [name for name in (LAST, "config.yaml") if (self.out_dir / name).exists()]
        if taken:
            raise FileExistsError(f"{self.out_dir} already holds a training run ({taken[0]}); "
                                  f"continue it with --resume auto or choose another --out")

    def _restore(self, path: Path) -> None:
        state = read_checkpoint(path)
        if "progress" not in state:
            raise CheckpointError(f"{path} is not a training checkpoint (no 'progress'); use it as "
                                  f"init_checkpoint instead")
        self.progress = Progress.from_state(state["progress"])
        saved_world = int(state.get("world_size", 1))
        if self.progress.batch and saved_world != self.context.world_size:
            raise ValueError(f"{path} was saved mid-epoch by {saved_world} processes; resume it with "
                             f"the same number (not {self.context.world_size})")
        self.resume_path, self.resume_state = path, state
        restore_rng(state["rng"])

    def _build_model(self, stage_index: int) -> tuple[nn.Module, bool]:
        """The stage's model with its starting weights; True if they continue that same stage."""
        stage = self.config.stages[stage_index]
        model = create_model(self.config.model, max_disp=self.config.max_disp,
                             attention_only=stage.attention_only, freeze_attention=stage.freeze_attention,
                             **self.config.model_options).to(self.device)
        if self.channels_last:
            prepare_model(model, "bf16")
        resuming = self.resume_state is not None and self.progress.weights_stage >= 0
        same_stage = resuming and self.progress.weights_stage == stage_index
        if same_stage and TRAIN_WEIGHTS in self.resume_state:
            model.load_state_dict(self.resume_state[TRAIN_WEIGHTS])
        elif resuming:
            load_checkpoint(model, self.resume_path, strict=same_stage)
        elif self.carried_state is not None:
            _load_matching(model, self.carried_state)
        elif self.config.init_checkpoint:
            load_checkpoint(model, init_checkpoint_path(self.config), strict=False)
        freeze_parameters(model, self.config.frozen_modules)
        return model, same_stage

    # ------------------------------------------------------------------ stages and epochs

    def _run_stage(self, stage_index: int) -> dict[str, float]:
        config, stage = self.config, self.config.stages[stage_index]
        model, same_stage = self._build_model(stage_index)
        train_model = wrap_model(model, self.context, sync_bn=config.sync_bn)
        optimizer, scaler = self._optimizer(train_model, stage)
        self.average = build_weight_average(model, config.ema_decay,
                                            self.resume_state if same_stage else None)
        if same_stage:
            optimizer.load_state_dict(self.resume_state["optimizer"])
            scaler.load_state_dict(self.resume_state["scaler"])
        else:
            self.progress.best_score = math.inf  # best.ckpt tracks the best of the current stage
        self.resume_state = None
        self.progress.weights_stage = stage_index
        weights = self._loss_weights(stage, model)
        val: dict[str, float] = {}
        for epoch in range(self.progress.epoch, stage.epochs):
            started = time.time()
            train_stats = self._train_epoch(stage_index, epoch, train_model, optimizer, scaler, weights)
            self.log.scalars("train_epoch", {"data_wait": train_stats["data_wait"]}, self.progress.global_step)
            self.progress.epoch, self.progress.batch = epoch + 1, 0
            every_val = self._maybe_validate(self._validated_model(train_model), epoch, stage.epochs)
            self.last_validation = every_val or self.last_validation
            val = every_val.get("val", {})
            last_epoch = epoch + 1 == stage.epochs
            score = self.validation.score(every_val, self.log, self.progress.global_step)
            self._epoch_checkpoints(train_model, optimizer, scaler, score, epoch, last_epoch)
            self.log.line(format_epoch_summary(stage.name, epoch + 1, stage.epochs,
                                               self.progress.global_step, train_stats, val,
                                               lr_at_epoch(stage, epoch), time.time() - started,
                                               others={k: v for k, v in every_val.items() if k != "val"}))
        # The next stage starts from what this one validated (its averaged weights, with ema_decay).
        self.carried_state = {k: v.detach().clone() for k, v in self._validated_model(train_model).state_dict().items()}
        return val

    def _validated_model(self, train_model: nn.Module) -> nn.Module:
        """The weights that validation measures and checkpoints hold as ``model``."""
        return self.average.module if self.average is not None else unwrap_model(train_model)

    def _optimizer(self, train_model: nn.Module, stage: StageConfig) -> tuple[torch.optim.Optimizer,
                                                                          torch.amp.GradScaler]:
        # One fused kernel for all parameters instead of a loop of small ops per parameter
        # (Fast-ACVNet on a 2-core Sapphire Rapids: 19 -> 4.5 ms a step); the same update to rounding.
        optimizer = torch.optim.Adam(train_model.parameters(), lr=stage.lr, betas=(0.9, 0.999),
                                     fused=self.device.type in ("cpu", "cuda"))
        return optimizer, torch.amp.GradScaler(self.device.type, enabled=self.amp == "fp16")

    def _loss_weights(self, stage: StageConfig, model: nn.Module) -> list[float]:
        return stage.loss_weights or list(default_loss_weights(self.config.model, model, stage.attention_only,
                                                               stage.freeze_attention))

    def time_loaded_steps(self, repeats: int, warmup: int = 1) -> tuple[list[float], float, float]:
        """Seconds of each of ``repeats`` training steps of the first stage on batches from the
        training loader (as :meth:`_train_epoch` runs them), after ``warmup`` untimed steps; the
        fraction of the timed wall time spent waiting for the loader; and that wall time per step."""
        step = self.timing_step()
        batches, times = self._batches(), []
        for _ in range(warmup):
            step(*next(batches))
        wait = DataWait()
        started = time.perf_counter()
        for left, right, gt in itertools.islice(wait.timed(batches), repeats):
            step_started = time.perf_counter()
            step(left, right, gt)
            times.append(time.perf_counter() - step_started)
        return times, wait.fraction(), (time.perf_counter() - started) / repeats

    def timing_step(self) -> Callable[[torch.Tensor, torch.Tensor, torch.Tensor], Any]:
        """One full training step (forward, loss, backward, clipping, optimiser step) of a fresh
        first-stage model and optimiser (from epoch 0), called as ``step(left, right, gt)``: what
        ``acvstereo benchmark --train`` times."""
        stage = self.config.stages[0]
        model, _ = self._build_model(0)
        train_model = wrap_model(model, self.context, sync_bn=self.config.sync_bn)
        set_training_modes(train_model, self.config)
        optimizer, scaler = self._optimizer(train_model, stage)
        weights = self._loss_weights(stage, model)
        self.train_set.set_epoch(0, 0)
        self.sampler.set_position(0, 0)
        return functools.partial(self._step, train_model, optimizer, scaler, weights)

    def _train_epoch(self, stage_index: int, epoch: int, train_model: nn.Module,
                     optimizer: torch.optim.Optimizer, scaler: torch.amp.GradScaler,
                     weights: Sequence[float]) -> dict[str, float]:
        from tqdm import tqdm

        config, stage = self.config, self.config.stages[stage_index]
        set_training_modes(train_model, config)
        run_epoch = sum(s.epochs for s in config.stages[:stage_index]) + epoch
        self.train_set.set_epoch(stage_index, epoch)
        self.sampler.set_position(run_epoch, self.progress.batch * self.rank_batch)
        total = self.epoch_batches()
        sums = {"loss": 0.0, "epe": 0.0, "n": 0}
        wait = DataWait()
        bar = tqdm(total=total, initial=self.progress.batch, disable=not self.context.is_main,
                   desc=f"{stage.name} {epoch + 1}/{stage.epochs}", dynamic_ncols=True, leave=False)
        for left, right, gt in wait.timed(self._batches()):
            if self.progress.batch >= total:
                break
            stage_step = epoch * total + self.progress.batch
            lr = lr_at_step(stage, epoch, stage_step)
            for group in optimizer.param_groups:
                group["lr"] = lr
            loss, terms, epe = self._step(train_model, optimizer, scaler, weights, left, right, gt)
            if self.average is not None:
                self.average.update(unwrap_model(train_model), step=stage_step + 1)
            self.progress.batch += 1
            self.progress.global_step += 1
            sums["loss"] += loss
            sums["epe"] += epe if not math.isnan(epe) else 0.0
            sums["n"] += 1
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3f}", epe=f"{epe:.2f}")
            self._log_step(loss, terms, epe, lr)
            if config.save_every_steps and self.progress.global_step % config.save_every_steps == 0:
                self._save(LAST, train_model, optimizer, scaler)
        bar.close()
        count = max(sums["n"], 1)
        return {"loss": sums["loss"] / count, "epe": sums["epe"] / count, "data_wait": wait.fraction()}

    def _batches(self) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """The loader's batches; a data error from a worker is raised with its own message only."""
        batches = iter(self.loader)
        while True:
            try:
                batch = next(batches)
            except StopIteration:
                return
            except InputError as exc:
                raise InputError(worker_error_message(exc)) from None
            yield batch

    def _step(self, train_model: nn.Module, optimizer: torch.optim.Optimizer,
              scaler: torch.amp.GradScaler, weights: Sequence[float], left: torch.Tensor,
              right: torch.Tensor, gt: torch.Tensor) -> tuple[float, list[float], float]:
        config = self.config
        left, right, gt = (t.to(self.device, non_blocking=True) for t in (left, right, gt))
        with self._autocast():
            outputs = train_model(left, right)
        outputs = [output.float() for output in outputs]
        loss, terms = multi_output_loss(outputs, gt, weights, config.max_disp)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        if config.grad_clip is not None:
            scaler.unscale_(optimizer)
            nn.utils.clip_grad_norm_(train_model.parameters(), config.grad_clip)
        scaler.step(optimizer)
        scaler.update()
        main = outputs[_main_output(outputs, gt, weights)]
        epe = metrics.epe(main, gt, max_disp=config.max_disp)
        return loss.item(), [term.item() for term in terms], epe

    def _log_step(self, loss: float, terms: list[float], epe: float, lr: float) -> None:
        """Every ``log_every_steps``: the values averaged over the processes, to TensorBoard/jsonl."""
        if self.progress.global_step % self.config.log_every_steps:
            return
        values = torch.tensor([loss, epe, *terms], dtype=torch.float64, device=self.device)
        values = (all_reduce_sum(values, self.context) / self.context.world_size).tolist()
        scalars = {"loss": values[0], "epe": values[1], "lr": lr}
        scalars.update({f"loss_out{i}": term for i, term in enumerate(values[2:])})
        self.log.scalars("train", scalars, self.progress.global_step)

    # ------------------------------------------------------------------ validation

    def _autocast(self) -> contextlib.AbstractContextManager:
        return torch.autocast(self.device.type, dtype=AMP_DTYPES.get(self.amp), enabled=self.amp != "none")

    def _maybe_validate(self, model: nn.Module, epoch: int, epochs: int) -> dict[str, dict[str, float]]:
        return self.validate_all(model) if self.validation.due(epoch, epochs) else {}

    def validate_all(self, model: nn.Module) -> dict[str, dict[str, float]]:
        """:meth:`validate` on every validation set: ``{label: metrics}`` (first label ``val``)."""
        return {label: self.validate(model, dataset, label) for label, dataset in self.validation.sets}

    def validate(self, model: nn.Module, dataset: Dataset | None = None, label: str = "val") -> dict[str, float]:
        """Per-image mean EPE/D1/thresN over a validation set (the first one by default), shared across
        processes and logged under ``label``."""
        dataset = dataset if dataset is not None else self.validation.sets[0][1]
        return self.validation.measure(model, dataset, label, self.log, self.progress.global_step)

    # ------------------------------------------------------------------ checkpoints

    def _epoch_checkpoints(self, train_model: nn.Module, optimizer: torch.optim.Optimizer,
                           scaler: torch.amp.GradScaler, score: float, epoch: int,
                           last_epoch: bool) -> None:
        stage = self.config.stages[self.progress.stage]
        if not math.isnan(score) and score < self.progress.best_score:
            self.progress.best_score = score
            self._save(BEST, train_model, optimizer, scaler)
        every = self.config.keep_every_epochs
        if (every and (epoch + 1) % every == 0) or last_epoch:
            self._save(f"stage{self.progress.stage + 1}_{stage.name}_epoch{epoch + 1:04d}.ckpt",
                       train_model, optimizer, scaler)
        if last_epoch:
            self.progress.stage, self.progress.epoch = self.progress.stage + 1, 0
        self._save(LAST, train_model, optimizer, scaler)

    def _save(self, name: str, train_model: nn.Module, optimizer: torch.optim.Optimizer,
              scaler: torch.amp.GradScaler) -> None:
        if self.context.is_main:
            averaged = {} if self.average is None else {TRAIN_WEIGHTS: unwrap_model(train_model).state_dict()}
            save_checkpoint(
                self.out_dir / name, self._validated_model(train_model), **averaged,
                optimizer=optimizer.state_dict(), scaler=scaler.state_dict(),
                progress=asdict(self.progress), rng=capture_rng(), config=config_to_dict(self.config),
                model_name=self.config.model, world_size=self.context.world_size,
                epoch=self.progress.epoch,
            )
        barrier(self.context)


def _yield_to_the_step(_worker_id: int) -> None:
    """A CPU run's loader workers share the cores with the step's threads: at the lowest priority
    they render and decode in the step's idle moments instead of stalling its parallel regions."""
    os.nice(19)


def run_training(config: TrainConfig, out_dir: str | Path | None = None, resume: str | None = None,
                 *, train_set: Dataset | None = None, val_set: Dataset | None = None) -> dict[str, Any]:
    """Validate ``config``, join torchrun's process group if there is one, and train.

    ``resume`` is a checkpoint path or ``auto`` (continue ``OUT/last.ckpt`` if it exists).
    """
    validate_config(config, check_paths=train_set is None)
    out = Path(out_dir or config.out_dir)
    context = init_distributed(config.device)
    try:
        trainer = Trainer(config, out, context, train_set=train_set, val_set=val_set)
        return trainer.fit(find_resume_checkpoint(resume, out))
    finally:
        shutdown_distributed()
