"""Faults a run must survive with its data whole and one line said: a second writer on a run
directory, SIGINT and SIGTERM, an out_dir that cannot be written, and writes the machine
refuses (a file-size limit, EFBIG, for real; a full disk, ENOSPC, simulated)."""

from __future__ import annotations

import errno
import hashlib
import os
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import synthetic
import torch

from dynarm import cli, rundir
from dynarm.recording import RunRecorder
from dynarm.tools.mcap_file import decode_mcap

torch.set_num_threads(1)

ENV = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1")
ENV.pop(cli.DEBUG_ENV, None)
# A short run: a checkpoint every 2 of 4 episodes, updates from step 100, eager step math.
SHORT = ["task=DynArmEnv1", "episodes=4", "train.learning_starts=100", "algo.batch_size=64",
         "train.checkpoint_every=2", "train.metrics_every=1", "eval.trials=2", "progress=false", "compile=false"]
TRAIN = [sys.executable, "-m", "dynarm.train"]
EVALUATE = [sys.executable, "-m", "dynarm.evaluate"]
INTERRUPTED = re.compile(r"^error: interrupted at episode (\d+); the last checkpoint is episode (\d+); "
                         r"continue with resume=true$")


def _default_signals(limit_bytes: int | None = None):
    """preexec_fn: SIGINT as Python expects it (a shell's background job ignores it), and with
    ``limit_bytes`` a file-size limit whose SIGXFSZ is ignored, so a write past it is EFBIG."""
    def preexec():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if limit_bytes is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.RLIM_INFINITY))
    return preexec


def start(cmd: list[str], limit_bytes: int | None = None) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            preexec_fn=_default_signals(limit_bytes))


def run(cmd: list[str], limit_bytes: int | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=300,
                          preexec_fn=_default_signals(limit_bytes))


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


def wait_for(cond, proc: subprocess.Popen, what: str, timeout: float = 240) -> None:
    deadline = time.time() + timeout
    while not cond():
        if proc.poll() is not None:
            pytest.fail(f"the process ended ({proc.returncode}) before {what}: {proc.stderr.read()[-2000:]}")
        if time.time() > deadline:
            proc.kill()
            pytest.fail(f"no {what} in {timeout} s")
        time.sleep(0.05)


def snapshot(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*"))
            if p.is_file()}


def reads_to_its_end(path: Path) -> bool:
    """The project's reader reads the whole file, to its footer (a closed file, not a crashed one)."""
    return not decode_mcap(path).truncated


# ---------------------------------------------------------------------------- one writer per run
HOLD = ("import sys, time; from dynarm import rundir\n"
        "with rundir.writer(sys.argv[1]):\n"
        "    print('held', flush=True); time.sleep(600)\n")


def test_a_writer_that_died_leaves_the_lock_to_the_next(tmp_path):
    run_dir = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(run_dir)], stdout=subprocess.PIPE, text=True, env=ENV)
    assert holder.stdout.readline().strip() == "held"
    assert (run_dir / rundir.PID_FILE).read_text().strip() == str(holder.pid)
    with pytest.raises(rundir.RunDirBusy, match=rf"being written by process {holder.pid}\b"):
        with rundir.writer(run_dir):
            pass
    holder.kill()  # SIGKILL: no cleanup, the pid file stays; the kernel lets the lock go
    holder.wait()
    with rundir.writer(run_dir):
        assert (run_dir / rundir.PID_FILE).read_text().strip() == str(os.getpid())
        with rundir.writer(run_dir):  # re-entrant within the process
            pass
    assert list(run_dir.iterdir()) == []  # the dead holder's pid file and the lock gone with the last writer


def test_a_second_writer_is_refused_at_once_naming_the_first(tmp_path):
    """While a process holds a run directory, a fresh trainer, a resuming one and an evaluation
    of it each refuse in one line naming that process (exit 2), and leave the directory as it was."""
    run_dir = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(run_dir)], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert holder.stdout.readline().strip() == "held"
        (run_dir / "mcap").mkdir()
        (run_dir / "mcap" / "train-00000.mcap").write_bytes(b"live")  # what resume=true would have set aside
        before = snapshot(run_dir)
        seconds = [start([*TRAIN, f"run_dir={run_dir}", *SHORT]), start([*TRAIN, f"run_dir={run_dir}", *SHORT, "resume=true"]),
                   start([*EVALUATE, str(run_dir), "--no-progress"])]
        for p in seconds:
            _, err = p.communicate(timeout=300)
            assert p.returncode == cli.BAD_INPUT, err
            assert re.match(rf"^error: {re.escape(str(run_dir))} is being written by process {holder.pid} ",
                            one_line(err)), err
        assert snapshot(run_dir) == before
    finally:
        holder.kill()
        holder.wait()


# ---------------------------------------------------------------------------- a run's life through its faults
def test_a_run_survives_signals_and_a_file_size_limit(tmp_path):
    """One run, end to end: Ctrl-C after its first checkpoint; SIGTERM in an evaluation; a
    file-size limit at its next checkpoint; then resume=true finishes it."""
    out = tmp_path / "out"
    cmd = [*TRAIN, f"out_dir={out}", *SHORT]
    first = start(cmd)
    wait_for(lambda: list(out.glob("*/checkpoints/latest.pt")), first, "a first checkpoint")
    first.send_signal(signal.SIGINT)
    run_dir = next(out.iterdir())
    ckpt = run_dir / "checkpoints" / "latest.pt"
    # Ctrl-C after the first checkpoint: one line, 130, every MCAP file closed whole.
    _, err = first.communicate(timeout=120)
    assert first.returncode == cli.INTERRUPTED == 130, err
    m = INTERRUPTED.match(one_line(err))
    assert m, err
    assert int(m.group(2)) == 2 and int(m.group(1)) >= 2
    files = sorted((run_dir / "mcap").glob("train-*.mcap"))
    assert len(files) >= 2 and all(reads_to_its_end(p) for p in files)
    assert not (run_dir / rundir.PID_FILE).exists() and not (run_dir / rundir.LOCK_FILE).exists()

    # SIGTERM in an evaluation (of the checkpoint's agent): one line, 143, its file closed whole.
    ev = start([*EVALUATE, str(run_dir), "--trials", "50", "--no-progress"])
    eval_file = run_dir / "mcap" / "eval-00000.mcap"
    wait_for(lambda: eval_file.exists() and eval_file.stat().st_size > 0, ev, "the evaluation's file")
    time.sleep(0.5)
    header = eval_file.stat().st_size  # (written at once when the file is opened)
    wait_for(lambda: eval_file.stat().st_size > header, ev, "an evaluated trial")
    ev.send_signal(signal.SIGTERM)
    _, err = ev.communicate(timeout=120)
    assert ev.returncode == cli.TERMINATED == 143, err
    assert re.match(r"^error: interrupted at trial \d+ of 50 of the evaluation; no results written; "
                    r"evaluate again with --force$", one_line(err)), err
    assert reads_to_its_end(eval_file) and not (run_dir / "eval" / "results.json").exists()

    # A file-size limit (1 MB: the MCAP files fit, a 3 MB checkpoint does not) at the next
    # checkpoint: one line, status 1, the previous checkpoint as it was.
    saved = ckpt.read_bytes()
    p = run([*cmd, "resume=true"], limit_bytes=1_000_000)
    assert p.returncode == cli.FAILED, p.stderr
    line = one_line(p.stderr.replace(_set_aside_note(p.stderr), ""))
    assert re.match(rf"^error: {re.escape(str(ckpt))}: File too large, at episode 4; the last checkpoint is episode 2; "
                    r"continue with resume=true once it can be written$", line), line
    assert ckpt.read_bytes() == saved and not list(ckpt.parent.glob("*.tmp"))
    assert all(reads_to_its_end(p) for p in sorted((run_dir / "mcap").glob("train-*.mcap")))

    # resume=true finishes the run: training from episode 2, and the evaluation cut short set aside.
    p = run([*cmd, "resume=true"])
    assert p.returncode == 0, p.stderr
    assert (run_dir / "checkpoints" / "final_agent.pt").is_file() and (run_dir / "eval" / "results.json").is_file()
    assert list((run_dir / "mcap").glob("set-aside-replaced-eval-*/eval-00000.mcap"))


def _set_aside_note(stderr: str) -> str:
    """The note a resumed run prints when it moves files recorded after its checkpoint aside."""
    m = re.search(r"^note: moved .*\n", stderr, re.M)
    return m.group(0) if m else ""


# ---------------------------------------------------------------------------- an out_dir that cannot be written
@pytest.fixture
def read_only_dir(tmp_path):
    """A directory on a read-only filesystem (a tmpfs mounted ro, when this process may mount),
    else one this user may not write."""
    d = tmp_path / "ro"
    d.mkdir()
    if os.geteuid() == 0 and subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)],
                                            capture_output=True).returncode == 0:
        yield d, "Read-only file system"
        subprocess.run(["umount", str(d)], check=True)
    elif os.geteuid() != 0:
        d.chmod(0o555)
        yield d, "Permission denied"
        d.chmod(0o755)
    else:
        pytest.skip("root, and no mount: no directory here refuses a write")


def test_an_out_dir_that_cannot_be_written_is_one_line_before_any_work(tmp_path, read_only_dir):
    ro, reason = read_only_dir
    procs = {out: start([*TRAIN, f"out_dir={out}", *SHORT]) for out in (Path("/proc/forbidden"), ro / "runs")}
    for out, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == cli.BAD_INPUT, err
        says = "No such file or directory" if out.parts[1] == "proc" else reason
        # said by the run directory's lock, which is taken before the env is built
        assert re.match(rf"^error: {re.escape(str(out))}/\S+: cannot make the run directory here \({says}\)$",
                        one_line(err)), err
    assert list(ro.iterdir()) == []


# ---------------------------------------------------------------------------- refused writes, file by file
def _recorder(mcap_dir: Path) -> RunRecorder:
    return RunRecorder(mcap_dir, "eval", synthetic.config(), scene=False)


def _episode(k: int) -> tuple[list[dict], dict]:
    return synthetic.episode(k, synthetic.EpisodeSpec(length=40, ret=-40.0))


RECORD_UNTIL_REFUSED = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[2])
from test_faults import _episode, _recorder
rec = _recorder(Path(sys.argv[1]))
try:
    for k in range(10_000):
        rec.write_episode(*_episode(k))
except OSError as e:
    print(e.errno, rec.episodes_written, e.filename)
"""


def test_a_file_size_limit_in_an_mcap_write_keeps_every_episode_before_it(tmp_path):
    p = run([sys.executable, "-c", RECORD_UNTIL_REFUSED, str(tmp_path), str(Path(__file__).parent)],
            limit_bytes=40_000)
    assert p.returncode == 0, p.stderr
    code, written, name = p.stdout.split()
    assert int(code) == errno.EFBIG and name == str(tmp_path / "eval-00000.mcap")
    data = decode_mcap(tmp_path / "eval-00000.mcap")  # a crashed file: read as far as it goes
    assert data.truncated and data.tables["episodes"].height == int(written) > 0


def test_a_full_disk_in_an_mcap_write_closes_the_file_as_it_stands(tmp_path):
    """ENOSPC, simulated (no disk here can be filled): the file's descriptor is made /dev/full's,
    whose every write the kernel refuses with ENOSPC."""
    rec = _recorder(tmp_path)
    rec.write_episode(*_episode(0))
    full = os.open("/dev/full", os.O_WRONLY)
    os.dup2(full, rec._file.fileno())
    os.close(full)
    with pytest.raises(OSError) as e:
        rec.write_episode(*_episode(1))
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(rec.path) and cli.write_failed(e.value)
    rec.close()  # closed already: nothing more is written
    data = decode_mcap(rec.path)
    assert data.truncated and data.tables["episodes"]["episode"].to_list() == [0]


@pytest.mark.parametrize("how", ["EFBIG", "ENOSPC"])
def test_a_refused_checkpoint_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch, how):
    path = tmp_path / "latest.pt"
    rundir.save_checkpoint(path, "abc", agent={"w": torch.zeros(10)})
    saved = path.read_bytes()
    if how == "EFBIG":  # a real file-size limit, in a process of its own
        code = ("import sys, torch; from pathlib import Path; from dynarm import rundir\n"
                "try: rundir.save_checkpoint(Path(sys.argv[1]), 'abc', agent={'w': torch.zeros(100_000)})\n"
                "except OSError as e: print(e.errno, e.filename)\n")
        p = run([sys.executable, "-c", code, str(path)], limit_bytes=100_000)
        assert p.returncode == 0 and p.stdout.split() == [str(errno.EFBIG), str(path)], p.stderr
    else:  # ENOSPC, simulated: the temporary file is /dev/full, which refuses every write
        monkeypatch.setattr(rundir, "open", lambda file, mode: open("/dev/full", mode), raising=False)
        with pytest.raises(OSError) as e:
            rundir.save_checkpoint(path, "abc", agent={"w": torch.zeros(100_000)})
        monkeypatch.undo()
        assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)
    assert path.read_bytes() == saved and not list(tmp_path.glob("*.tmp"))
    assert torch.load(path, weights_only=True)["agent"]["w"].shape == (10,)


# ---------------------------------------------------------------------------- signals, in the process
def test_signals_wait_for_a_write_to_end_and_sigterm_is_an_interruption():
    # Python's own SIGINT handler, even where the test runs as a background job (whose shell ignores SIGINT)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _signals_wait()
    finally:
        signal.signal(signal.SIGINT, previous)


def _signals_wait():
    with cli.sigterm_interrupts():
        done = []
        with pytest.raises(cli.Terminated):
            with cli.signals_deferred():
                signal.raise_signal(signal.SIGTERM)
                done.append("the write went on")
        assert done == ["the write went on"]
        with pytest.raises(KeyboardInterrupt):
            with cli.signals_deferred():
                with cli.signals_deferred():  # nested: the outer block decides
                    signal.raise_signal(signal.SIGINT)
                done.append("the outer block went on")
        assert done[-1] == "the outer block went on"
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_an_interruption_says_where_and_ends_with_its_status(capsys):
    def stopped(status):
        def main():
            raise cli.Interrupted("interrupted at episode 5", "the last checkpoint is episode 4; continue with resume=true",
                                  status)
        return main

    assert cli.run(stopped(cli.TERMINATED), []) == 143
    assert capsys.readouterr().err.strip() == ("error: interrupted at episode 5; the last checkpoint is episode 4; "
                                               "continue with resume=true")

    def terminated():
        raise cli.Terminated()

    assert cli.run(terminated, []) == cli.TERMINATED
    assert capsys.readouterr().err.strip() == "error: interrupted"

    def full():
        raise OSError(errno.ENOSPC, "No space left on device", "/x/latest.pt")

    assert cli.run(full, []) == cli.FAILED
    assert capsys.readouterr().err.strip() == "error: /x/latest.pt: No space left on device"


def test_a_refused_results_write_leaves_the_previous_file_whole(tmp_path, monkeypatch):
    """Evaluation results and configs are written atomically: a full disk mid-write keeps the old file."""
    import errno
    import pathlib

    from dynarm import rundir

    path = tmp_path / "results.json"
    path.write_text("old results")
    real = pathlib.Path.write_text

    def half_then_full(self, text, *args, **kwargs):
        real(self, text[: len(text) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pathlib.Path, "write_text", half_then_full)
    with pytest.raises(OSError) as e:
        rundir.write_text(path, "new results, longer than the old")
    monkeypatch.undo()
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)
    assert path.read_text() == "old results" and sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]
    rundir.write_text(path, "new")
    assert path.read_text() == "new"
