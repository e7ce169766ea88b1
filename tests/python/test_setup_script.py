"""scripts/setup.sh refuses to start a set-up the disk cannot hold, with a message that says so.

The check exists because a clean-clone CI run once died half-way through the Python install with
pip's bare "No space left on device" (a full disk, a broken .venv left behind). The script is run
in an empty copy of the repository layout with stand-ins on PATH: a `df` that reports the free
space the test chooses, and `ip`, `unshare` and `cargo` that do nothing (so no package is ever
installed); the Python step is a stand-in that says it was reached.
"""

import os
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GIB = 1024 * 1024  # KiB


def _stub(bin_dir: Path, name: str, body: str) -> None:
    path = bin_dir / name
    path.write_text("#!/bin/sh\n" + body)
    path.chmod(0o755)


def _repo(tmp_path: Path) -> Path:
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    shutil.copy(ROOT / "scripts" / "setup.sh", repo / "scripts" / "setup.sh")
    _stub(repo / "scripts", "setup_python.sh", "echo reached-python-step\nexit 3\n")
    return repo


def _run_setup(tmp_path: Path, repo: Path, df_output: str) -> subprocess.CompletedProcess:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    _stub(bin_dir, "df", f"printf '{df_output}'\n")
    for tool in ("ip", "unshare", "cargo"):
        _stub(bin_dir, tool, "exit 0\n")
    env = {k: v for k, v in os.environ.items() if k not in ("GAUSSLOC_SKIP_DISK_CHECK", "CARGO_TARGET_DIR")}
    env["PATH"] = f"{bin_dir}:{env['PATH']}"
    return subprocess.run(["bash", str(repo / "scripts" / "setup.sh")], capture_output=True, text=True, env=env)


def _avail(kib: int) -> str:
    return f" Avail\\n{kib}\\n"


def test_refuses_a_fresh_setup_on_a_nearly_full_disk(tmp_path):
    result = _run_setup(tmp_path, _repo(tmp_path), _avail(2 * GIB))
    assert result.returncode == 1
    assert "2 GiB free" in result.stderr
    assert "needs about 11 GiB" in result.stderr
    assert "reached-python-step" not in result.stdout


def test_goes_on_when_the_space_is_there(tmp_path):
    result = _run_setup(tmp_path, _repo(tmp_path), _avail(64 * GIB))
    assert "GiB free" not in result.stderr
    assert "reached-python-step" in result.stdout


def test_counts_only_what_is_missing(tmp_path):
    repo = _repo(tmp_path)
    # A complete environment (its requirements stamp) and both builds: nothing left to install.
    (repo / ".venv").mkdir()
    (repo / ".venv" / ".gaussloc-requirements.sha256").write_text("x\n")
    for profile in ("debug", "release"):
        (repo / "target" / profile).mkdir(parents=True)
        _stub(repo / "target" / profile, "gaussloc", "exit 0\n")
    assert "reached-python-step" in _run_setup(tmp_path, repo, _avail(GIB // 2)).stdout
    # A venv that pip died in has no stamp: its 6 GiB are needed again.
    (repo / ".venv" / ".gaussloc-requirements.sha256").unlink()
    result = _run_setup(tmp_path, repo, _avail(GIB))
    assert result.returncode == 1
    assert "needs about 6 GiB" in result.stderr


def test_an_unreadable_df_is_noted_not_fatal(tmp_path):
    result = _run_setup(tmp_path, _repo(tmp_path), " Avail\\n-\\n")
    assert "cannot read the free disk space" in result.stderr
    assert "reached-python-step" in result.stdout


def test_the_check_can_be_skipped(tmp_path):
    repo = _repo(tmp_path)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    _stub(bin_dir, "df", f"printf '{_avail(1)}'\n")
    for tool in ("ip", "unshare", "cargo"):
        _stub(bin_dir, tool, "exit 0\n")
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", GAUSSLOC_SKIP_DISK_CHECK="1")
    result = subprocess.run(["bash", str(repo / "scripts" / "setup.sh")], capture_output=True, text=True, env=env)
    assert "GiB free" not in result.stderr
    assert "reached-python-step" in result.stdout


def _pins(path: Path) -> dict:
    """`name==version` lines of a requirements file, by normalised name."""
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[name.strip().lower().replace("_", "-").replace(".", "-")] = version.strip() or None
    return pins


def test_the_constraints_pin_every_requirement_at_its_own_version():
    # pip refuses a requirement whose pin contradicts its constraint, which would stop a fresh
    # set-up; a requirement missing from the constraints would install unpinned. Either means
    # scripts/freeze_constraints.sh was not re-run after a requirement changed.
    constraints = _pins(ROOT / "training" / "constraints.txt")
    assert all(v for v in constraints.values()), "every constraint is a pin"
    for req in (ROOT / "training" / "requirements.txt", ROOT / "scripts" / "requirements-test.txt"):
        for name, version in _pins(req).items():
            assert name in constraints, f"{req.name}: {name} is not in training/constraints.txt"
            if version is not None:
                assert constraints[name] == version, (
                    f"{req.name} pins {name}=={version}, training/constraints.txt {constraints[name]}"
                )
