"""psvh.coordination: parallel jobs train a stage once and every rank of a job follows its own rank 0; the
multirun fix in psvh.run gives Lightning-spawned ranks this job's command, not the sweep's.

Jobs are simulated by forked processes, each with the rank variables and run token a launcher gives it and
``rank_zero_only.rank`` set from them as Lightning does on import; "training" sleeps, then rank 0 writes
final.ckpt, but only once rank 1 trains too (as ``fit`` cannot go on without every rank: a rank 0 left alone
fails, which the tests see as a hang). Every process appends ``<job> <rank> <event> <time>`` lines to one
event log."""

from __future__ import annotations

import errno
import fcntl
import logging
import multiprocessing
import os
import signal
import sys
import time
from pathlib import Path

import pytest
from lightning.fabric.utilities import rank_zero as fabric_rank_zero

from psvh import coordination
from psvh.coordination import stage_lock

CTX = multiprocessing.get_context("fork")
REPO = Path(__file__).resolve().parents[1]
POLL = 0.02


def _rank(folder: Path, events: Path, job: str, rank: int, train_s: float) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE="2", PSVH_RUN_TOKEN=f"token-{job}")
    fabric_rank_zero.rank_zero_only.rank = fabric_rank_zero._get_rank() or 0

    def record(event: str) -> None:
        with open(events, "a") as fh:
            fh.write(f"{job} {rank} {event} {time.monotonic()}\n")

    with stage_lock(folder, poll_s=POLL):
        if (folder / "final.ckpt").is_file():
            record("reuse")
            return
        record("train")
        if rank == 0:  # fit's process group: rank 0 cannot finish a stage its other ranks did not enter
            _wait_for(events, (job, 1, "train"), timeout=5.0)
        time.sleep(train_s)
        if rank == 0:
            (folder / "final.ckpt").write_text(job)
        record("trained")


def _start(folder, events, job, rank, train_s=0.0):
    proc = CTX.Process(target=_rank, args=(folder, events, job, rank, train_s))
    proc.start()
    return proc


def _join(*procs, timeout: float = 10.0) -> None:
    for proc in procs:
        proc.join(timeout)
        if proc.is_alive():
            proc.kill()
            pytest.fail("a rank hung: ranks of one job disagree on the stage")
        assert proc.exitcode == 0


def _events(path: Path) -> dict[tuple[str, int, str], float]:
    rows = [line.split() for line in path.read_text().splitlines()] if path.is_file() else []
    return {(job, int(rank), event): float(t) for job, rank, event, t in rows}


def _wait_for(path: Path, key, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while key not in _events(path):
        assert time.monotonic() < deadline, f"{key} never happened"
        time.sleep(POLL)


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for var in (coordination.TOKEN_VAR, "RANK", "LOCAL_RANK", "WORLD_SIZE", "NODE_RANK", "SLURM_PROCID",
                "SLURM_STEP_ID", "SLURM_JOB_ID", "TORCHELASTIC_RUN_ID", "MASTER_ADDR", "MASTER_PORT",
                "JSM_NAMESPACE_RANK"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(fabric_rank_zero.rank_zero_only, "rank", 0)


def test_second_job_ranks_wait_for_the_first_job_and_reuse_its_checkpoint(tmp_path):
    folder, events = tmp_path / "coarse-abc", tmp_path / "events"
    a = [_start(folder, events, "A", r, train_s=1.0) for r in (0, 1)]
    _wait_for(events, ("A", 0, "train"))
    b = [_start(folder, events, "B", r) for r in (1, 0)]
    _join(*a, *b)
    ev = _events(events)
    assert {k for k in ev if k[0] == "A"} == {("A", r, e) for r in (0, 1) for e in ("train", "trained")}
    assert {k for k in ev if k[0] == "B"} == {("B", 0, "reuse"), ("B", 1, "reuse")}, "B's rank 1 trained"
    assert ev["B", 1, "reuse"] >= ev["A", 0, "trained"]
    assert (folder / "final.ckpt").read_text() == "A"


def test_rank_one_trains_once_its_own_rank_zero_holds_the_lock(tmp_path):
    folder, events = tmp_path / "refine-abc", tmp_path / "events"
    one = _start(folder, events, "A", 1, train_s=0.2)
    time.sleep(0.3)
    assert not _events(events), "rank 1 went ahead before its rank 0 decided"
    _join(_start(folder, events, "A", 0, train_s=0.2), one)
    assert set(_events(events)) == {("A", r, e) for r in (0, 1) for e in ("train", "trained")}


def test_a_killed_job_blocks_nobody(tmp_path):
    folder, events = tmp_path / "coarse-abc", tmp_path / "events"
    dead = [_start(folder, events, "dead", r, train_s=60.0) for r in (0, 1)]
    _wait_for(events, ("dead", 1, "train"))
    for proc in dead:
        os.kill(proc.pid, signal.SIGKILL)
        proc.join()
    _join(*[_start(folder, events, "C", r) for r in (1, 0)])
    ev = _events(events)
    assert ("C", 0, "trained") in ev and ("C", 1, "trained") in ev
    assert (folder / "final.ckpt").read_text() == "C"


@pytest.mark.parametrize("code", [errno.ENOSYS, errno.EOPNOTSUPP])
def test_soft_lock_where_the_file_system_refuses_flock(tmp_path, monkeypatch, caplog, code):
    def refuse(*args):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(fcntl, "flock", refuse)
    folder = tmp_path / "coarse-abc"
    soft = folder / coordination.SOFT_LOCK_FILE
    with caplog.at_level(logging.WARNING, logger="psvh"), stage_lock(folder):
        assert soft.is_file()
        from filelock import SoftFileLock, Timeout

        with pytest.raises(Timeout):
            SoftFileLock(soft).acquire(timeout=0)
    assert not soft.exists()
    assert str(soft) in caplog.text and "delete it" in caplog.text


def test_other_lock_errors_are_not_mistaken_for_missing_flock(tmp_path, monkeypatch):
    def fail(*args):
        raise OSError(errno.EIO, "I/O error")

    monkeypatch.setattr(fcntl, "flock", fail)
    with pytest.raises(OSError, match="I/O error"), stage_lock(tmp_path / "coarse-abc"):
        pass


# ------------------------------------------------------------------------------------------- run tokens
@pytest.mark.parametrize("env, token", [
    ({"PSVH_RUN_TOKEN": "t", "RANK": "1", "MASTER_ADDR": "n1", "MASTER_PORT": "1"}, "t"),
    ({"RANK": "1", "TORCHELASTIC_RUN_ID": "r7", "MASTER_ADDR": "n1", "MASTER_PORT": "29500"}, "torchrun=r7|n1:29500"),
    ({"SLURM_PROCID": "3", "SLURM_JOB_ID": "42", "SLURM_STEP_ID": "0"}, "slurm=42.0"),
    ({"NODE_RANK": "1", "MASTER_ADDR": "n1", "MASTER_PORT": "1234"}, "n1:1234"),
])
def test_run_token_from_the_launcher(monkeypatch, env, token):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    assert coordination.run_token() == token == os.environ[coordination.TOKEN_VAR]


def test_run_token_of_a_single_node_job_is_unique_and_inherited(monkeypatch):
    import socket

    monkeypatch.setenv("SLURM_JOB_ID", "42")  # an salloc shell, shared by every job started in it
    monkeypatch.setenv("MASTER_PORT", "29500")
    first = coordination.run_token()
    monkeypatch.delenv(coordination.TOKEN_VAR)
    assert coordination.run_token() != first
    monkeypatch.delenv(coordination.TOKEN_VAR)
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    assert coordination.run_token() == f"{socket.gethostname()}:29500"


def test_run_token_of_an_unidentifiable_rank_raises(monkeypatch):
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setattr(fabric_rank_zero.rank_zero_only, "rank", 1)
    with pytest.raises(RuntimeError, match="PSVH_RUN_TOKEN"):
        coordination.run_token()


def test_ranks_lightning_spawns_inherit_the_run_token(monkeypatch):
    from lightning.fabric.plugins.environments import LightningEnvironment
    from lightning.fabric.strategies.launchers import subprocess_script

    started = []
    monkeypatch.setattr(subprocess_script.subprocess, "Popen", lambda cmd, env, cwd: started.append(env))
    monkeypatch.setattr(subprocess_script, "_HYDRA_AVAILABLE", False)
    token, saved = coordination.run_token(), dict(os.environ)
    try:
        subprocess_script._SubprocessScriptLauncher(LightningEnvironment(), 2, 1)._call_children_scripts()
    finally:
        os.environ.clear()
        os.environ.update(saved)
    assert [env[coordination.TOKEN_VAR] for env in started] == [token]


# ------------------------------------------------------------------------------------------- multirun
@pytest.fixture
def multirun_job(monkeypatch, tmp_path):
    """HydraConfig of job 1 of ``psvh.run -m ablation=full,no_hull +stage=coarse``, as Hydra sets it."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf import open_dict

    import psvh.run  # noqa: F401  registers the resolvers

    task = ["ablation=no_hull", "+stage=coarse"]
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=task, return_hydra_config=True)
    job_dir = tmp_path / "multirun" / "1"
    with open_dict(cfg):
        cfg.hydra.mode = RunMode.MULTIRUN
        cfg.hydra.runtime.output_dir = str(job_dir)
        cfg.hydra.runtime.cwd = str(tmp_path)
    HydraConfig.instance().set_config(cfg)
    monkeypatch.setattr(sys, "argv", ["/repo/psvh/run.py", "-m", "ablation=full,no_hull", "+stage=coarse"])
    monkeypatch.setattr(sys.modules["__main__"], "__spec__", None)  # started as a script (python psvh/run.py)
    yield task, job_dir
    HydraConfig.instance().cfg = None


def test_ranks_spawned_in_a_multirun_job_run_that_job_in_its_folder(multirun_job):
    from lightning.fabric.strategies.launchers.subprocess_script import _hydra_subprocess_cmd

    from psvh.run import this_job_only

    task, job_dir = multirun_job
    argv = list(sys.argv)
    swept, _ = _hydra_subprocess_cmd(local_rank=1)
    assert "-m" in swept and "ablation=full,no_hull" in swept  # what Lightning would start without the fix
    with this_job_only():
        command, _ = _hydra_subprocess_cmd(local_rank=1)
        os.environ["MASTER_PORT"] = "1234"  # as Lightning sets it when it spawns
    assert command[2:] == [*task, f'hydra.run.dir="{job_dir}"', "hydra.job.name=train_ddp_process_1",
                           "hydra.output_subdir=null"]
    assert sys.argv == argv and "MASTER_PORT" not in os.environ, "the next job starts from a clean process"
