"""scripts/setup.sh refuses to start a set-up the disk cannot hold, with a message that says so.

The check exists because a clean-clone CI run once died half-way through the Python install with
pip's bare "No space left on device" (a full disk, a broken .venv left behind). The script is run in
an empty copy of the repository layout with a `df` on PATH that reports almost no free space, so
nothing is installed whatever happens.
"""

import os
import shutil
import stat
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _fake_df(bin_dir: Path, available_kib: int) -> None:
    df = bin_dir / "df"
    df.write_text(
        "#!/bin/sh\n"
        'echo "Filesystem 1024-blocks Used Available Capacity Mounted on"\n'
        f'echo "/dev/fake 100000000 1 {available_kib} 1% /"\n'
    )
    df.chmod(df.stat().st_mode | stat.S_IXUSR)


def _run_setup(tmp_path: Path, available_kib: int, **env_extra: str) -> subprocess.CompletedProcess:
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    shutil.copy(ROOT / "scripts" / "setup.sh", repo / "scripts" / "setup.sh")
    # A stand-in for the Python step: if the check lets the script through, this is what runs next.
    (repo / "scripts" / "setup_python.sh").write_text("#!/bin/sh\necho reached-python-step\nexit 3\n")
    (repo / "scripts" / "setup_python.sh").chmod(0o755)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    _fake_df(bin_dir, available_kib)
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", **env_extra)
    return subprocess.run(
        ["bash", str(repo / "scripts" / "setup.sh")], capture_output=True, text=True, env=env
    )


def test_refuses_a_fresh_setup_on_a_nearly_full_disk(tmp_path):
    result = _run_setup(tmp_path, available_kib=2 * 1024 * 1024)
    assert result.returncode == 1
    assert "2 GiB free" in result.stderr
    assert "needs about 11 GiB" in result.stderr
    assert "reached-python-step" not in result.stdout


def test_goes_on_when_the_space_is_there(tmp_path):
    result = _run_setup(tmp_path, available_kib=64 * 1024 * 1024)
    assert "GiB free" not in result.stderr
    assert "reached-python-step" in result.stdout


def test_the_check_can_be_skipped(tmp_path):
    result = _run_setup(tmp_path, available_kib=1024, GAUSSLOC_SKIP_DISK_CHECK="1")
    assert "GiB free" not in result.stderr
    assert "reached-python-step" in result.stdout
