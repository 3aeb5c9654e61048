"""didi's Mish against torch's where nothing is trained: the bank's prior samples and act.

    python benchmarks/mish.py                 # the default prior and skills (Push shapes)
    python benchmarks/mish.py --shapes authors --repeats 5

Untrained networks of benchmarks/train_speed.py's shapes; each runs as didi builds it and
as a copy with every Mish module torch's ``nn.Mish``, alternately, in one process on one
thread, timed in process CPU time (the machine may be shared). Prints one
JSON line per part: CPU seconds per call with each, their ratio, and the largest
difference between the two outputs.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from copy import deepcopy

import torch
from torch import nn

from train_speed import shapes  # beside this file


def with_torch_mish(module: nn.Module) -> nn.Module:
    """A copy of ``module`` with every Mish module torch's."""
    copy = deepcopy(module)
    for parent in copy.modules():
        for name, child in parent.named_children():
            if type(child).__name__ == "Mish":
                setattr(parent, name, nn.Mish())
    return copy


def timed(fn: Callable[[], torch.Tensor], repeats: int) -> tuple[float, torch.Tensor]:
    out = fn()  # warm
    began = time.process_time()
    for _ in range(repeats):
        out = fn()
    return (time.process_time() - began) / repeats, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--shapes", default="default", choices=["default", "authors"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--states", type=int, default=1024, help="bank: one chunk of samples")
    parser.add_argument("--steps", type=int, default=10, help="bank: DDIM steps")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
    from didi_cli.models.skills import SkillPolicy

    shape = shapes()[args.shapes]
    torch.manual_seed(0)
    config = PriorConfig(horizon=shape.horizon, dim_mults=shape.dim_mults)
    prior = DiffusionPrior(shape.obs_dim, shape.act_dim, config).eval()
    policy = SkillPolicy(shape.obs_dim, shape.act_dim, num_skills=4, horizon=shape.horizon,
                         channels=32, dim_mults=shape.dim_mults).eval()  # fmt: skip
    states = torch.rand(args.states, shape.obs_dim) * 2 - 1
    z = torch.eye(4)[torch.arange(args.states) % 4]
    plain_prior, plain_policy = with_torch_mish(prior), with_torch_mish(policy)
    parts: dict[str, dict[str, Callable[[], torch.Tensor]]] = {
        "bank (prior.sample)": {
            "didi": lambda: prior.sample(states, args.steps),
            "torch": lambda: plain_prior.sample(states, args.steps),  # type: ignore[operator]
        },
        "act, batch 1 (policy forward)": {
            "didi": lambda: policy(states[:1], z[:1]),
            "torch": lambda: plain_policy(states[:1], z[:1]),
        },
    }
    with torch.no_grad():
        for part, calls in parts.items():
            seconds: dict[str, list[float]] = {"didi": [], "torch": []}
            outputs: dict[str, torch.Tensor] = {}
            for _ in range(args.repeats):  # alternately, so a load change hits both
                for kind, call in calls.items():
                    torch.manual_seed(1)
                    s, outputs[kind] = timed(call, 3 if part.startswith("act") else 1)
                    seconds[kind].append(s)
            best = {k: min(v) for k, v in seconds.items()}
            print(json.dumps({
                "part": part, "shapes": args.shapes, "cpu_s_didi": round(best["didi"], 5),
                "cpu_s_torch": round(best["torch"], 5),
                "torch_over_didi": round(best["torch"] / best["didi"], 2),
                "max_abs_difference": float((outputs["didi"] - outputs["torch"]).abs().max()),
            }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
