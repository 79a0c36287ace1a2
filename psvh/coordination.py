"""Cross-process coordination of a stage's training: one job trains a stage, and every rank of a job does what
its own rank 0 decided.

* **Between jobs** (parallel sweep jobs sharing a stage folder): global rank 0 of each job takes an exclusive
  lock on ``<stage>/.stage.lock`` (``filelock.FileLock``, i.e. ``flock``; ``SoftFileLock`` on
  ``<stage>/.stage.softlock`` where the file system refuses ``flock``, as Lustre without ``-o flock`` does).
  A job that finds the lock held waits, then finds the stage's final checkpoint and reuses it.
* **Within a job** (DDP ranks): the other ranks must not decide for themselves. While another job holds the
  lock they would see no final checkpoint and enter ``fit`` for this stage while their rank 0 waits, then
  reuses the other job's checkpoint and enters the next stage's ``fit``: a deadlock. There is no process group
  to wait on (Lightning creates it inside the first ``fit``, and ranks it spawns itself start only then), and
  a collective wait would hit the gloo/NCCL timeout while another job trains for hours. So rank 0, once it
  holds the lock, writes its decision (``train`` or ``reuse``) into ``<stage>/.stage.<token>``, a file named
  after this launch's run token (:func:`run_token`); the other ranks poll for that file and follow it.
  A file of another launch (another job, or one that was killed) is never read, so it cannot block anyone.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import logging
import os
import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

from filelock import FileLock, SoftFileLock, Timeout
from lightning.fabric.utilities.rank_zero import rank_zero_only

from psvh.io import atomic_write_text

log = logging.getLogger("psvh")
TOKEN_VAR = "PSVH_RUN_TOKEN"
LOCK_FILE, SOFT_LOCK_FILE = ".stage.lock", ".stage.softlock"
# the variables Lightning reads a process's rank from (lightning.fabric.utilities.rank_zero._get_rank)
_RANK_VARS = ("RANK", "LOCAL_RANK", "SLURM_PROCID", "JSM_NAMESPACE_RANK")
_NO_FLOCK = {errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP}
_LOOPBACK = {"localhost", "127.0.0.1", "::1", "0.0.0.0"}


def is_leader() -> bool:
    """Global rank 0: the process that locks and decides. ``rank_zero_only.rank`` is read from the launcher's
    variables before ``fit`` and set to the global rank inside it; before ``fit``, a node's first process of a
    multi-node run that Lightning spawns reads as rank 0 there, hence the ``NODE_RANK`` check."""
    return getattr(rank_zero_only, "rank", 0) == 0 and os.environ.get("NODE_RANK", "0") in ("", "0")


def run_token() -> str:
    """A string shared by all ranks of one launch and unique among the launches running at the same time.

    From the launcher: torchrun's ``TORCHELASTIC_RUN_ID``, the SLURM job and step of an ``srun`` task, and
    ``MASTER_ADDR:MASTER_PORT`` (a loopback address is replaced by the host name, so single-node jobs on two
    machines differ). A process that no launcher started as a rank (none of Lightning's rank variables, nor
    ``NODE_RANK``, is set) is rank 0 of a run whose other ranks, if any, Lightning spawns from it: it picks a
    random token, since variables left in a shell (``MASTER_PORT``, an ``salloc``'s SLURM job) would give two
    such runs the same one. Either way
    the token is kept in ``$PSVH_RUN_TOKEN``, which the ranks Lightning spawns inherit (its
    ``_SubprocessScriptLauncher`` starts them with a copy of ``os.environ``). Do not export it yourself.
    """
    token = os.environ.get(TOKEN_VAR)
    if token:
        return token
    env = os.environ
    parts = []
    if any(v in env for v in (*_RANK_VARS, "NODE_RANK")):  # started as a rank, or one node of several
        if "TORCHELASTIC_RUN_ID" in env:
            parts.append(f"torchrun={env['TORCHELASTIC_RUN_ID']}")
        if "SLURM_PROCID" in env and "SLURM_STEP_ID" in env:
            parts.append(f"slurm={env.get('SLURM_JOB_ID')}.{env['SLURM_STEP_ID']}")
        if "MASTER_ADDR" in env:
            addr = env["MASTER_ADDR"]
            parts.append(f"{socket.gethostname() if addr in _LOOPBACK else addr}:{env.get('MASTER_PORT', '')}")
    if parts:
        token = "|".join(parts)
    elif is_leader():
        token = uuid.uuid4().hex
    else:
        raise RuntimeError(f"rank {getattr(rank_zero_only, 'rank', '?')} cannot tell which launch it belongs to "
                           f"(no TORCHELASTIC_RUN_ID, SLURM step or MASTER_ADDR); set {TOKEN_VAR} to one value "
                           "shared by all ranks of this launch")
    os.environ[TOKEN_VAR] = token
    return token


def decision_file(folder: Path, token: str) -> Path:
    """Where rank 0 of the launch ``token`` writes what it decided for the stage in ``folder``."""
    return folder / f".stage.{hashlib.sha256(token.encode()).hexdigest()[:16]}"


@contextlib.contextmanager
def stage_lock(folder: Path, done: str = "final.ckpt", poll_s: float = 5.0) -> Iterator[None]:
    """Run the body once per stage across parallel jobs, with every rank of a job on the same side.

    Rank 0 holds the stage's exclusive lock for the body and records whether ``folder/done`` existed when it
    got it (``reuse``) or not (``train``). The other ranks wait for that record, and after a ``reuse`` also
    until they see ``done`` themselves, so that the body's own ``done.is_file()`` check agrees with rank 0's.
    """
    token = run_token()
    marker, final = decision_file(folder, token), folder / done
    if not is_leader():
        _follow(folder, marker, final, poll_s)
        yield
        return
    folder.mkdir(parents=True, exist_ok=True)
    with _exclusive(folder, poll_s):
        atomic_write_text(marker, "reuse" if final.is_file() else "train")
        yield


def _follow(folder: Path, marker: Path, final: Path, poll_s: float) -> None:
    waiting = False
    while True:
        try:
            decision = marker.read_text().strip()
        except FileNotFoundError:
            decision = None
        if decision == "train" or (decision == "reuse" and final.is_file()):
            return
        if not waiting:
            log.info("rank %s: waiting for this job's rank 0 to decide on %s (another job may be training it)",
                     getattr(rank_zero_only, "rank", "?"), folder.name)
            waiting = True
        time.sleep(poll_s)


def _flock_refused(path: Path) -> OSError | None:
    """The error with which this file system refuses ``flock`` on ``path`` (ENOSYS/EOPNOTSUPP: some Lustre
    and NFS mounts), or None where it works. Probed here because filelock versions differ in what they do on
    such a file system (3.x waits forever on EOPNOTSUPP)."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
    except OSError as exc:
        if exc.errno in _NO_FLOCK:
            return exc
        if exc.errno not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES):  # those: held by another job
            raise
    finally:
        os.close(fd)
    return None


@contextlib.contextmanager
def _exclusive(folder: Path, poll_s: float) -> Iterator[None]:
    """``FileLock`` (``flock``) on ``folder/.stage.lock``, or ``SoftFileLock`` (a marker file) on
    ``folder/.stage.softlock`` where the file system refuses ``flock``."""
    refused = _flock_refused(folder / LOCK_FILE)
    if refused is None:
        lock = FileLock(folder / LOCK_FILE)
    else:
        soft = folder / SOFT_LOCK_FILE
        log.warning("%s: the file system refuses flock (%s); locking with the marker file %s instead. A job "
                    "killed on another machine leaves it behind: delete it when no job is training %s",
                    folder / LOCK_FILE, refused.strerror, soft, folder.name)
        lock = SoftFileLock(soft)
    _acquire(lock, folder, poll_s)
    try:
        yield
    finally:
        lock.release()


def _acquire(lock, folder: Path, poll_s: float) -> None:
    try:
        lock.acquire(timeout=0)
    except Timeout:
        log.info("%s is being trained by another job; waiting for it", folder.name)
        lock.acquire(timeout=-1, poll_interval=poll_s)
