"""Training steps/s of didi's two objectives, on synthetic data of a given shape.

    python benchmarks/train_speed.py                          # both parts, both shapes
    python benchmarks/train_speed.py --parts skills --shapes authors --steps 100
    torchrun --standalone --nproc_per_node=2 benchmarks/train_speed.py --device cuda
    python benchmarks/train_speed.py --summary results.jsonl  # the table of a gpu.sh run

The objectives are didi's own (``PriorObjective``, ``DIDIObjective``), built directly
from the library on random episodes: the step cost depends on the shapes, not on the
data. Under torchrun each process draws its share of the global batch and the gradients
are averaged before every optimiser step by didi's own hook (``train.distributed``), the
metrics reduced after it, as ``didi train-prior --nproc N`` does. Each measurement times
``--steps`` steps after ``--warmup`` (CUDA synchronised, ranks at a barrier on both ends)
and prints one JSON line; a table follows. Steps/s are wall clock.

Shapes: ``default`` is didi's defaults (Push: obs 5, act 2; H, dim_mults and batches
from PriorConfig and SkillConfig); ``authors`` is the released DIDI scripts' (obs 17,
act 6, H 64, dim_mults (1, 4, 8), prior batch 256, skills batch 256 x 2 = 512 segments
per step, shared/docs/method.md section 3). ``--batch-scale`` shrinks every batch (the
CPU form of benchmarks/gpu.sh).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

if TYPE_CHECKING:  # didi is imported inside the functions, after the thread count is set
    from didi_cli.data.windows import Segments
    from didi_cli.train.didi import DIDIObjective
    from didi_cli.train.prior import PriorObjective


@dataclass(frozen=True)
class Shape:
    obs_dim: int
    act_dim: int
    horizon: int
    dim_mults: tuple[int, ...]
    prior_batch: int
    skills_batch: int


def shapes() -> dict[str, Shape]:
    """The two shape sets by name (act_latency.py and plan_latency.py read them too)."""
    from didi_cli.models.diffusion import PriorConfig
    from didi_cli.skills.config import SkillConfig

    p, s = PriorConfig(), SkillConfig()
    return {
        "default": Shape(5, 2, p.horizon, tuple(p.dim_mults), p.batch_size, s.batch_size),
        # the authors' skills step holds 256 start states twice over (256 x 2): 512 segments
        "authors": Shape(17, 6, 64, (1, 4, 8), 256, 512),
    }


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{device} ({torch.cuda.get_device_name(device)})"
    return f"cpu ({platform.machine()}, {len(os.sched_getaffinity(0))} cores)"


def synthetic_segments(shape: Shape, episodes: int = 64, length: int = 256) -> Segments:
    """Random-walk episodes cut into didi's segments: ``episodes`` x ``length`` rows."""
    from didi_cli.data.episodes import Episodes
    from didi_cli.data.windows import make_segments

    rng = np.random.default_rng(0)
    n = episodes * length
    obs = np.cumsum(rng.normal(size=(n, shape.obs_dim)), axis=0).astype(np.float32)
    act = rng.uniform(-1, 1, (n, shape.act_dim)).astype(np.float32)
    ends = np.zeros(n, dtype=bool)
    ends[length - 1 :: length] = True
    data = Episodes(obs, act, np.zeros(n, np.float32), np.zeros(n, bool), ends)
    return make_segments(data, shape.horizon)


def build_prior_objective(
    shape: Shape, batch: int, device: torch.device, precision: str = "auto", compile: bool = False
) -> PriorObjective:
    from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
    from didi_cli.models.normalizer import Normalizer
    from didi_cli.train.prior import PriorObjective, SegmentBatches

    config = PriorConfig.model_validate({
        "horizon": shape.horizon, "dim_mults": shape.dim_mults, "batch_size": batch,
        "precision": precision, "compile": compile,
    })  # fmt: skip
    segments = synthetic_segments(shape)
    model = DiffusionPrior(shape.obs_dim, shape.act_dim, config)
    model.normalizer.load_state_dict(Normalizer.fit(segments.rows).state_dict())
    model.to(device)
    batches = SegmentBatches(segments, model.normalizer, device)
    return PriorObjective(model, batches, None, config)


def build_skills_objective(
    shape: Shape,
    batch: int,
    device: torch.device,
    bank_states: int,
    precision: str = "auto",
    compile: bool = False,
) -> DIDIObjective:
    """DIDI at its defaults (nearest-sample target, no reward) over an untrained prior.
    The bank is drawn for real but with one DDIM step: the step indexes it the same way
    whatever drew it, and its drawing happens before the first step, outside the timing."""
    from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
    from didi_cli.models.skills import Discriminator, SkillPolicy
    from didi_cli.skills.config import SkillConfig
    from didi_cli.train.didi import DIDIObjective

    prior_config = PriorConfig(horizon=shape.horizon, dim_mults=shape.dim_mults)
    prior = DiffusionPrior(shape.obs_dim, shape.act_dim, prior_config).to(device)
    prior.eval().requires_grad_(False)
    c = SkillConfig.model_validate({
        "dim_mults": shape.dim_mults, "batch_size": batch, "bank_states": bank_states,
        "bank_steps": 1, "precision": precision, "compile": compile,
    })  # fmt: skip
    policy = SkillPolicy(
        shape.obs_dim, shape.act_dim, num_skills=c.skills, horizon=shape.horizon,
        channels=c.channels, dim_mults=c.dim_mults, residual=c.policy_residual,
    ).to(device)  # fmt: skip
    disc = Discriminator(
        shape.obs_dim, shape.horizon, c.skills, c.disc_hidden, with_start=c.disc_start,
        act_dim=shape.act_dim, with_actions=c.disc_actions, feature=c.disc_feature,
    ).to(device)  # fmt: skip
    starts = torch.rand(bank_states, shape.obs_dim, device=device) * 2 - 1
    val_starts = starts[:16]  # a small validation bank: validation is not timed
    return DIDIObjective(prior, policy, disc, None, starts, val_starts, None, c)


def sync(device: torch.device) -> None:
    from didi_cli.train import distributed

    if device.type == "cuda":
        torch.cuda.synchronize(device)
    if distributed.world().size > 1:
        torch.distributed.barrier()


def measure(
    part: str,
    name: str,
    shape: Shape,
    args: argparse.Namespace,
    device: torch.device,
    precision: str = "auto",
    compile: bool = False,
) -> dict[str, Any]:
    from didi_cli.train import distributed
    from didi_cli.train.loop import metric_values, uses_bf16

    w = distributed.world()
    full = shape.prior_batch if part == "prior" else shape.skills_batch
    batch = max(w.size, round(full * args.batch_scale))
    rows, share = distributed.shard(batch)  # this rank's rows of the global batch
    torch.manual_seed(0)
    objective: PriorObjective | DIDIObjective
    if part == "prior":
        objective = build_prior_objective(shape, rows, device, precision, compile)
    else:
        objective = build_skills_objective(
            shape, rows, device, args.bank_states, precision, compile
        )
    modules = list(objective.modules().values())
    for m in modules:
        m.train()
    # what train() does under torchrun: rank 0's weights everywhere, gradients averaged
    distributed.broadcast_modules(modules)
    if not w.main:  # and a random stream of its own for every other rank
        torch.manual_seed(distributed.stream_seed(torch.get_rng_state(), w.rank))
    opts = objective.optimizers().values() if w.size > 1 else []  # one process: no hooks
    hooks = [distributed.average_gradients(o, share) for o in opts]
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)

    def step(t: int) -> None:
        metrics = objective.step(t)
        # as the loop reads them: every step on the host, every 25th (log_every) on a GPU
        if device.type == "cpu" or (t + 1) % 25 == 0:
            distributed.reduce_metrics(metric_values(metrics), share)

    for t in range(args.warmup):
        step(t)
    with FlopCounterMode(display=False) as flops:  # one more untimed step, counted
        step(args.warmup)
    sync(device)
    began, cpu = time.perf_counter(), time.process_time()
    for t in range(args.warmup + 1, args.warmup + 1 + args.steps):
        step(t)
    sync(device)
    wall = max(distributed.all_gather(time.perf_counter() - began))  # the slowest rank
    cpu = time.process_time() - cpu
    for h in hooks:
        h.remove()
    out: dict[str, Any] = {
        "bench": "train",
        "part": part,
        "shapes": name,
        "obs_dim": shape.obs_dim,
        "act_dim": shape.act_dim,
        "horizon": shape.horizon,
        "dim_mults": list(shape.dim_mults),
        "batch": batch,
        "procs": w.size,
        "device": device_name(device),
        "threads_per_proc": torch.get_num_threads(),
        "parameters": sum(p.numel() for p in modules[0].parameters()),
        "warmup": args.warmup,
        "steps": args.steps,
        "wall_s": round(wall, 3),
        "steps_per_s": round(args.steps / wall, 3),
        "samples_per_s": round(args.steps * batch / wall, 1),
        "clock": "wall",
        # this process's CPU time per step: on a shared CPU, the steady clock to compare
        "cpu_s_per_step": round(cpu / args.steps, 4),
        # matrix products and convolutions only (torch's count), this rank's share
        "gflop_per_step": round(flops.get_total_flops() / 1e9, 2),
        "gflop_per_cpu_s": round(flops.get_total_flops() * args.steps / max(cpu, 1e-9) / 1e9, 1),
        "precision": precision,
        "bf16": uses_bf16(device, precision),
        "compiled": compile,
    }
    if device.type == "cuda":
        out["peak_mem_mb"] = round(torch.cuda.max_memory_allocated(device) / 2**20, 1)
    return out


def table(rows: list[dict[str, Any]]) -> str:
    """Every measurement of a run (train_speed, act_latency, plan_latency lines) as text."""
    lines: list[str] = []
    train = [r for r in rows if r.get("bench") == "train"]
    if train:
        lines.append("training (wall clock; batch = the global batch, split over procs)")
        head = ("part", "shapes", "batch", "procs", "thr/proc", "steps", "steps/s", "samples/s",
                "bf16", "compiled")  # fmt: skip
        lines.append("  {:<7} {:<8} {:>6} {:>5} {:>8} {:>5} {:>9} {:>10} {:>5} {:>8}".format(*head))
        for r in train:
            lines.append(
                f"  {r['part']:<7} {r['shapes']:<8} {r['batch']:>6} {r['procs']:>5} "
                f"{r['threads_per_proc']:>8} {r['steps']:>5} {r['steps_per_s']:>9.2f} "
                f"{r['samples_per_s']:>10.1f} {'yes' if r.get('bf16') else 'no':>5} "
                f"{'yes' if r.get('compiled') else 'no':>8}"
            )
        devices = sorted({r["device"] for r in train})
        lines.append(f"  device: {', '.join(devices)}")
    acts = [r for r in rows if r.get("bench") == "act"]
    if acts:
        lines.append("act latency (Skills.act: policy forward and executor; wall clock)")
        lines.append("  {:<8} {:>5} {:>10} {:>8} {:>8}".format(
            "shapes", "batch", "median ms", "p90 ms", "threads"))  # fmt: skip
        for r in acts:
            lines.append(
                f"  {r['shapes']:<8} {r['batch']:>5} {r['median_ms']:>10.3f} "
                f"{r['p90_ms']:>8.3f} {r['threads']:>8}   {r['device']}"
            )
    plans = [r for r in rows if "ratio_of_medians" in r]
    if plans:
        lines.append("planner ratio (Diffuser planner / act, batch 1, medians)")
        for r in plans:
            p = r["planner"]
            lines.append(
                f"  {r.get('shapes', r['skills'])}: act {r['act_median_ms']} ms, planner "
                f"{r['plan_median_ms']} ms ({p['plans']} plans x {p['steps']} steps) -> "
                f"{r['ratio_of_medians']}x   {r['device']}, {r['threads']} thread(s)"
            )
    return "\n".join(lines)


def read_lines(path: Path) -> list[dict[str, Any]]:
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("{"):
            rows.append(json.loads(line))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--parts", nargs="+", default=["prior", "skills"],
                        choices=["prior", "skills"])  # fmt: skip
    parser.add_argument("--shapes", nargs="+", default=["default", "authors"],
                        choices=["default", "authors"])  # fmt: skip
    parser.add_argument("--steps", type=int, default=100, help="timed steps")
    parser.add_argument("--warmup", type=int, default=10, help="untimed steps before")
    parser.add_argument("--batch-scale", type=float, default=1.0, help="every batch times this")
    parser.add_argument("--bank-states", type=int, default=2048, help="skills: bank size")
    parser.add_argument("--device", default="auto", help="cpu, cuda or auto")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process")
    parser.add_argument("--precision", nargs="+", default=["auto"],
                        choices=["auto", "fp32", "bf16"],
                        help="each one measured (auto: bf16 on GPUs with it)")  # fmt: skip
    parser.add_argument("--compile", nargs="+", default=["off"], choices=["off", "on"],
                        help="torch.compile off, on, or both (measured side by side)")  # fmt: skip
    parser.add_argument("--summary", type=Path, nargs="+", help="print the table of these")
    args = parser.parse_args()
    if args.summary:
        print(table([row for path in args.summary for row in read_lines(path)]))
        return
    torch.set_num_threads(args.threads)
    from didi_cli.train import distributed
    from didi_cli.train.loop import resolve_device

    device = resolve_device(args.device)  # under torchrun: this rank's GPU
    with distributed.joined(device) as w:
        rows = []
        for part in args.parts:
            for name in args.shapes:
                for precision in args.precision:
                    for compiled in args.compile:
                        row = measure(part, name, shapes()[name], args, device, precision,
                                      compiled == "on")  # fmt: skip
                        rows.append(row)
                        if w.main:
                            print(json.dumps(row), flush=True)
        if w.main:
            print(table(rows))  # readers of the JSON take the lines that start with "{"


if __name__ == "__main__":
    main()
