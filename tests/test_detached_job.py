"""experiments/detached_job.sh: a job started in its own process session runs on after the shell
that started it has returned, a watch hands back its log and results until the job ends or the
deadline passes, and an interrupt reaches the job's Python as KeyboardInterrupt (a process started
in the background of a script begins with SIGINT ignored, which Python would keep)."""

import os
import pathlib
import subprocess
import tarfile
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
SCRIPT = REPO / "experiments" / "detached_job.sh"


def _env(tmp_path):
    shim = tmp_path / "bin" / "nvidia-smi"
    shim.parent.mkdir(exist_ok=True)
    shim.write_text("#!/bin/sh\necho 'Stand-in GPU, 1 MiB'\n")
    shim.chmod(0o755)
    return {**os.environ, "PATH": f"{shim.parent}{os.pathsep}{os.environ['PATH']}"}


def _script(tmp_path, *args, timeout=60):
    return subprocess.run(["bash", str(SCRIPT), *args], cwd=tmp_path, env=_env(tmp_path), check=True,
                          timeout=timeout, capture_output=True, text=True).stdout


def _wait_for(path, seconds=30):
    deadline = time.monotonic() + seconds
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} did not appear in {seconds} s"
        time.sleep(0.1)


def test_the_job_runs_on_in_its_own_session_and_the_watch_returns_its_log_and_results(tmp_path):
    job = "sleep 1; mkdir -p runs/cell; echo '{\"success\": 1}' > runs/cell/results.json; echo trained"
    said = _script(tmp_path, "start", "runs/detached", job)
    assert "started in session" in said
    session = int((tmp_path / "runs/detached/sid").read_text())
    assert session != os.getsid(0)
    assert not (tmp_path / "runs/detached/exit").exists()  # start returned before the job's sleep ended
    said = _script(tmp_path, "watch", "runs/detached", "out", str(int(time.time()) + 60))
    assert "trained" in said and "the job ended: exit 0" in said
    assert (tmp_path / "runs/detached/exit").read_text().strip() == "0"
    assert "trained" in (tmp_path / "out/job.log").read_text()
    with tarfile.open(tmp_path / "out/results.tgz") as archive:
        assert "runs/cell/results.json" in archive.getnames()


def test_the_watch_stops_at_its_deadline_and_leaves_the_job_running(tmp_path):
    _script(tmp_path, "start", "runs/detached", "sleep 60")
    session = int((tmp_path / "runs/detached/sid").read_text())
    try:
        said = _script(tmp_path, "watch", "runs/detached", "out", str(int(time.time()) + 2), timeout=30)
        assert "the job goes on" in said
        assert not (tmp_path / "runs/detached/exit").exists()
        assert subprocess.run(["pgrep", "-s", str(session), "sleep"], capture_output=True).returncode == 0
    finally:
        subprocess.run(["pkill", "-s", str(session)])


def test_an_interrupt_reaches_the_jobs_python_as_keyboard_interrupt(tmp_path):
    (tmp_path / "job.py").write_text(
        "import pathlib, time\n"
        "pathlib.Path('ready').touch()\n"
        "try:\n"
        "    time.sleep(60)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted: checkpointing')\n"
        "    raise SystemExit(130)\n")
    _script(tmp_path, "start", "runs/detached", "python3 job.py", "echo next command")
    session = (tmp_path / "runs/detached/sid").read_text().strip()
    _wait_for(tmp_path / "ready")
    subprocess.run(["pkill", "-INT", "-s", session, "^python"], check=True)
    _wait_for(tmp_path / "runs/detached/exit")
    log = (tmp_path / "runs/detached/job.log").read_text()
    assert "interrupted: checkpointing" in log and "exit 130" in log
    assert "next command" in log  # the job goes on with its next command
