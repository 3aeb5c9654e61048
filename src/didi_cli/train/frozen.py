"""The helper models fitted on the data once and then frozen: the reward model R(tau)
(before the skills train, so that it steers them from the first step) and the
inverse-dynamics executor (after, since it does not depend on the policy). Both go
through ``fit``; each reports its R^2 on data it was not fitted on."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from didi_cli.data.view import DatasetView
from didi_cli.errors import UsageError
from didi_cli.models.normalizer import Normalizer
from didi_cli.models.skills import InverseDynamics, RewardModel
from didi_cli.progress import phase
from didi_cli.train.prior import SegmentBatches

BATCH = 256
RATE = 1e-3


def fit(
    module: nn.Module,
    loss: Callable[[torch.Tensor], torch.Tensor],
    rows: torch.Tensor,
    steps: int,
    generator: torch.Generator,
    description: str,
) -> None:
    """``steps`` Adam steps on ``loss`` of batches drawn from ``rows`` (training-row
    indices) with ``generator``, then freezes ``module``."""
    opt = torch.optim.Adam(module.parameters(), lr=RATE)
    with phase(description, steps, unit="steps") as advance:
        for step in range(steps):
            pick = rows[torch.randint(0, len(rows), (BATCH,), generator=generator).to(rows.device)]
            value = loss(pick)
            opt.zero_grad(set_to_none=True)
            value.backward()
            opt.step()
            advance(step + 1)
    module.requires_grad_(False).eval()


def r_squared(prediction: torch.Tensor, truth: torch.Tensor) -> float:
    """1 - mean squared error / the truth's variance per column (1 perfect, 0 the mean)."""
    variance = truth.var(dim=0).mean().clamp(min=1e-12)
    return 1.0 - float(((prediction - truth) ** 2).mean() / variance)


def fit_reward(
    reward: RewardModel,
    batches: SegmentBatches,
    targets: torch.Tensor,
    steps: int,
    seed: int,
) -> dict[str, float]:
    """Fits R(tau) to the segments' mean per-step reward, holding out a tenth of them."""
    gen = torch.Generator(device="cpu").manual_seed(seed + 7)
    order = torch.randperm(len(batches), generator=gen).to(targets.device)
    held = max(1, len(order) // 10)
    val_idx, train_idx = order[:held], order[held:]
    fit(
        reward,
        lambda pick: F.mse_loss(reward(batches.take(pick)), targets[pick]),
        train_idx,
        steps,
        gen,
        "reward model",
    )
    with torch.no_grad():
        pred = torch.cat([reward(batches.take(part)) for part in val_idx.split(4096)])
    return {"reward_model/heldout_r2": r_squared(pred, targets[val_idx])}


@torch.no_grad()
def rate(reward: RewardModel, bank: torch.Tensor) -> torch.Tensor:
    """R of every segment of a (B, S, H, D) bank: (B, S)."""
    flat = bank.flatten(0, 1)
    rated = torch.cat([reward(part) for part in flat.split(4096)])
    return rated.reshape(bank.shape[:2])


def fit_inverse_dynamics(
    idm: InverseDynamics, view: DatasetView, normalizer: Normalizer, steps: int, seed: int
) -> dict[str, float]:
    """Fits a_t from (s_t, s_{t+k}) on the training episodes' transitions; its R^2 is on
    the held-out episodes' (the normalised actions)."""
    dev = next(idm.parameters()).device
    episodes, k = view.episodes, idm.lookahead
    raw = episodes.rows
    if raw is None:
        raw = np.concatenate([episodes.observations, episodes.actions], axis=1)
    # the rows as they are (on the CPU the data's own memory), normalised as each batch is
    # drawn: a normalised copy of every row would double what the fit holds
    rows, d = torch.as_tensor(raw, device=dev), idm.obs_dim

    def states(t: torch.Tensor) -> torch.Tensor:
        return normalizer.normalize_leading(rows[t, :d])

    def actions(t: torch.Tensor) -> torch.Tensor:
        return normalizer.normalize(rows[t])[:, d:]

    def pairs(ids: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(rows t, rows k steps on or the episode's last row): near its end an episode's
        actions head for where it ends."""
        first, last = episodes.episode_starts[ids], episodes.episode_ends[ids] - 1
        spans = [np.arange(a, b) for a, b in zip(first, last, strict=True)]
        t = np.concatenate([*spans, np.zeros(0, np.int64)])
        later = np.minimum(t + k, np.repeat(last, last - first))
        return torch.as_tensor(t, device=dev), torch.as_tensor(later, device=dev)

    (train_t, train_l), (val_t, val_l) = pairs(view.train_ids), pairs(view.val_ids)
    if len(train_t) == 0:
        raise UsageError(
            "no training episode has two steps to learn an action from",
            hint="--set act_by=plan to execute the plan's own actions",
        )
    if len(val_t) == 0:
        val_t, val_l = train_t, train_l
    later_of = torch.zeros(len(rows), dtype=torch.long, device=dev)
    later_of[train_t] = train_l
    gen = torch.Generator(device="cpu").manual_seed(seed + 11)
    fit(
        idm,
        lambda t: F.mse_loss(idm(states(t), states(later_of[t])), actions(t)),
        train_t,
        steps,
        gen,
        "inverse dynamics",
    )
    with torch.no_grad():
        pred = idm(states(val_t), states(val_l))
    return {"inverse_dynamics/heldout_r2": r_squared(pred, actions(val_t))}
