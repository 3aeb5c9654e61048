"""How many torch threads: wall time of a prior training step and of one ``act``-sized
policy forward at each thread count, on an idle machine and beside busy processes (a
shared box), each in a fresh process so that thread pools do not carry over.

    python benchmarks/threads.py                  # threads 1..cpus, 0 and cpus competitors
    python benchmarks/threads.py --competitors 0 2 --steps 40 --calls 300

Prints one JSON line per cell: threads, competitors, prior step ms and act ms (medians,
wall clock: contention is what is measured), and the thread count didi's default picks.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import time


def _spin(stop: mp.synchronize.Event) -> None:
    while not stop.is_set():
        sum(i * i for i in range(10_000))


def _cell(threads: int, steps: int, calls: int, queue: mp.Queue) -> None:  # type: ignore[type-arg]
    import torch

    from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
    from didi_cli.models.skills import SkillPolicy
    from didi_cli.runtime import thread_choice
    from didi_cli.skills.config import SkillConfig

    torch.set_num_threads(threads)
    config = PriorConfig()
    prior = DiffusionPrior(5, 2, config)
    optim = torch.optim.Adam(prior.parameters(), lr=config.learning_rate)
    x0 = torch.randn(config.batch_size, config.horizon, 7)
    step_ms = []
    for i in range(steps + 5):
        t = time.perf_counter()
        loss = prior.loss(x0)
        optim.zero_grad()
        loss.backward()
        optim.step()
        if i >= 5:
            step_ms.append(1e3 * (time.perf_counter() - t))
    c = SkillConfig()
    policy = SkillPolicy(
        5,
        2,
        num_skills=c.skills,
        horizon=config.horizon,
        channels=c.channels,
        dim_mults=c.dim_mults,
    ).eval()
    obs, z = torch.randn(1, 5), torch.eye(c.skills)[:1]
    act_ms = []
    with torch.no_grad():
        for i in range(calls + 20):
            t = time.perf_counter()
            policy(obs, z)
            if i >= 20:
                act_ms.append(1e3 * (time.perf_counter() - t))
    queue.put(
        {
            "threads": threads,
            "prior_step_ms": round(statistics.median(step_ms), 2),
            "act_ms": round(statistics.median(act_ms), 3),
            "default_threads": thread_choice(None)[0],
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    cpus = len(os.sched_getaffinity(0))
    parser.add_argument("--threads", type=int, nargs="*", default=list(range(1, cpus + 1)))
    parser.add_argument("--competitors", type=int, nargs="*", default=[0, cpus])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--calls", type=int, default=300)
    args = parser.parse_args()
    ctx = mp.get_context("spawn")
    for competitors in args.competitors:
        stop = ctx.Event()
        busy = [ctx.Process(target=_spin, args=(stop,)) for _ in range(competitors)]
        for p in busy:
            p.start()
        time.sleep(2.0 if competitors else 0.0)  # let the load average see them
        try:
            for threads in args.threads:
                queue: mp.Queue = ctx.Queue()  # type: ignore[type-arg]
                cell = ctx.Process(target=_cell, args=(threads, args.steps, args.calls, queue))
                cell.start()
                cell.join()
                if cell.exitcode != 0:
                    raise SystemExit(f"the cell at {threads} threads failed (exit {cell.exitcode})")
                row = queue.get()
                print(json.dumps({"competitors": competitors, **row}), flush=True)
        finally:
            stop.set()
            for p in busy:
                p.join()


if __name__ == "__main__":
    main()
