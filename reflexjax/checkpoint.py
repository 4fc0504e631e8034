"""A run's checkpoints on disk: ``RUN/checkpoints/gen_G/`` with ``host.json`` (the :class:`RunState`:
generation, restart, population, best so far, ...) and ``state/`` (the strategy state, orbax). Writes are atomic
(a ``.tmp`` folder, then a rename) and keep the last two; reads check that a checkpoint is whole and raise
:class:`DamagedCheckpoint` otherwise. Nothing here knows the optimiser: it stores a RunState and a pytree."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import shutil
import sys
import threading
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax import runfolder as rf

CKPT_DIR = "checkpoints"
CKPT_RE = re.compile(r"gen_(\d{6,})")  # a complete checkpoint's folder name (not .tmp / .del / .damaged)
KEEP = 2  # checkpoints kept per run
#: host.json keys every checkpoint has, with their types
HOST_KEYS = {
    "generation": int,
    "restart": int,
    "population": int,
    "gen_in_restart": int,
    "best_cost": (int, float),
    "best_params": list,
    "wall_s": (int, float),
}


class DamagedCheckpoint(Exception):
    """A checkpoint folder that cannot be read back whole."""


@dataclasses.dataclass(frozen=True)
class RunState:
    """A run's state besides the strategy's (``host.json``); updated with :func:`dataclasses.replace`.

    Optional fields that are None are not written; keys of ``host.json`` that no field names stay in
    ``extra``, and the keys read keep their order (``key_order``), so that a read record writes back unchanged.
    """

    generation: int
    restart: int
    population: int
    gen_in_restart: int
    best_cost: float
    best_params: tuple[float, ...]
    wall_s: float
    best_restart_cost: float = math.inf
    stagnant: int = 0
    restart_small_budget: int = 0
    settings: dict[str, Any] | None = None
    top_params: tuple[tuple[float, ...], ...] | None = None  # the last generation's best three
    mean: tuple[float, ...] | None = None  # the distribution mean after the last generation
    devices: tuple[str, ...] | None = None
    target_generation: int | None = None
    target_wall_s: float | None = None
    objective_changes: tuple[dict[str, Any], ...] | None = None
    config_changes: tuple[dict[str, Any], ...] | None = None
    best_history: tuple[float, ...] | None = None  # best cost so far after each of the last stop_window + 1 gens
    stop_reason: str | None = None  # the convergence rule that ended the run ("sigma", "stalled")
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    key_order: tuple[str, ...] = dataclasses.field(default=(), compare=False, repr=False)

    def to_json(self) -> str:
        """The ``host.json`` text."""
        rec = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name not in ("extra", "key_order") and not (f.default is None and getattr(self, f.name) is None)
        }
        rec |= self.extra
        first = {k: rec[k] for k in self.key_order if k in rec}
        return json.dumps(first | {k: v for k, v in rec.items() if k not in first})

    @classmethod
    def from_json(cls, text: str) -> RunState:
        """The record of a ``host.json`` text; raises :class:`DamagedCheckpoint` if it is not whole."""
        try:
            rec = json.loads(text)
        except (ValueError, RecursionError) as err:
            raise DamagedCheckpoint(f"host.json: {io_reason(err)}") from None
        if not isinstance(rec, dict):
            raise DamagedCheckpoint("host.json is not an object")
        for k, t in HOST_KEYS.items():
            if not isinstance(rec.get(k), t) or isinstance(rec.get(k), bool):
                raise DamagedCheckpoint(f"host.json lacks a valid {k!r}")
        names = {f.name for f in dataclasses.fields(cls)} - {"extra", "key_order"}
        known = {k: v for k, v in rec.items() if k in names}
        try:
            for k in ("best_params", "mean", "devices", "objective_changes", "config_changes", "best_history"):
                if known.get(k) is not None:
                    known[k] = tuple(known[k])
            if known.get("top_params") is not None:
                known["top_params"] = tuple(tuple(p) for p in known["top_params"])
        except TypeError:
            raise DamagedCheckpoint(f"host.json has a malformed {k!r}") from None
        extra = {k: v for k, v in rec.items() if k not in names}
        return cls(**known, extra=extra, key_order=tuple(rec))


def folders(run_dir: Path) -> list[Path]:
    """Complete checkpoint folders of ``run_dir``, newest first (whether intact is checked on loading)."""
    d = run_dir / CKPT_DIR
    if not d.is_dir():
        return []
    return sorted(
        (p for p in d.iterdir() if CKPT_RE.fullmatch(p.name) and p.is_dir()),
        key=lambda p: int(p.name[4:]),
        reverse=True,
    )


def latest(run_dir: Path) -> Path | None:
    """The newest checkpoint folder with a host.json, or None."""
    cands = [p for p in folders(run_dir) if (p / "host.json").is_file()]
    return cands[0] if cands else None


def save(run_dir: Path, run: RunState, state: Any) -> None:
    """Write ``checkpoints/gen_G`` (G = ``run.generation``) atomically and keep the last :data:`KEEP`; a
    failure (full disk, read-only) is one line (:class:`~reflexjax.runfolder.FolderError`) and leaves the
    previous checkpoints intact."""
    import orbax.checkpoint as ocp

    d = run_dir / CKPT_DIR
    g = run.generation
    target = (d / f"gen_{g:06d}").resolve()
    tmp = target.with_name(target.name + ".tmp")
    quiet = Quiet()
    try:
        d.mkdir(parents=True, exist_ok=True)
        for junk in [*d.glob("gen_*.tmp"), *d.glob("gen_*.del")]:  # left by a crash
            shutil.rmtree(junk, ignore_errors=True)
        with quiet:
            ckptr = ocp.StandardCheckpointer()
            ckptr.save(tmp / "state", jax.tree.map(np.asarray, state))
            ckptr.wait_until_finished()
        (tmp / "host.json").write_text(run.to_json())
        swapped = target.with_name(target.name + ".del")
        if target.exists():  # the same generation saved again (a resumed or stopped run): swap, never a gap
            target.rename(swapped)
        tmp.rename(target)
        shutil.rmtree(swapped, ignore_errors=True)
    except Exception as err:  # noqa: BLE001 - orbax wraps OSError in its own types
        quiet.keep()  # orbax's background threads go on reporting the failure: not on the user's terminal
        shutil.rmtree(tmp, ignore_errors=True)
        last = latest(run_dir)
        keep = f"the checkpoint of generation {int(last.name[4:])} is intact" if last else "no checkpoint yet"
        raise rf.FolderError(
            f"{d}: cannot write the checkpoint of generation {g} ({io_reason(err)}); "
            f"{keep}; fix that and continue with --resume"
        ) from None
    for old in folders(run_dir)[KEEP:]:
        gone = old.with_name(old.name + ".del")
        try:
            old.rename(gone)
        except OSError:
            continue
        shutil.rmtree(gone, ignore_errors=True)


def read_host(path: Path) -> RunState:
    """The run state of checkpoint ``path``; raises :class:`DamagedCheckpoint` if it is not whole."""
    try:
        text = (path / "host.json").read_text()
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise DamagedCheckpoint(f"host.json: {io_reason(err)}") from None
    run = RunState.from_json(text)
    if run.generation != int(path.name[4:]):
        raise DamagedCheckpoint(f"host.json is of generation {run.generation}")
    return run


def restore_state(path: Path, like: Any) -> Any:
    """The strategy state of checkpoint ``path``, shaped like the pytree ``like``; raises
    :class:`DamagedCheckpoint`."""
    import orbax.checkpoint as ocp

    abstract = jax.tree.map(lambda a: jax.ShapeDtypeStruct(np.shape(a), np.asarray(a).dtype), like)
    try:
        state = ocp.StandardCheckpointer().restore(path.resolve() / "state", abstract)
    except Exception as err:  # noqa: BLE001 - orbax/tensorstore raise many types for a damaged file
        raise DamagedCheckpoint(f"state: {io_reason(err)}") from None
    return jax.tree.map(jnp.asarray, state)


class Quiet:
    """Silence orbax's own reports (absl log records, exceptions of its background threads) while it saves;
    :meth:`keep` leaves them silenced after a failed save, which the caller reports in one line."""

    def __init__(self) -> None:
        self._kept = False

    def __enter__(self) -> Quiet:
        self._log = logging.getLogger("absl")
        self._level = self._log.level
        self._log.setLevel(logging.CRITICAL)
        self._hooks = (sys.unraisablehook, threading.excepthook)
        sys.unraisablehook = lambda *_: None
        threading.excepthook = lambda *_: None
        return self

    def __exit__(self, exc_type, *_: Any) -> None:
        if exc_type is None and not self._kept:
            self._log.setLevel(self._level)
            sys.unraisablehook, threading.excepthook = self._hooks

    def keep(self) -> None:
        self._kept = True


def io_reason(err: BaseException) -> str:
    """The OS error behind ``err`` (orbax and tensorstore wrap it), in a few words."""
    seen = err
    for _ in range(8):
        if isinstance(seen, OSError):
            return rf.reason(seen)
        nxt = seen.__cause__ or seen.__context__
        if nxt is None:
            break
        seen = nxt
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    for needle, why in (
        ("No space left", "the disk is full"),
        ("Read-only file system", "read-only file system"),
        ("Disk quota", "the disk quota is exhausted"),
        ("name too long", "file name too long"),
    ):
        if needle in str(err):
            return why
    return text[:200]
