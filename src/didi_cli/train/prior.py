"""``didi train-prior``: a DDPM over dataset segments."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from didi_cli.data.view import DatasetView, open_dataset
from didi_cli.data.windows import Segments, make_segments
from didi_cli.errors import DataError
from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
from didi_cli.models.normalizer import Normalizer
from didi_cli.skills.config import PriorRecord
from didi_cli.skills.load import MODEL_FILE, Prior, build_prior
from didi_cli.store import Artifact, Store, check_name
from didi_cli.train import distributed
from didi_cli.train.loggers import require as require_logger
from didi_cli.train.loop import (
    Metrics,
    autocast,
    compile_forward,
    hold_run_once,
    publish,
    published_already,
    resolve_device,
    run_dir,
    seed_everything,
    train,
)


@torch.no_grad()
def ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    for e, p in zip(ema.parameters(), model.parameters(), strict=True):
        e.mul_(decay).add_(p.detach(), alpha=1 - decay)


class Spans:
    """Items numbered span by span on the device: span j holds the rows firsts[j],
    firsts[j] + 1, ... (counts[j] of them). Item i lies in the span whose running count
    passes i, so the index costs the spans, not the items (the torch twin of
    ``Segments.locate``)."""

    def __init__(self, firsts: np.ndarray, counts: np.ndarray, device: torch.device) -> None:
        self.firsts = torch.as_tensor(firsts.astype(np.int64), device=device)
        before = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.before = torch.as_tensor(before, device=device)
        self.count = int(before[-1])  # on the host: every step draws below it, no device read

    def __len__(self) -> int:
        return self.count

    def locate(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(each item's row, its span)."""
        owner = torch.searchsorted(self.before[1:], idx, right=True)
        return self.firsts[owner] + idx - self.before[owner], owner


class SegmentBatches:
    """Normalised segments on the device, drawn by index arithmetic (no copies per batch):
    windows numbered episode by episode (``Spans``), so nothing on the device grows with
    the number of windows."""

    def __init__(self, segments: Segments, normalizer: Normalizer, device: torch.device) -> None:
        # the raw rows (on the CPU the data's own memory), each batch normalised as drawn:
        # a normalised copy of every row would double what training holds
        self.rows = torch.as_tensor(segments.rows, device=device)
        self.normalizer = normalizer.to(device)
        self.device = device
        self.windows = Spans(segments.firsts, segments.counts, device)
        self.firsts = self.windows.firsts  # each episode's first row
        self.ends = torch.as_tensor(segments.ends, device=device)  # padded segments stop here
        self.offsets = torch.arange(segments.horizon, device=device)

    def __len__(self) -> int:
        return len(self.windows)

    def sample(self, batch_size: int) -> torch.Tensor:
        idx = torch.randint(0, len(self), (batch_size,), device=self.device)
        return self.take(idx)

    def take(self, idx: torch.Tensor) -> torch.Tensor:
        first, owner = self.windows.locate(idx)
        rows = first[:, None] + self.offsets[None, :]
        return self.normalizer.normalize(
            self.rows[torch.minimum(rows, self.ends[owner][:, None] - 1)]
        )

    def past(self, idx: torch.Tensor, steps: int) -> torch.Tensor:
        """(B, steps, D): the ``steps`` rows before each segment's first, oldest first; at
        an episode's start, its first row stands in for the rows before it."""
        first, owner = self.windows.locate(idx)
        back = torch.arange(steps, 0, -1, device=self.device)
        rows = torch.maximum(first[:, None] - back[None, :], self.firsts[owner][:, None])
        return self.normalizer.normalize(self.rows[rows])


class PriorObjective:
    def __init__(
        self,
        model: Prior,
        train_batches: SegmentBatches,
        val_batches: SegmentBatches | None,
        config: PriorConfig,
    ) -> None:
        self.model, self.config = model, config
        self.ema = copy.deepcopy(model).requires_grad_(False)
        self.train_batches, self.val_batches = train_batches, val_batches
        self.optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
        if config.compile:  # the trained networks; the moving average is only validated
            nets = ("denoiser",) if isinstance(model, DiffusionPrior) else ("encoder", "decoder")
            for net in nets:
                compile_forward(model.get_submodule(net))

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"model": self.model, "ema": self.ema}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"model": self.optimizer}

    def step(self, t: int) -> Metrics:
        batch = self.train_batches.sample(self.config.batch_size)
        with autocast(self.train_batches.device, self.config.precision):
            loss = self.model.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        ema_update(self.ema, self.model, self.config.ema_decay)
        return {"loss/prior": loss.detach()}

    def validate(self) -> dict[str, float]:
        if self.val_batches is None:
            return {}
        # The same segments and noise every time, without disturbing the training RNG
        # (the device's included: manual_seed reseeds the GPUs too).
        device = self.val_batches.device
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(1234)
            n = min(len(self.val_batches), 1024)
            idx = torch.linspace(0, len(self.val_batches) - 1, n).long().to(device)
            # in parts (of a size every world size shares, so the noise is the same): all
            # 1,024 segments at once were train-prior's peak of memory
            parts = idx.split(256)
            loss = sum(float(self.ema.loss(self.val_batches.take(p))) * len(p) for p in parts) / n
        return {"val/prior_loss": loss}


def train_prior(
    store: Store,
    dataset: Artifact,
    config: PriorConfig,
    *,
    name: str | None = None,
    device: str = "auto",
    resume: bool = False,
    fresh: bool = False,
    logger: str = "csv",
) -> Artifact:
    """Trains a prior on ``dataset`` and publishes ``prior/<name>`` (``<dataset>`` for a
    diffusion prior, ``<dataset>-vae`` for a VAE); ``logger``: where the curves go besides
    metrics.csv (``didi_cli.train.loggers``)."""
    name = check_name(name or dataset.manifest.name + ("-vae" if config.model == "vae" else ""))
    directory = run_dir(store, "prior", name)
    # everything that can refuse the inputs runs before the run's lock and directory exist
    require_logger(logger)
    dev = resolve_device(device)
    with distributed.joined(dev):
        # a prior reads no rewards: they stay on disk (4 bytes a transition)
        view = open_dataset(dataset, config.val_fraction, config.seed, rewards=False)
        segments = make_segments(view.episodes, config.horizon)
        train_segments = segments.subset(view.train_ids)
        if not len(train_segments):
            raise DataError(
                f"no training episode of {dataset.ref} is as long as the horizon {config.horizon}",
                hint="choose a shorter horizon, or val_fraction=0",
            )
        val_segments = segments.subset(view.val_ids) if len(view.val_ids) else None
        # under torchrun: each rank draws its rows of every global batch
        rows, share = distributed.shard(config.batch_size)
        with hold_run_once(directory):
            done = published_already(store, "prior", name, directory, resume=resume)
            if done is not None:
                return done
            seed_everything(config.seed)
            model = build_prior(view.episodes.obs_dim, view.episodes.act_dim, config)
            # fitted on the training episodes alone, as the validation set is held out
            fitted = Normalizer.fit(segments.rows, segments.spans(view.train_ids))
            model.normalizer.load_state_dict(fitted.state_dict())
            model.to(dev)
            objective = PriorObjective(
                model,
                SegmentBatches(train_segments, model.normalizer, dev),
                SegmentBatches(val_segments, model.normalizer, dev)
                if val_segments and len(val_segments)
                else None,
                config.model_copy(update={"batch_size": rows}),
            )
            run_config = prior_run_config(dataset, view, config)
            result = train(
                objective,
                directory=directory,
                config=run_config,
                steps=config.steps,
                checkpoint_every=config.checkpoint_every,
                val_every=config.val_every,
                resume=resume,
                fresh=fresh,
                logger=logger,
                description="train-prior",
                share=share,
            )
            metrics = {k: round(v, 6) for k, v in result.final.items()}
            metrics.update(
                {
                    "steps": float(result.steps),
                    "parameters": float(sum(p.numel() for p in model.parameters())),
                }
            )
            return publish(
                store,
                "prior",
                name,
                result,
                weights={MODEL_FILE: objective.ema.state_dict()},
                config=run_config,
                parents=[dataset.as_parent("dataset")],
                metrics=metrics,
                info={"env": view.env_id, "train_segments": len(train_segments)},
            )


def prior_run_config(dataset: Artifact, view: DatasetView, config: PriorConfig) -> dict[str, Any]:
    """The prior's record, as its manifest (and its checkpoint) keep it."""
    record = PriorRecord(
        **config.model_dump(),
        dataset=dataset.ref,
        obs_dim=view.episodes.obs_dim,
        act_dim=view.episodes.act_dim,
        val_episodes=[int(i) for i in view.val_ids],
    )
    return record.model_dump(mode="json")
