"""Every subcommand exits within 2 s of SIGINT (130) or SIGTERM (143), even while XLA computes,
and leaves no partial output; the URDF arm whose `lqtjax tune` used to hang finishes.

Each case starts ``lqtjax`` in a subprocess, waits until it is busy (jax imported, compiling or
computing), sends the signal and times the exit.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
REPRO = ROOT.parent / "shared" / "repro" / "tune_arm3"
TUNE = """\
[plant]
kind = "linear"
dof = 2
method = "discrete"
[references]
batch = 3
n_steps = 400
held_out = 1
[tune]
steps = 200
"""


def _start(args, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    code = "import sys; from lqtjax.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.Popen([sys.executable, "-c", code, *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _busy(child, seconds):
    """Wait ``seconds`` of the child's CPU time (it is then past its imports, in XLA)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert child.poll() is None, child.communicate()
        with open(f"/proc/{child.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        if (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK") >= seconds:
            return
        time.sleep(0.05)
    raise AssertionError("the child never got busy")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("command, sig, code", [
    ("generate", signal.SIGINT, 130),
    ("tune", signal.SIGINT, 130),
    ("tune", signal.SIGTERM, 143),
    ("reproduce", signal.SIGINT, 130),
])
def test_every_subcommand_exits_at_once_on_a_signal(tmp_path, command, sig, code):
    out = tmp_path / "out"
    (tmp_path / "tune.toml").write_text(TUNE)
    args = {"generate": ["generate", "--out", str(out), "--no-progress"],
            "tune": ["tune", "--config", str(tmp_path / "tune.toml"), "--out", str(out)],
            "reproduce": ["reproduce", "--only", "paper", "--out", str(out)]}[command]
    child = _start(args, tmp_path)
    _busy(child, 2.5)  # past its imports (1.2 s of CPU), compiling or computing
    sent = time.monotonic()
    child.send_signal(sig)
    try:
        _, err = child.communicate(timeout=10)
    finally:
        child.kill()
    waited = time.monotonic() - sent
    assert child.returncode == code, err
    assert waited <= 2.0, f"{command} took {waited:.2f} s to exit after {sig.name}"
    assert "Traceback" not in err
    left = sorted(p.name for p in out.rglob("*")) if out.exists() else []
    assert not [n for n in left if n.endswith(".tmp") or n.startswith(".lqtjax-")], left
    if command != "reproduce":  # generate and tune write all or nothing
        assert left == [], left


@pytest.mark.skipif(not os.environ.get("LQTJAX_LONG"), reason="long profile: make test-long")
@pytest.mark.skipif(not REPRO.exists(), reason="needs ../shared/repro/tune_arm3")
def test_tune_on_the_urdf_arm_that_used_to_hang(tmp_path):
    """The shared reproduction (a 3-joint URDF arm, which hung 4 runs of 4 in jaxlib's batched
    LAPACK kernels), shortened to 3 steps: it must finish, well within the timeout."""
    for name in ("arm3.urdf", "tune_arm3.toml"):
        shutil.copy(REPRO / name, tmp_path / name)
    cfg = (tmp_path / "tune_arm3.toml").read_text().replace("steps = 25", "steps = 3")
    (tmp_path / "tune_arm3.toml").write_text(cfg)
    child = _start(["tune", "--config", str(tmp_path / "tune_arm3.toml"), "--out",
                    str(tmp_path / "out")], tmp_path)
    try:
        _, err = child.communicate(timeout=540)
    finally:
        child.kill()
    assert child.returncode == 0, err
    assert (tmp_path / "out" / "weights.json").exists()
