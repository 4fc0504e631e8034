"""Runs that nothing can destroy (issue 24): the run folder is a run's home (lock, no silent restart, names
inside it), resume heals damaged files, every number is validated, file-system failures and signals give one
line, and kill -9 at random moments of a smoke run resumes to the uninterrupted result."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, call_cli, run_cli

from reflexjax import params as prm
from reflexjax import runfolder as rf
from reflexjax.errors import UserError

SMOKE = ROOT / "experiments" / "smoke" / "smoke.toml"
#: log and summary fields that hold wall-clock times (they differ between runs by nature)
TIMING = {"wall_s", "steps_per_s", "wall_time_s", "final_selection_s"}


def _one_line_exit_2(r, *needles: str) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` (but the lock) with its bytes and modification time."""
    return {
        str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != rf.LOCK_NAME
    }


def _log(folder: Path) -> list[dict]:
    return [
        {k: v for k, v in json.loads(ln).items() if k not in TIMING}
        for ln in (folder / "log.jsonl").read_text().splitlines()
    ]


def _summary(folder: Path) -> dict:
    return {k: v for k, v in json.loads((folder / "summary.json").read_text()).items() if k not in TIMING}


def _assert_same_result(ref: Path, other: Path) -> None:
    assert _log(other) == _log(ref)
    assert (other / "best_params.json").read_bytes() == (ref / "best_params.json").read_bytes()
    assert _summary(other) == _summary(ref)


def _catches_sigterm(pid: int) -> bool:
    """Whether process `pid` has a handler for SIGTERM (Linux: the SigCgt mask of /proc/PID/status)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next(int(ln.split()[1], 16) for ln in text.splitlines() if ln.startswith("SigCgt:"))
    return bool(mask >> (signal.SIGTERM - 1) & 1)


def _popen(*args: str) -> subprocess.Popen:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen(
        [sys.executable, "-m", "reflexjax.cli", *args],
        cwd=str(ROOT),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.fixture(scope="module")
def reference(smoke_cfg, smoke_rollout, tmp_path_factory):
    """An uninterrupted smoke run (2 generations, as `reflexjax optimize experiments/smoke/smoke.toml` runs it), its
    wall time, and its Optimizer (whose compiled generation later tests reuse by pointing ``out`` elsewhere)."""
    from reflexjax.optimize import Optimizer

    out = tmp_path_factory.mktemp("ref") / "run"
    opt = Optimizer(smoke_cfg, out, rollout=smoke_rollout[0])
    t0 = time.perf_counter()
    opt.run(progress=False)
    return out, time.perf_counter() - t0, opt


# -- the run folder --------------------------------------------------------------------------------------------
def test_rerun_without_resume_refuses_and_keeps_every_file(reference):
    out = reference[0]
    before = _snapshot(out)
    r = call_cli("optimize", str(SMOKE), "--out", str(out))
    _one_line_exit_2(r, str(out), "holds a run", "--resume", "--overwrite")
    assert _snapshot(out) == before


def test_overwrite_moves_the_old_run_aside(tmp_path):
    d = tmp_path / "run"
    (d / "checkpoints" / "gen_000001").mkdir(parents=True)
    (d / "log.jsonl").write_text('{"generation": 1}\n')
    before = _snapshot(d)
    with pytest.raises(UserError, match="holds a run"):
        rf.claim(d)
    lk = rf.claim(d, overwrite=True)
    lk.release()
    assert _snapshot(tmp_path / "run.old-1") == before and rf.run_files(d) == []
    r = call_cli("optimize", str(SMOKE), "--out", str(d), "--resume", "--overwrite")
    _one_line_exit_2(r, "exclude each other")


def test_busy_out_exits_2_naming_the_holder(tmp_path):
    d = tmp_path / "busy"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from reflexjax import runfolder as rf; "
            f"rf.claim({str(d)!r}); print('held', flush=True); time.sleep(60)",
        ],
        cwd=str(ROOT),
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        line = _one_line_exit_2(call_cli("optimize", str(SMOKE), "--out", str(d)), "in use by", f"pid {holder.pid}")
        assert "another --out" in line
    finally:
        holder.kill()
        holder.wait()
    rf.claim(d).release()  # the kernel dropped the dead holder's lock


@pytest.mark.parametrize("name", ["../escape", "a/b", "..", ".hidden", ""])
def test_run_names_stay_inside_their_folder(tmp_path, name):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMOKE.read_text().replace('name = "smoke"', f"name = {json.dumps(name)}"))
    _one_line_exit_2(call_cli("optimize", str(cfg)), "[run] name")


# -- resume that heals -----------------------------------------------------------------------------------------
@pytest.fixture
def copy_of(reference, tmp_path):
    dest = tmp_path / "run"
    shutil.copytree(reference[0], dest, ignore=shutil.ignore_patterns(rf.LOCK_NAME))
    return dest


def _optimizer(cfg, out, smoke_rollout):
    from reflexjax.optimize import Optimizer

    return Optimizer(cfg, out, rollout=smoke_rollout[0])


@pytest.mark.parametrize("damage", ["empty host.json", "truncated host.json", "truncated state"])
def test_damaged_newest_checkpoint_falls_back(copy_of, smoke_cfg, smoke_rollout, capsys, damage):
    newest = copy_of / "checkpoints" / "gen_000002"
    if damage == "empty host.json":
        (newest / "host.json").write_text("")
    elif damage == "truncated host.json":
        (newest / "host.json").write_text((newest / "host.json").read_text()[:100])
    else:
        for f in (p for p in (newest / "state").rglob("*") if p.is_file() and p.stat().st_size > 0):
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    opt = _optimizer(smoke_cfg, copy_of, smoke_rollout)
    host, _ = opt.start(resume=True)
    opt.release()
    assert host.generation == 1
    err = capsys.readouterr().err
    assert "gen_000002 is damaged" in err and len([ln for ln in err.splitlines() if "damaged" in ln]) == 1
    assert (copy_of / "checkpoints" / "gen_000002.damaged").is_dir()  # set aside, not deleted
    assert [r["generation"] for r in _log(copy_of)] == [1]  # the log agrees with the checkpoint


def test_damaged_checkpoint_and_partial_log_line_resume_to_the_same_result(reference, copy_of, capsys):
    """A crash leaves an empty host.json in the newest checkpoint and half a line in the log: the resume goes
    back to the intact generation-1 checkpoint, reruns generation 2 and gives the uninterrupted result."""
    (copy_of / "checkpoints" / "gen_000002" / "host.json").write_text("")
    with (copy_of / "log.jsonl").open("a") as f:
        f.write('{"generation": 3, "best": 1000')
    for name in ("best_params.json", "summary.json"):
        (copy_of / name).unlink()
    opt = reference[2]
    opt.out = copy_of  # the compiled generation of the reference run
    res = opt.run(resume=True, progress=False)
    assert res["generations"] == 2
    err = capsys.readouterr().err
    assert "gen_000002 is damaged" in err and "partial or damaged line" in err
    _assert_same_result(reference[0], copy_of)


def test_resume_without_any_intact_checkpoint_refuses_and_keeps_the_log(copy_of, smoke_cfg, smoke_rollout):
    shutil.rmtree(copy_of / "checkpoints")
    (copy_of / "checkpoints").mkdir()
    log = (copy_of / "log.jsonl").read_bytes()
    opt = _optimizer(smoke_cfg, copy_of, smoke_rollout)
    with pytest.raises(UserError, match="no intact checkpoint.*--overwrite"):
        opt.start(resume=True)
    opt.release()
    assert (copy_of / "log.jsonl").read_bytes() == log


@pytest.mark.parametrize(
    "section, key, value", [("optimizer", "population", 6), ("run", "seed", 7), ("optimizer", "strategy", "sep_cma_es")]
)
def test_resume_refuses_changed_shape_settings(copy_of, smoke_cfg, smoke_rollout, section, key, value):
    from reflexjax.config import override

    cfg = override(smoke_cfg, section, **{key: value})
    opt = _optimizer(cfg, copy_of, smoke_rollout)
    with pytest.raises(UserError, match=f"cannot resume with changed {key}"):
        opt.start(resume=True)
    opt.release()


def test_resume_refuses_changed_dimensions(copy_of, smoke_cfg, smoke_rollout):
    from reflexjax.config import override

    opt = _optimizer(override(smoke_cfg, "controller", asymmetric=True), copy_of, smoke_rollout)
    with pytest.raises(UserError, match="dimensions 82 -> 164"):
        opt.start(resume=True)
    opt.release()


def test_resume_records_other_setting_changes(copy_of, smoke_cfg, smoke_rollout, capsys):
    from reflexjax.config import override

    opt = _optimizer(override(smoke_cfg, "optimizer", sigma0=0.1), copy_of, smoke_rollout)
    host, _ = opt.start(resume=True)
    opt.release()
    assert host.config_changes == ({"generation": 2, "changed": {"optimizer.sigma0": [0.05, 0.1]}},)
    assert "optimizer.sigma0 0.05 -> 0.1" in capsys.readouterr().err


def test_trim_log(tmp_path):
    p = tmp_path / "log.jsonl"
    p.write_text('{"generation": 1}\n{"generation": 2}\nnot json\n{"generation": 3}\n{"generation": 4, "be')
    note = rf.trim_log(p, 3)
    assert p.read_text() == '{"generation": 1}\n{"generation": 2}\n{"generation": 3}\n'
    assert "dropped 2 partial or damaged lines" in note
    assert rf.trim_log(p, 2) is None and p.read_text().count("\n") == 2


# -- file-system failures ----------------------------------------------------------------------------------------
def test_full_disk_at_a_checkpoint_keeps_the_last_one(tmp_path, smoke_cfg, smoke_rollout, monkeypatch):
    import orbax.checkpoint as ocp

    opt = _optimizer(smoke_cfg, tmp_path / "run", smoke_rollout)
    host, state = opt.start()

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ocp.StandardCheckpointer, "save", full)
    with pytest.raises(UserError, match="the disk is full.*generation 0 is intact.*--resume"):
        opt.save_checkpoint(dataclasses.replace(host, generation=1), state)
    monkeypatch.undo()
    opt.release()
    assert [p.name for p in (tmp_path / "run" / "checkpoints").iterdir()] == ["gen_000000"]
    assert opt.load_checkpoint(tmp_path / "run" / "checkpoints" / "gen_000000")[0].generation == 0


def test_full_disk_in_the_log_is_one_line(tmp_path, monkeypatch):
    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "open", full)
    with pytest.raises(UserError, match="log.jsonl: cannot append to the log \\(the disk is full\\)"):
        rf.append_line(tmp_path / "log.jsonl", "{}")


def test_out_that_is_a_file_or_too_long(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    _one_line_exit_2(call_cli("optimize", str(SMOKE), "--out", str(f)), "it is a file")
    _one_line_exit_2(call_cli("optimize", str(SMOKE), "--out", str(tmp_path / ("a" * 300))), "file name too long")
    _one_line_exit_2(call_cli("report", str(SMOKE), "--out", str(f)), "it is a file")


def test_read_only_out_is_found_before_any_compute(tmp_path, monkeypatch):
    import tempfile

    def ro(*_a, **_k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", ro)
    params = tmp_path / "p.json"
    params.write_text(json.dumps(list(prm.default_raw())))
    t0 = time.perf_counter()
    for cmd in (
        ("render", str(params), "--out", str(tmp_path / "v")),
        ("report", str(params), "--out", str(tmp_path / "r")),
        ("optimize", str(SMOKE), "--out", str(tmp_path / "o")),
        ("demo", "--out", str(tmp_path / "d")),
    ):
        _one_line_exit_2(call_cli(*cmd), "read-only file system")
    assert time.perf_counter() - t0 < 10


def test_best_params_is_world_readable(tmp_path):
    prm.save_json(tmp_path / "p.json", prm.default_raw())
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "p.json").stat().st_mode & 0o777 == 0o666 & ~mask


# -- validation ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text, needle",
    [
        ("[evaluation]\nv_tgt = nan\n", "[evaluation] v_tgt"),
        ("[optimizer]\nsigma0 = inf\n", "[optimizer] sigma0"),
        ("[initial]\nknee_L = nan\n", "[initial] knee_L"),
        ("[initial]\nhip_R = 500.0\n", "[initial] hip_R"),
        ("[initial]\nball_x = 1e300\n", "[initial] ball_x"),
        ("[terrain]\nkind = 'rough'\nrough_length = inf\n", "[terrain] rough_length"),
        ("[run]\nseed = 18446744073709551616\n", "[run] seed"),
        ("[run]\nseed = 4294967296\n", "[run] seed"),
        ("[run]\nseed = -1\n", "[run] seed"),
        ("[evaluation]\nduration = 1e400\n", "[evaluation] duration"),
        ("[optimizer]\npopulation = 1000000000\n", "[optimizer] population"),
        ("[optimizer]\nmax_restarts = 100\n", "[optimizer] max_restarts"),
        ("# nothing but a comment\n", "empty"),
    ],
)
def test_every_number_is_checked(tmp_path, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    _one_line_exit_2(call_cli("optimize", str(cfg), "--out", str(tmp_path / "o")), needle, "bad.toml")
    assert not (tmp_path / "o").exists()


def test_population_beyond_memory_is_refused_before_compile(smoke_rollout):
    from reflexjax.optimize import check_memory

    check_memory(smoke_rollout[0], 8, 1, "x")
    with pytest.raises(UserError, match="worlds per generation need about .* GiB of memory"):
        check_memory(smoke_rollout[0], 2**24 * 64, 1, "x")


@pytest.mark.parametrize("case", ["huge integer", "deep nesting", "duplicate key", "bad meta.config"])
def test_bad_parameter_files(tmp_path, case):
    vals = {n: float(v) for n, v in zip(prm.NAMES, prm.default_raw(), strict=True)}
    doc = json.dumps({"format": prm.FORMAT, "params": vals})
    if case == "huge integer":
        doc = doc.replace(str(vals["G_VAS1"]), "9" * 400, 1)
    elif case == "deep nesting":
        doc = "[" * 100000 + "]" * 100000
    elif case == "duplicate key":
        doc = doc.replace('"G_VAS1":', '"G_VAS1": 1.0, "G_VAS1":', 1)
    else:
        doc = json.dumps({"format": prm.FORMAT, "params": vals, "meta": {"config": {"evaluation": {"v_tgt": 99.0}}}})
    p = tmp_path / "p.json"
    p.write_text(doc)
    needle = {
        "huge integer": "G_VAS1",
        "deep nesting": "nested",
        "duplicate key": "duplicate key 'G_VAS1'",
        "bad meta.config": "v_tgt",
    }[case]
    _one_line_exit_2(call_cli("params", "check", str(p)), needle)
    _one_line_exit_2(call_cli("evaluate", str(p), "--json"), needle)


@pytest.mark.parametrize(
    "args, needle",
    [
        (("evaluate", "P", "--duration", "inf"), "--duration"),
        (("evaluate", "P", "--duration", "1e9"), "(0, 3600]"),
        (("sweep", str(ROOT / "experiments" / "smoke" / "smoke_sweep.toml"), "--generations", "0"), "--generations"),
        (("sweep", str(ROOT / "experiments" / "smoke" / "smoke_sweep.toml"), "--time-limit", "-1"), "--time-limit"),
        (("optimize", str(SMOKE), "--generations", "0"), "generations"),
        (("optimize", str(SMOKE), "--time-limit", "0"), "--time-limit"),
        (("optimize", str(SMOKE), "--time-limit", "nan"), "--time-limit"),
        (("optimize",), "the following arguments are required: config"),
        (("optimize", str(SMOKE), "--generations", "two"), "invalid int value"),
        (("frobnicate",), "invalid choice"),
        ((), "required"),
    ],
)
def test_range_and_usage_errors_are_one_line(tmp_path, args, needle):
    params = tmp_path / "p.json"
    prm.save_json(params, prm.default_raw())
    args = tuple(str(params) if a == "P" else a for a in args)
    _one_line_exit_2(call_cli(*args), needle)


def test_demo_validates_duration_before_creating_its_folder(tmp_path):
    _one_line_exit_2(call_cli("demo", "--out", str(tmp_path / "d"), "--duration", "0"), "--duration")
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("runs", ["runs = [1, 2]", "runs = 3", 'runs = ["a"]'])
def test_sweep_runs_must_be_tables(tmp_path, runs):
    p = tmp_path / "s.toml"
    p.write_text(f"{runs}\n")
    _one_line_exit_2(call_cli("sweep", str(p)), "s.toml")


def test_sweep_rerun_without_resume_refuses(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(f'[sweep]\nout = "{tmp_path / "out"}"\n[[runs]]\nname = "a"\nconfig = "{SMOKE}"\n')
    (tmp_path / "out" / "a").mkdir(parents=True)
    (tmp_path / "out" / "a" / "log.jsonl").write_text('{"generation": 1}\n')
    _one_line_exit_2(call_cli("sweep", str(p)), "out/a: holds a run", "--resume")
    bad = tmp_path / "s2.toml"
    bad.write_text(f'[[runs]]\nname = ".."\nconfig = "{SMOKE}"\n')
    _one_line_exit_2(call_cli("sweep", str(bad)), "name must be a folder name")


# -- signals -----------------------------------------------------------------------------------------------------------
def test_signal_handler_never_raises(monkeypatch):
    from reflexjax.optimize import StopRequest

    exits = []
    monkeypatch.setattr(os, "_exit", exits.append)
    monkeypatch.setattr(os, "write", lambda *_: (_ for _ in ()).throw(OSError(errno.EPIPE, "closed")))
    stop = StopRequest()
    stop._handle(signal.SIGTERM, None)
    assert stop.signal == "SIGTERM" and exits == []
    stop._handle(signal.SIGTERM, None)
    assert exits == [130]


def test_signal_during_final_selection_defers_it(reference, copy_of, smoke_cfg, smoke_rollout):
    from reflexjax.optimize import Interrupted, StopRequest

    (copy_of / "summary.json").unlink()  # a selection still to make (a made one is kept, not made again)
    opt = _optimizer(smoke_cfg, copy_of, smoke_rollout)
    host, state = opt.start(resume=True)
    opt.release()
    stop = StopRequest()
    stop.signal = "SIGTERM"
    with pytest.raises(Interrupted):
        opt.finish(host, state, stop)
    assert not (copy_of / "summary.json").exists()


def test_a_signal_after_the_command_has_finished_keeps_its_exit_status():
    """Once a command has finished, SIGINT / SIGTERM / SIGHUP are ignored rather than left to Python handlers,
    which the interpreter's teardown resets to their default action (the process killed by the signal, rc -15)."""
    code = (
        "import os, signal, sys; from reflexjax import cli; sys.argv = ['reflexjax', 'params', 'show', '--json'];"
        "rc = cli.main(); sys.stdout.flush();"
        "print('IGN', [signal.getsignal(getattr(signal, n)) == signal.SIG_IGN for n in ('SIGINT', 'SIGTERM', 'SIGHUP')]"
        ", file=sys.stderr); os.kill(os.getpid(), signal.SIGTERM); sys.exit(rc)"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code], cwd=str(ROOT), env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "IGN [True, True, True]" in r.stderr
    assert json.loads(r.stdout)  # the command's output, whole


# -- fault injection ---------------------------------------------------------------------------------------------------
def test_kill_9_at_random_moments_then_resume_gives_the_uninterrupted_result(reference, tmp_path):
    """kill -9 at 5 seeded random moments of a smoke run (the first run, then each resume; two of them shortly
    after a generation is logged), two SIGTERMs 0.3 s apart at a random moment of the next resume, and a last
    resume: the same log, best_params.json and summary as the uninterrupted run. While a run holds the folder,
    a second `optimize` on it exits 2 naming it. A process that finishes before its moment (a warm compile cache
    runs it faster than the reference took) leaves the run complete: it starts over in an empty folder, and a
    whole run's time bounds the moments from then on."""
    ref, wall, _ = reference
    wall += 10  # a process's start: imports, the body
    out = tmp_path / "run"
    rng = random.Random(24)
    busy_checked = False
    n_gens = len(_log(ref))
    kills = k = 0
    fresh = True
    while kills < 6 and k < 20:  # 5 kills -9, then the two SIGTERMs (a process that ends first does not count)
        n_logged = len(rf.read_log(out / "log.jsonl")[0])
        p = _popen("optimize", str(SMOKE), "--out", str(out), *([] if fresh else ["--resume"]))
        started_fresh, fresh = fresh, False
        t_start = time.perf_counter()
        t_stop = t_start + rng.uniform(0.5, 0.6 * wall)
        if kills == 5:  # until the CLI's handler is installed a SIGTERM takes its default action (nothing written)
            while not _catches_sigterm(p.pid) and p.poll() is None:
                time.sleep(0.02)
            t_stop = time.perf_counter() + rng.uniform(0.0, max(1.0, 0.6 * wall - 5.0))
        # kills 2 and 4: a random moment within 6 s of the process's first new log line (its generation's
        # checkpoint, the next generation, the final selection), while generations remain
        after_log = rng.uniform(0.0, 6.0) if kills in (1, 3) and n_logged < n_gens else None
        if after_log is not None:
            t_stop = t_start + wall
        k += 1
        while time.perf_counter() < t_stop and p.poll() is None:
            if after_log is not None and len(rf.read_log(out / "log.jsonl")[0]) > n_logged:
                t_stop, after_log = time.perf_counter() + after_log, None
            if not busy_checked and t_stop - time.perf_counter() > 2 and _holds_lock(out, p.pid):
                _one_line_exit_2(call_cli("optimize", str(SMOKE), "--out", str(out)), f"pid {p.pid}", "in use by")
                busy_checked = True
            time.sleep(0.05)
        if p.poll() is not None:  # it finished first: a new run, with moments within the time a whole one took
            _, err = p.communicate()
            assert p.returncode == 0, (p.returncode, err[-3000:])
            if started_fresh:
                wall = min(wall, time.perf_counter() - t_start)
            fresh = (out / "summary.json").exists()
            if fresh:
                shutil.rmtree(out)
            print(f"finished first after {time.perf_counter() - t_start:.1f} s; moments within {0.6 * wall:.1f} s")
            continue
        if kills < 5:
            p.kill()  # SIGKILL: no handler, no cleanup
            p.communicate()
            kills += p.returncode == -signal.SIGKILL
            print(f"kill -9 #{kills} at {t_stop - t_start:.1f} s (rc {p.returncode}): {_state(out)}")
            continue
        p.send_signal(signal.SIGTERM)
        time.sleep(0.3)
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        _, err = p.communicate()
        print(
            f"2 x SIGTERM at {t_stop - t_start:.1f} s (rc {p.returncode}): {_state(out)}; "
            + " | ".join(ln for ln in err.splitlines() if ln.startswith("reflexjax:"))
        )
        assert p.returncode in (0, 130, 143), (p.returncode, err[-3000:])  # never a crash (139) or a traceback
        assert "Traceback" not in err and (p.returncode == 0 or "reflexjax: SIGTERM" in err), err[-3000:]
        kills += 1
    assert kills == 6
    r = run_cli("optimize", str(SMOKE), "--out", str(out), "--resume")
    print(f"last resume (rc {r.returncode}): {_state(out)}")
    assert r.returncode == 0, r.stderr[-3000:]
    _assert_same_result(ref, out)
    assert busy_checked


def _state(out: Path) -> str:
    """The run folder's checkpoints, logged generations and results, in a few words."""
    ck = sorted(p.name for p in (out / "checkpoints").iterdir()) if (out / "checkpoints").is_dir() else []
    recs, bad = rf.read_log(out / "log.jsonl")
    res = [n for n in ("best_params.json", "summary.json") if (out / n).exists()]
    return (
        f"checkpoints {ck or 'none'}, log generations {[r['generation'] for r in recs]}"
        + (f" + {bad} partial line" if bad else "")
        + (f", {' '.join(res)}" if res else "")
    )


def _holds_lock(out: Path, pid: int) -> bool:
    try:
        return json.loads((out / rf.LOCK_NAME).read_text()).get("pid") == pid
    except (OSError, ValueError):
        return False


def test_a_key_the_record_lacks_counts_as_its_default(smoke_cfg, tmp_path):
    """A run recorded before a config key existed resumes without a spurious objective change."""
    from reflexjax.config import override
    from reflexjax.optimize import objective_changes

    rec = smoke_cfg.to_dict()
    del rec["evaluation"]["min_distance"], rec["terrain"]
    (tmp_path / "config.json").write_text(json.dumps(rec))
    assert objective_changes(tmp_path / "config.json", smoke_cfg.to_dict()) == []
    changed = override(smoke_cfg, "evaluation", min_distance=5.0).to_dict()
    assert objective_changes(tmp_path / "config.json", changed) == ["evaluation.min_distance"]


def test_sweep_overwrite_moves_each_old_run_aside(tmp_path, smoke_cfg):
    from reflexjax.sweep import SweepRun, claim_folders

    (tmp_path / "out" / "a").mkdir(parents=True)
    (tmp_path / "out" / "a" / "log.jsonl").write_text('{"generation": 1}\n')
    runs = [SweepRun("a", smoke_cfg, 2), SweepRun("b", smoke_cfg, 2)]
    with pytest.raises(UserError, match="holds a run"):
        claim_folders(runs, tmp_path / "out")
    claim_folders(runs, tmp_path / "out", overwrite=True).release()
    assert (tmp_path / "out" / "a.old-1" / "log.jsonl").is_file() and rf.run_files(tmp_path / "out" / "a") == []


# -- time limit ------------------------------------------------------------------------------------------------
def test_time_limit_checkpoints_and_resume_gives_the_uninterrupted_result(reference, tmp_path, smoke_rollout):
    """``optimize --time-limit``: past the limit the run stops after the current generation with a checkpoint (even
    between two ``checkpoint_every`` checkpoints); ``--resume`` then ends with the uninterrupted run's result."""
    from reflexjax.config import override

    cfg = override(reference[2].cfg, "optimizer", checkpoint_every=5)
    out = tmp_path / "run"
    opt = _optimizer(cfg, out, smoke_rollout)
    res = opt.run(progress=False, time_limit=1e-6)
    assert res == {"interrupted_at": 1, "time_limit_s": 1e-6, "stop_reason": "time-limit"}
    assert (out / "checkpoints" / "gen_000001").is_dir() and len(_log(out)) == 1
    assert not (out / "best_params.json").exists()
    res = opt.run(resume=True, progress=False, time_limit=3600.0)  # the same compiled generation
    assert res["generations"] == 2
    assert _log(out) == _log(reference[0])
    best = json.loads((out / "best_params.json").read_text())["params"]
    assert best == json.loads((reference[0] / "best_params.json").read_text())["params"]
