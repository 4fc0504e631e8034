"""Videos of recorded rollouts: replay ``Trace.qpos`` with C MuJoCo's offscreen renderer into an MP4.

MuJoCo fixes its OpenGL backend when ``mujoco`` is first imported (``MUJOCO_GL``), and this process has
already imported it, so every backend attempt runs in a fresh worker process
(``python -m reflexjax.render _worker JOB``) with ``MUJOCO_GL`` / ``PYOPENGL_PLATFORM`` set. Backends
are tried in the order ``$MUJOCO_GL`` (when set), ``egl``, ``osmesa``; if none can create a context,
:class:`RenderUnavailable` says what was tried and which system packages provide the backends.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reflexjax.errors import UserError

#: backends tried after ``$MUJOCO_GL``, in order
DEFAULT_BACKENDS: tuple[str, ...] = ("egl", "osmesa")
#: Debian/Ubuntu packages that provide each headless backend
GL_PACKAGES: dict[str, str] = {
    "egl": "libegl1 libgl1 (+ libegl-mesa0 libgl1-mesa-dri for the software rasteriser)",
    "osmesa": "libosmesa6",
    "glfw": "libglfw3 and a running X display",
}
_GL_OK = "reflexjax-render: GL context ok"  # printed by the worker once its context exists
_GL_FAIL_RC = 3  # worker exit code: no GL context with this backend
CAMERA = "track"  # trunk-tracking camera of mjcf/human*.xml


class RenderUnavailable(UserError):
    """No OpenGL backend could create an offscreen context on this machine."""


class RenderError(UserError):
    """A GL context existed but rendering or MP4 encoding failed."""


@dataclasses.dataclass(frozen=True)
class RenderInfo:
    """Where a video went and how it was made."""

    path: Path
    backend: str
    frames: int
    fps: int
    width: int
    height: int
    seconds: float  # wall time of the successful worker

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["path"] = str(self.path)
        return d


def gl_backends() -> list[str]:
    """Backends to try: ``$MUJOCO_GL`` first (if set), then :data:`DEFAULT_BACKENDS`."""
    first = os.environ.get("MUJOCO_GL", "").strip().lower()
    order = ([first] if first else []) + list(DEFAULT_BACKENDS)
    return list(dict.fromkeys(order))


def frame_indices(t: np.ndarray, fps: int) -> np.ndarray:
    """Rows of a record with times ``t`` nearest to a ``fps`` frame clock starting at ``t[0]``."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=int)
    n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    clock = t[0] + np.arange(n) / fps
    idx = np.clip(np.searchsorted(t, clock), 0, len(t) - 1)
    prev = np.clip(idx - 1, 0, len(t) - 1)
    take_prev = np.abs(t[prev] - clock) < np.abs(t[idx] - clock)
    return np.where(take_prev, prev, idx)


def render_trace(
    body: Any,
    trace: Any,
    out_path: str | os.PathLike[str],
    fps: int = 30,
    width: int = 640,
    height: int = 480,
    backends: Sequence[str] | None = None,
    camera: str = CAMERA,
) -> RenderInfo:
    """Replay ``trace.qpos`` (rows at ``trace.t``) of ``body`` (a :class:`~reflexjax.body.Body`) into an MP4.

    Raises :class:`RenderUnavailable` when no backend in ``backends`` (default :func:`gl_backends`) can
    create an offscreen GL context, :class:`RenderError` when rendering or encoding fails.
    """
    if fps < 1 or width < 16 or height < 16:
        raise UserError(f"render: need fps >= 1 and at least 16x16 pixels, got {fps} fps {width}x{height}")
    t = np.asarray(trace.t, dtype=float).reshape(-1)
    qpos = np.asarray(trace.qpos, dtype=float)
    keep = np.all(np.isfinite(qpos), axis=1)
    t, qpos = t[keep], qpos[keep]
    if len(t) == 0:
        raise RenderError("render: the trace has no finite qpos rows")
    rows = qpos[frame_indices(t, fps)]
    out = Path(out_path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{out.parent}: cannot create the output folder ({err.strerror or err})") from None
    tried: list[str] = []
    import mujoco

    with tempfile.TemporaryDirectory(prefix="reflexjax-render-") as tmp:
        model_path = Path(tmp) / "model.mjb"
        mujoco.mj_saveModel(body.mj_model, str(model_path), None)
        np.save(Path(tmp) / "qpos.npy", rows)
        job = {
            "model": str(model_path),
            "qpos": str(Path(tmp) / "qpos.npy"),
            "out": str(out.resolve()),
            "fps": fps,
            "width": width,
            "height": height,
            "camera": camera,
        }
        job_path = Path(tmp) / "job.json"
        job_path.write_text(json.dumps(job))
        for backend in backends if backends is not None else gl_backends():
            t0 = time.perf_counter()
            rc, log = _run_worker(backend, job_path, timeout=120 + 2 * len(rows))
            if rc == 0:
                return RenderInfo(
                    path=out,
                    backend=backend,
                    frames=len(rows),
                    fps=fps,
                    width=width,
                    height=height,
                    seconds=time.perf_counter() - t0,
                )
            if _GL_OK in log:  # the context worked: a real rendering/encoding failure
                raise RenderError(f"render with MUJOCO_GL={backend} failed: {_last_line(log)}")
            tried.append(f"{backend} ({_missing_library(backend) or _last_line(log)})")
    need = "; ".join(f"{b}: {GL_PACKAGES[b]}" for b in DEFAULT_BACKENDS)
    raise RenderUnavailable(
        f"no OpenGL backend for offscreen rendering; tried MUJOCO_GL = {', '.join(tried) or 'nothing'}. "
        f"Install one (Debian/Ubuntu packages: {need})"
    )


def _run_worker(backend: str, job_path: Path, timeout: float) -> tuple[int, str]:
    """Run the worker for one backend; returns (exit code, its stderr + stdout)."""
    env = dict(os.environ)
    env["MUJOCO_GL"] = backend
    env.pop("PYOPENGL_PLATFORM", None)
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    env.setdefault("JAX_PLATFORMS", "cpu")  # the worker never computes with JAX
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        # close_fds=False lets CPython use posix_spawn (no fork of this multithreaded JAX process);
        # its own descriptors are non-inheritable anyway (PEP 446)
        p = subprocess.run(
            [sys.executable, "-m", "reflexjax.render", "_worker", str(job_path)],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
            close_fds=False,
        )
    except subprocess.TimeoutExpired:
        return 124, f"timed out after {timeout:.0f} s"
    signal = f"\nkilled by signal {-p.returncode}" if p.returncode < 0 else ""
    return p.returncode, (p.stderr or "") + (p.stdout or "") + signal


def _missing_library(backend: str) -> str | None:
    """'libX not found' when the shared library a headless backend loads is absent, else None."""
    import ctypes.util

    lib = {"egl": "EGL", "osmesa": "OSMesa"}.get(backend)
    return f"lib{lib}.so not found" if lib and ctypes.util.find_library(lib) is None else None


def _last_line(log: str) -> str:
    lines = [ln.strip() for ln in log.strip().splitlines() if ln.strip() and ln.strip() != _GL_OK]
    return lines[-1][:300] if lines else "no output"


def _worker(job_path: str) -> int:
    """Worker process body: create the GL context, render every qpos row, encode the MP4."""
    job = json.loads(Path(job_path).read_text())
    import mujoco

    model = mujoco.MjModel.from_binary_path(job["model"])
    w, h = int(job["width"]), int(job["height"])
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), w)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), h)
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height=h, width=w)
    except Exception as err:  # any failure here means this backend cannot give us a context
        print(f"{type(err).__name__}: {err}".replace("\n", " "), file=sys.stderr)
        return _GL_FAIL_RC
    print(_GL_OK, file=sys.stderr, flush=True)
    cam: int | mujoco.MjvCamera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, job["camera"])
    free = None
    if cam < 0:  # no tracking camera in this model: a free camera that looks at the trunk
        free = mujoco.MjvCamera()
        free.type = mujoco.mjtCamera.mjCAMERA_FREE
        free.distance, free.azimuth, free.elevation = 3.5, 90.0, -10.0
        cam = free
    import imageio.v2 as iio

    rows = np.load(job["qpos"])
    writer = iio.get_writer(
        job["out"], fps=int(job["fps"]), codec="libx264", quality=7, macro_block_size=8, ffmpeg_log_level="error"
    )
    try:
        for q in rows:
            data.qpos[:] = q
            data.qvel[:] = 0.0
            mujoco.mj_forward(model, data)
            if free is not None:
                free.lookat[:] = data.subtree_com[1]
            renderer.update_scene(data, camera=cam)
            writer.append_data(renderer.render())
    finally:
        writer.close()
        renderer.close()
    return 0


def render_command(params: str, out: str, config: str | None, duration: float | None) -> int:
    """``reflexjax render PARAMS --out OUT``: simulate ``duration`` s and write the video.

    ``params`` is a parameter file or a run directory, with the config chosen as in
    :func:`reflexjax.evaluate.load_run`. ``out`` ending in ``.mp4`` is the file, otherwise a folder
    that receives ``walk.mp4``.
    """
    from reflexjax.evaluate import load_run, run_trace

    raw, cfg, _ = load_run(params, config)
    res = run_trace(cfg, raw, duration)
    path = Path(out) if str(out).lower().endswith(".mp4") else Path(out) / "walk.mp4"
    info = render_trace(res.rollout.body, res.trace, path)
    print(
        f"wrote {info.path} ({info.frames} frames at {info.fps} fps, {info.width}x{info.height}, "
        f"MUJOCO_GL={info.backend}, {info.seconds:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "_worker":
        sys.exit(_worker(sys.argv[2]))
    print("usage: python -m reflexjax.render _worker JOB.json (internal: use `reflexjax render`)", file=sys.stderr)
    sys.exit(2)
