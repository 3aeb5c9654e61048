from __future__ import annotations

import torch

from didi_cli.models.diffusion import DiffusionPrior, PriorConfig, cosine_alphas_cumprod

TINY = PriorConfig(horizon=8, channels=8, dim_mults=(1, 2), diffusion_steps=10, batch_size=16)


def test_cosine_schedule_decreases_from_one_towards_zero() -> None:
    abar = cosine_alphas_cumprod(100)
    assert abar[0] > 0.99 and abar[-1] < 1e-3
    assert torch.all(abar[1:] < abar[:-1])


def test_state_is_inpainted_in_every_output() -> None:
    torch.manual_seed(0)
    prior = DiffusionPrior(3, 2, TINY)
    state = torch.rand(4, 3) * 2 - 1
    noisy = torch.randn(4, 8, 5)
    n = torch.full((4,), 5)
    assert torch.equal(prior.predict_x0(noisy, n, state)[:, 0, :3], state)
    assert torch.equal(prior.denoise(noisy, n, state, 3)[:, 0, :3], state)
    assert torch.equal(prior.sample(state)[:, 0, :3], state)


def test_training_lowers_the_loss_on_structured_data() -> None:
    torch.manual_seed(0)
    prior = DiffusionPrior(1, 1, TINY)
    t = torch.linspace(-1, 1, 8)
    data = torch.stack([torch.stack([t * s, -t * s], -1) for s in torch.rand(256) * 0.9], 0)
    opt = torch.optim.Adam(prior.parameters(), lr=3e-3)
    first = prior.loss(data).item()
    for _ in range(150):
        loss = prior.loss(data[torch.randint(0, 256, (64,))])
        opt.zero_grad()
        loss.backward()
        opt.step()
    torch.manual_seed(1)
    assert prior.loss(data).item() < 0.5 * first


def _silent(prior: DiffusionPrior) -> DiffusionPrior:
    """The prior with a denoiser that writes 0 (its x0 estimate: 'nothing added')."""
    for p in prior.denoiser.parameters():
        p.data.zero_()
    return prior


def test_offsets_prior_writes_the_state_where_its_denoiser_writes_nothing() -> None:
    torch.manual_seed(0)
    state = torch.rand(4, 3) * 2 - 1
    offsets = _silent(DiffusionPrior(3, 2, TINY.model_copy(update={"condition": "offsets"})))
    sample = offsets.sample(state, 4)
    assert torch.allclose(sample[:, :, :3], state[:, None].expand(-1, 8, -1), atol=1e-6)
    assert torch.allclose(sample[:, :, 3:], torch.zeros(4, 8, 2), atol=1e-6)
    inpaint = _silent(DiffusionPrior(3, 2, TINY))
    assert torch.allclose(inpaint.sample(state, 4)[:, 1:], torch.zeros(4, 7, 5), atol=1e-6)


def test_offsets_prior_reads_the_state_beyond_row_zero() -> None:
    """Row 0 of the diffusion variable is 0 for every state, so the state must reach the
    denoiser through its conditioning: two states, same noise, different estimates."""
    torch.manual_seed(0)
    prior = DiffusionPrior(3, 2, TINY.model_copy(update={"condition": "offsets"}))
    a, b = torch.zeros(1, 3), torch.full((1, 3), 0.5)
    noise, n = torch.randn(1, 8, 5), torch.full((1,), 5)
    rel_a = prior.predict_x0(prior.anchor(a) + noise, n, a) - prior.anchor(a)
    rel_b = prior.predict_x0(prior.anchor(b) + noise, n, b) - prior.anchor(b)
    assert not torch.allclose(rel_a[:, 1:], rel_b[:, 1:], atol=1e-4)


def test_the_ema_follows_the_weights_at_its_decay() -> None:
    from didi_cli.train.prior import ema_update

    model, ema = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    before = ema.weight.detach().clone()
    ema_update(ema, model, decay=PriorConfig(ema_decay=0.0).ema_decay)  # the EMA is the model
    torch.testing.assert_close(ema.weight, model.weight)
    ema.weight.data.copy_(before)
    ema_update(ema, model, decay=0.75)
    torch.testing.assert_close(ema.weight, 0.75 * before + 0.25 * model.weight.detach())
