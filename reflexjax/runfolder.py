"""A run's output folder: one writer at a time, no silent restart over an old run, atomic and healable files.

* :func:`claim` takes the folder's lock (``.lock``, an ``flock`` held for the life of the process, released by
  the kernel even on ``kill -9``), refuses to start over a run without ``resume`` and, with ``overwrite``,
  moves the old run aside to ``FOLDER.old-K`` (never deletes it).
* :func:`write_text` replaces a file atomically; :func:`append_line` appends one log line. File-system
  failures (read-only, full disk, name too long, a file where a folder belongs) are one-line
  :class:`~reflexjax.errors.UserError` messages.
* :func:`trim_log` makes ``log.jsonl`` agree with a checkpoint: complete lines up to its generation are kept,
  a partial or damaged line and lines past the checkpoint are dropped (they are recomputed on resume).
"""

from __future__ import annotations

import datetime
import errno
import json
import os
import socket
import sys
import tempfile
from pathlib import Path
from typing import Any

from reflexjax.errors import UserError

LOCK_NAME = ".lock"
#: Files whose presence makes a folder hold a run (``optimize`` writes them).
RUN_FILES = ("log.jsonl", "checkpoints", "config.json", "best_params.json", "summary.json", "error.txt")

_REASONS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.EROFS: "read-only file system",
    errno.ENAMETOOLONG: "file name too long",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.ENOTDIR: "a path component is a file, not a folder",
    errno.EEXIST: "it exists",
    errno.EISDIR: "it is a folder",
    errno.EIO: "input/output error",
}


def reason(err: BaseException) -> str:
    """A short reason for an OS error (``the disk is full``, ``read-only file system`` ...)."""
    if isinstance(err, OSError):
        if err.errno in _REASONS:
            return _REASONS[err.errno]
        return err.strerror or str(err)
    return f"{type(err).__name__}: {err}"


class FolderError(UserError):
    """A file-system failure in an output folder (one line, exit 2)."""


def ensure_dir(path: str | Path, what: str = "output folder") -> Path:
    """Create ``path`` (and parents) and check that files can be created in it."""
    p = Path(path)
    try:
        if p.exists() and not p.is_dir():
            raise FolderError(f"{p}: cannot use as the {what}: it is a file")
        p.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FolderError(f"{p}: cannot create the {what} ({reason(err)})") from None
    try:
        fd, tmp = tempfile.mkstemp(prefix=".probe-", dir=p)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise FolderError(f"{p}: cannot write in the {what} ({reason(err)})") from None
    return p


def check_file_target(path: str | Path, what: str = "output file") -> Path:
    """Check that ``path`` can be written (its folder created and writable; the path itself not a folder)."""
    p = Path(path)
    if len(p.name.encode()) > 255:
        raise FolderError(f"{p}: cannot write the {what} (file name too long)")
    ensure_dir(p.parent, "output folder")
    if p.is_dir():
        raise FolderError(f"{p}: cannot write the {what}: it is a folder")
    return p


def write_text(path: str | Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically (a temporary file, then rename), mode 0666 less the umask."""
    p = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, p)
    except OSError as err:
        if tmp is not None:
            _unlink(tmp)
        raise FolderError(f"{p}: cannot write ({reason(err)})") from None


def append_line(path: str | Path, line: str) -> None:
    """Append one line (``line`` + newline) to ``path``; a failure is a :class:`FolderError`."""
    p = Path(path)
    try:
        with p.open("a", encoding="utf-8") as fh:
            fh.write(line + "\n")
    except OSError as err:
        raise FolderError(f"{p}: cannot append to the log ({reason(err)})") from None


def _unlink(path: str | Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# -- the lock ----------------------------------------------------------------------------------------------
_HELD: dict[str, _Lock] = {}


class _Lock:
    """An exclusive ``flock`` on ``FOLDER/.lock``, reentrant within this process."""

    def __init__(self, folder: Path, fd: int | None):
        self.folder, self.fd, self.count = folder, fd, 0

    def release(self) -> None:
        self.count -= 1
        if self.count > 0:
            return
        _HELD.pop(str(self.folder), None)
        if self.fd is not None:
            try:
                os.close(self.fd)  # closing the descriptor drops the flock
            except OSError:
                pass


def _key(folder: Path) -> str:
    return str(folder.resolve())


def lock(folder: str | Path) -> _Lock:
    """Take the lock of ``folder`` (which must exist) for this process; another holder is a one-line error
    that names it. Reentrant: a second call in this process counts up, :meth:`_Lock.release` counts down."""
    folder = Path(folder)
    key = _key(folder)
    held = _HELD.get(key)
    if held is not None:
        held.count += 1
        return held
    try:
        import fcntl
    except ImportError:  # no flock on this platform: no lock
        fcntl = None
    path = folder / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise FolderError(f"{path}: cannot create the lock file ({reason(err)})") from None
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            holder = _holder(fd)
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderError(
                    f"{folder}: in use by {holder}; wait for it to end, stop it, or choose another --out"
                ) from None
            fd = None  # a file system without locks (ENOLCK, EOPNOTSUPP): go on unlocked
            print(
                f"reflexjax: warning: {folder}: the file system has no file locks ({reason(err)}); "
                "nothing stops a second writer",
                file=sys.stderr,
            )
    if fd is not None:
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": " ".join(_argv()),
            "since": datetime.datetime.now().isoformat(timespec="seconds"),
        }
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        except OSError:
            pass  # the lock holds without its label (a full disk)
    lk = _Lock(folder, fd)
    lk.count = 1
    _HELD[key] = lk
    return lk


def _argv() -> list[str]:
    argv = list(sys.argv)
    if argv and argv[0].endswith(("cli.py", "__main__.py", "/reflexjax")):
        argv[0] = "reflexjax"
    return argv


def _holder(fd: int) -> str:
    """The lock holder, as its lock file names it."""
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        cmd = info.get("command", "")
        return (
            f"another reflexjax process (pid {info.get('pid')} on {info.get('host')}, since {info.get('since')}"
            + (f": {cmd}" if cmd else "")
            + ")"
        )
    except (OSError, ValueError, AttributeError):
        return "another reflexjax process"


def release_all() -> None:
    """Drop every lock this process holds (tests)."""
    for lk in list(_HELD.values()):
        lk.count = 1
        lk.release()


# -- runs in a folder ----------------------------------------------------------------------------------------
def run_files(folder: str | Path) -> list[str]:
    """The run files present in ``folder`` (empty: the folder holds no run)."""
    p = Path(folder)
    return [n for n in RUN_FILES if (p / n).exists()] if p.is_dir() else []


def started(folder: str | Path) -> bool:
    """Whether a run in ``folder`` got past its start: a checkpoint (intact or not) or a complete log line."""
    p = Path(folder)
    ck = p / "checkpoints"
    if ck.is_dir() and any(c.name.startswith("gen_") and not c.name.endswith((".tmp", ".del")) for c in ck.iterdir()):
        return True
    return bool(read_log(p / "log.jsonl")[0])


def describe(folder: str | Path) -> str:
    """A few words on the run in ``folder``: its logged generations and whether it finished."""
    p = Path(folder)
    lines, _ = read_log(p / "log.jsonl")
    gens = f"{lines[-1]['generation']} generations logged" if lines else "no generation logged"
    done = ", finished" if (p / "summary.json").exists() else ""
    return gens + done


def claim(folder: str | Path, resume: bool = False, overwrite: bool = False) -> _Lock:
    """Make ``folder`` this process's run folder: create it, lock it, and refuse to start over a run there
    unless ``resume`` (continue it) or ``overwrite`` (move it aside first). Returns the lock."""
    folder = ensure_dir(folder)
    lk = lock(folder)
    try:
        files = run_files(folder)
        if files and not resume:
            if not overwrite:
                raise FolderError(
                    f"{folder}: holds a run ({describe(folder)}); continue it with --resume, or "
                    "start over with --overwrite (moves it aside, deletes nothing)"
                )
            old = move_aside(folder)
            lk.release()
            folder = ensure_dir(folder)
            lk = lock(folder)
            print(f"reflexjax: moved the old run of {folder} to {old}", file=sys.stderr)
    except BaseException:
        lk.release()
        raise
    return lk


def move_aside(folder: Path) -> Path:
    """Rename ``folder`` to the first free ``FOLDER.old-K``; returns the new path."""
    for k in range(1, 10000):
        dest = folder.with_name(f"{folder.name}.old-{k}")
        if not dest.exists():
            try:
                os.rename(folder, dest)
            except OSError as err:
                raise FolderError(f"{folder}: cannot move the old run aside to {dest} ({reason(err)})") from None
            return dest
    raise FolderError(f"{folder}: too many old runs beside it ({folder.name}.old-1 ...)")


# -- the log -------------------------------------------------------------------------------------------------
def read_log(path: str | Path) -> tuple[list[dict[str, Any]], int]:
    """The complete, well-formed records of a JSONL log (each a dict with an integer ``generation``), in order,
    and the number of lines dropped (a partial last line, a damaged line)."""
    recs, bad = _read_log(Path(path))
    return [r for r, _ in recs], bad


def _read_log(p: Path) -> tuple[list[tuple[dict[str, Any], str]], int]:
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        return [], 0
    except OSError as err:
        raise FolderError(f"{p}: cannot read the log ({reason(err)})") from None
    recs, bad = [], 0
    parts = data.split(b"\n")
    tail = parts.pop()  # after the last newline: empty, or a line cut off mid-write
    if tail.strip():
        bad += 1
    for raw in parts:
        if not raw.strip():
            continue
        try:
            text = raw.decode("utf-8")
            rec = json.loads(text)
        except (UnicodeDecodeError, ValueError, RecursionError):
            bad += 1
            continue
        gen = rec.get("generation") if isinstance(rec, dict) else None
        if isinstance(gen, bool) or not isinstance(gen, int):
            bad += 1
            continue
        recs.append((rec, text))
    return recs, bad


def trim_log(path: str | Path, generation: int) -> str | None:
    """Keep the log's complete records up to ``generation`` (the checkpoint's) and drop the rest, atomically;
    returns a one-line note when it dropped a damaged line or lacks generations, else None."""
    p = Path(path)
    if not p.exists():
        return f"{p}: missing; the log restarts at generation {generation + 1}" if generation > 0 else None
    recs, bad = _read_log(p)
    keep = [(r, t) for r, t in recs if r["generation"] <= generation]
    text = "".join(t + "\n" for _, t in keep)
    try:
        same = p.read_text(encoding="utf-8") == text
    except (OSError, UnicodeDecodeError):
        same = False
    if not same:
        write_text(p, text)
    notes = []
    if bad:
        notes.append(f"dropped {bad} partial or damaged line{'s' if bad > 1 else ''}")
    gens = [r["generation"] for r, _ in keep]
    if generation > 0 and gens != list(range(1, generation + 1)):
        notes.append(f"it lacks some of generations 1-{generation}")
    return f"{p}: {'; '.join(notes)}" if notes else None
