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
from didi_cli.train.prior import SegmentBatches, Spans

BATCH = 256
RATE = 1e-3
HELD_OUT = 65536  # transitions the inverse dynamics' R^2 is measured on, at most


def fit(
    module: nn.Module,
    loss: Callable[[torch.Tensor], torch.Tensor],
    count: int,
    steps: int,
    generator: torch.Generator,
    description: str,
) -> None:
    """``steps`` Adam steps on ``loss`` of batches of training items numbered below
    ``count``, drawn with ``generator``, then freezes ``module``."""
    opt = torch.optim.Adam(module.parameters(), lr=RATE)
    device = next(module.parameters()).device
    with phase(description, steps, unit="steps") as advance:
        for step in range(steps):
            value = loss(torch.randint(0, count, (BATCH,), generator=generator).to(device))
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
        lambda pick: F.mse_loss(reward(batches.take(train_idx[pick])), targets[train_idx[pick]]),
        len(train_idx),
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
    the held-out episodes' (the normalised actions; at most ``HELD_OUT`` of them)."""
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

    def pairs(ids: np.ndarray) -> tuple[int, Callable[[torch.Tensor], torch.Tensor]]:
        """(how many transitions, their rows t and k steps on by number): every row but
        each episode's last, numbered episode by episode, as ``Segments`` numbers windows
        (no index of every pair); near its end an episode's actions head for where it
        ends, so the later row stops at the episode's last."""
        first = episodes.episode_starts[ids].astype(np.int64)
        last = episodes.episode_ends[ids].astype(np.int64) - 1
        spans, lasts = Spans(first, last - first, dev), torch.as_tensor(last, device=dev)

        def rows_of(i: torch.Tensor) -> torch.Tensor:
            t, owner = spans.locate(i)
            return torch.stack([t, torch.minimum(t + k, lasts[owner])])

        return len(spans), rows_of

    def loss(rows_of: Callable[[torch.Tensor], torch.Tensor], i: torch.Tensor) -> torch.Tensor:
        t, later = rows_of(i)
        return F.mse_loss(idm(states(t), states(later)), actions(t))

    (n_train, train_rows), (n_val, val_rows) = pairs(view.train_ids), pairs(view.val_ids)
    if n_train == 0:
        raise UsageError(
            "no training episode has two steps to learn an action from",
            hint="--set act_by=plan to execute the plan's own actions",
        )
    if n_val == 0:
        n_val, val_rows = n_train, train_rows
    gen = torch.Generator(device="cpu").manual_seed(seed + 11)
    fit(idm, lambda i: loss(train_rows, i), n_train, steps, gen, "inverse dynamics")
    # at most HELD_OUT held-out transitions, spread evenly, in parts: one pass over every
    # one held activations for millions of rows, and the R^2 needs no more
    held = torch.linspace(0, n_val - 1, min(n_val, HELD_OUT), dtype=torch.float64).long().to(dev)
    pred, truth = [], []
    with torch.no_grad():
        for part in held.split(8192):
            t, later = val_rows(part)
            pred.append(idm(states(t), states(later)))
            truth.append(actions(t))
    return {"inverse_dynamics/heldout_r2": r_squared(torch.cat(pred), torch.cat(truth))}
