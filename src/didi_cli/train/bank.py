"""The bank of prior samples a DIDI run pulls its skills toward, kept once drawn.

Every skills run on one prior (seeds, baselines, a comparison) would otherwise draw the
same bank again (results/runtime.md times the saving). A drawn bank is kept in the store
under ``.banks/``, keyed by everything it depends on: the prior (its manifest's digest, which
pins its weights), the start states it chooses from, how many it keeps, the seed, the
samples per state, the DDIM steps and the device type. A second run with the same key
loads it instead of drawing it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import uuid
from collections.abc import Callable
from pathlib import Path

import torch

from didi_cli.progress import phase
from didi_cli.train import distributed
from didi_cli.version import __version__

Bank = tuple[torch.Tensor, torch.Tensor]  # (count start states, (count, S, H, D) samples)
FORMAT = 2  # bumped when what a bank holds, or how it is drawn, changes


class BankCache:
    """Banks of one prior, in ``directory`` (None: nothing kept, every bank drawn)."""

    def __init__(self, directory: Path | None, prior_digest: str) -> None:
        self.directory, self.prior_digest = directory, prior_digest

    def key(self, starts: torch.Tensor, **settings: int | str) -> str:
        digest = hashlib.sha256()
        # didi's version too: a change to how the prior samples must not reuse old banks
        facts = [FORMAT, __version__, self.prior_digest, settings]
        digest.update(json.dumps(facts, sort_keys=True).encode())
        # the buffer itself, hashed in place (tobytes would copy every start state)
        digest.update(starts.detach().to("cpu", torch.float32).contiguous().numpy().data)
        return digest.hexdigest()[:32]

    def fetch(self, key: str, draw: Callable[[], Bank], device: torch.device) -> Bank:
        """The bank of ``key``: loaded when kept, else drawn and kept."""
        path = self.directory / f"{key}.pt" if self.directory is not None else None
        # in a distributed run rank 0 decides, since every rank must join a draw
        usable = path is not None and distributed.agree(
            lambda: path.is_file() and self._load(path, torch.device("cpu")) is not None
        )
        if usable and path is not None:
            kept = self._load(path, device)
            if kept is not None:
                with phase("prior samples (kept from an earlier run)", 1) as advance:
                    advance(1)
                return kept
        bank = draw()
        if path is not None and distributed.world().main:
            self._keep(path, bank)
        return bank

    @staticmethod
    def _load(path: Path, device: torch.device) -> Bank | None:
        """A kept bank, or None where it cannot be read (then it is drawn again)."""
        try:
            state = torch.load(path, map_location=device, weights_only=True)
            chosen, bank = state["starts"], state["bank"]
        except Exception:  # a damaged or foreign file: draw the bank again, overwrite it
            return None
        if not (isinstance(chosen, torch.Tensor) and isinstance(bank, torch.Tensor)):
            return None
        if bank.ndim != 4 or chosen.ndim != 2 or len(chosen) != len(bank):
            return None
        return chosen, bank

    @staticmethod
    def _keep(path: Path, bank: Bank) -> None:
        """Written aside and renamed into place, so a reader sees a whole bank or none; a
        store that cannot take it (read-only, full) only loses the saving."""
        tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"starts": bank[0].cpu(), "bank": bank[1].cpu()}, tmp)
            os.replace(tmp, path)
        except (OSError, RuntimeError):  # torch reports a full disk as a RuntimeError
            pass
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
