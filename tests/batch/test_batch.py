"""lqtjax.batch: chunk planning, resumable chunked runs, manifests, and sharding over devices."""

import io as pyio
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import oracles
import pytest

import lqtjax as lqt
from lqtjax import batch

ROOT = Path(__file__).resolve().parents[2]
DT, N, B = 0.01, 50, 12


def _references(b=B, n=N, p=2, seed=0):
    """Random walks ``(b, n+1, p)`` [m]: smooth enough for the double integrator."""
    steps = np.random.default_rng(seed).normal(scale=0.01, size=(b, n + 1, p))
    return np.cumsum(steps, axis=1)


def _toy(calls=None):
    """A cheap deterministic per-reference map standing in for a solve (no compile)."""
    def solve_chunk(refs, x0):
        refs, x0 = np.asarray(refs), np.asarray(x0)
        if calls is not None:
            calls.append(refs.shape)
        y = np.cumsum(np.sin(refs), axis=1) + x0[:, None, :refs.shape[-1]]
        return {"y": y, "cost": (y**2).sum(axis=(1, 2)), "k": np.arange(len(refs), dtype=np.int32)}
    return solve_chunk


def _toy_direct(refs, x0):
    y = np.cumsum(np.sin(refs), axis=1) + x0[:, None, :refs.shape[-1]]
    return {"y": y, "cost": (y**2).sum(axis=(1, 2))}


def _discrete_problem(b=B):
    """The double integrator of 2 axes, q = 1e4, p = 1, its references and x0 at rest; and a
    ``solve_chunk`` through ``lqt.solve`` (one compile per chunk shape, shared by the tests)."""
    system, weights = lqt.systems.double_integrator(2), lqt.Weights(Q=1e4, P=1.0)
    refs = _references(b=b)
    x0 = np.asarray(lqt.rest_state(system, refs[:, 0]))

    def solve_chunk(r, x):
        sol = lqt.solve(system, weights, r, DT, x, method="discrete")
        return {"x": sol.x, "u": sol.u, "h": sol.h, "cost": sol.cost, "G": sol.G}

    return system, refs, x0, solve_chunk


def _no_temporaries(folder: Path):
    return not [p for p in folder.rglob("*") if p.name.startswith(".lqtjax-")]


# --- planning --------------------------------------------------------------------------------


@pytest.mark.parametrize("batch_, per, budget, devices, fixed, cap", [
    (300, 1000, 64_000, 1, 0, None), (300, 1000, 64_000, 4, 0, None),
    (300, 1000, 64_000, 3, 5_500, None), (10, 7, 1e9, 4, 0, None), (10, 7, float("inf"), 1, 0, 3),
    (1, 10, 10, 1, 0, None), (97, 13, 1000, 8, 100, 40)])
def test_plan_chunks_is_the_largest_fitting_multiple(batch_, per, budget, devices, fixed, cap):
    plan = batch.plan_chunks(batch_, per, budget, n_devices=devices, fixed_bytes=fixed,
                             max_chunk_size=cap)
    # brute force: every multiple of the device count that fits, is not over the cap and not
    # past the batch rounded up to the device count
    ok = [c for c in range(devices, batch_ + devices, devices)
          if fixed + c * per <= budget and (cap is None or c <= cap)]
    assert plan.chunk_size == max(ok)
    assert plan.n_chunks == -(-batch_ // plan.chunk_size)
    assert (plan.n_chunks - 1) * plan.chunk_size < batch_ <= plan.n_chunks * plan.chunk_size


def test_plan_chunks_refuses_what_cannot_fit():
    with pytest.raises(ValueError, match=r"holds 0 reference.*needs one reference: 1000 bytes"):
        batch.plan_chunks(10, 1000, 999)
    with pytest.raises(ValueError, match=r"holds 3 reference.*per device \(4\)"):
        batch.plan_chunks(10, 1000, 3500, n_devices=4)
    with pytest.raises(ValueError, match=r"holds 0.*100 fixed"):
        batch.plan_chunks(10, 1000, 1050, fixed_bytes=100)
    for kwargs, name in ((dict(batch=0), "batch"), (dict(bytes_per_reference=1.5),
                         "bytes_per_reference"), (dict(memory_budget=-1), "memory_budget"),
                         (dict(n_devices=0), "n_devices")):
        args = {"batch": 10, "bytes_per_reference": 8, "memory_budget": 1e6, **kwargs}
        with pytest.raises(ValueError, match=name):
            batch.plan_chunks(**args)


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_solve_memory_is_the_cli_estimate(method):
    from lqtjax.cli import memory as cli
    for samples, n, m, p, itemsize in ((1001, 4, 2, 2, 8), (50001, 12, 6, 6, 4)):
        fixed, per_ref = batch.solve_memory(samples, n, m, p, itemsize, method)
        for b in (1, 7, 300):
            want = cli.solve_memory_bytes(b, samples, n, m, p, itemsize, method)
            assert 0 <= fixed + b * per_ref - want <= 2 + b  # ceil on each part, int() on one
    with pytest.raises(ValueError, match="method"):
        batch.solve_memory(11, 2, 1, 1, 8, "rk4")


# --- chunked runs ----------------------------------------------------------------------------


def test_chunked_solve_matches_the_oracle(tmp_path):
    """lqt.solve through 3 chunks of 5 (the last padded) equals the dynamic-programming oracle
    per reference; the files follow the umask; the manifest describes them."""
    system, refs, x0, solve = _discrete_problem(b=B - 1)  # 11: chunks of 5, 5 and 1 (padded)
    shapes, gains = [], []

    def solve_chunk(r, x):
        shapes.append(r.shape)
        out = {k: v for k, v in solve(r, x).items() if k != "h"}
        gains.append(np.asarray(out["G"]))
        return out

    meta = {"q": 1e4, "p": 1.0, "dt": DT, "method": "discrete"}
    old = os.umask(0o027)
    try:
        m = batch.run_chunks(solve_chunk, refs, tmp_path / "out", chunk_size=5, metadata=meta,
                             extras=(x0,), shared=("G",), shard=False)
    finally:
        os.umask(old)
    assert shapes == [(5, N + 1, 2)] * 3  # one shape: one compile serves every chunk
    assert m.complete and m.done == m.computed == (0, 1, 2) and m.batch == 11
    assert m.digest == batch.input_digest(refs, meta, (x0,))
    assert m.outputs == {"x": ((N + 1, 4), "<f8"), "u": ((N + 1, 2), "<f8"),
                         "cost": ((), "<f8"), "G": ((N + 1, 2, 4), "<f8")}
    assert m.shared == ("G",)
    out = batch.load_results(tmp_path / "out")
    assert {k: v.shape for k, v in out.items()} == {"x": (11, N + 1, 4), "u": (11, N + 1, 2),
                                                   "cost": (11,), "G": (N + 1, 2, 4)}
    np.testing.assert_array_equal(out["G"], gains[0])  # shared: stored as computed, untrimmed
    assert batch.load_results(tmp_path / "out", names=["cost"]).keys() == {"cost"}
    A, Bm, D = (np.asarray(a) for a in system)
    for b in range(11):
        want = oracles.discrete_dp(A, Bm, D, 1e4 * np.eye(2), np.eye(2), np.zeros((2, 2)),
                                   refs[b], x0[b], DT)
        assert oracles.rel_err(out["x"][b], want.x) < 1e-9
        assert oracles.rel_err(out["u"][b, :N], want.u) < 1e-9
        assert abs(out["cost"][b] - want.cost) <= 1e-9 * want.cost
    files = [tmp_path / "out" / "manifest.json", *(tmp_path / "out" / "chunks").iterdir()]
    assert len(files) == 4 and {f.stat().st_mode & 0o777 for f in files} == {0o640}
    manifest = json.loads(files[0].read_text())
    assert manifest["chunk_size"] == 5 and manifest["references"]["shape"] == [11, N + 1, 2]
    assert [c["stop"] for c in manifest["chunks"]] == [5, 10, 11]
    assert manifest["metadata"] == meta and _no_temporaries(tmp_path)
    assert sorted(os.listdir(tmp_path / "out")) == ["chunks", "manifest.json"]  # no lock left


def test_digest_mismatch_refuses_and_no_resume_starts_afresh(tmp_path):
    refs, x0 = _references(), np.zeros((B, 4))
    batch.run_chunks(_toy(), refs, tmp_path, chunk_size=5, metadata={"q": 1}, extras=(x0,))
    changed = refs.copy()
    changed[7, 3, 1] += 1e-9
    for r, meta, what in ((changed, {"q": 1}, r"a different input \(references"),
                          (refs, {"q": 2}, r"different settings \(q changed\)"),
                          (refs[:-1], {"q": 1}, "a different input")):
        with pytest.raises(ValueError, match=what + r".*new out_dir.*resume=False"):
            batch.run_chunks(_toy(), r, tmp_path, chunk_size=5, metadata=meta,
                             extras=(x0[:len(r)],))
    calls = []
    m = batch.run_chunks(_toy(calls), refs[:-1], tmp_path, chunk_size=4, metadata={"q": 1},
                         extras=(x0[:-1],), resume=False)
    assert m.computed == (0, 1, 2) and len(calls) == 3
    assert sorted(p.name for p in (tmp_path / "chunks").iterdir()) == [
        "chunk_00000.npz", "chunk_00001.npz", "chunk_00002.npz"]  # none of the old run's left
    np.testing.assert_array_equal(batch.load_results(tmp_path)["y"],
                                  _toy_direct(refs[:-1], x0[:-1])["y"])


def test_damaged_or_missing_chunks_are_redone(tmp_path):
    refs, x0 = _references(), np.ones((B, 4))
    batch.run_chunks(_toy(), refs, tmp_path, chunk_size=4, metadata={}, extras=(x0,))
    chunks = tmp_path / "chunks"
    kept = (chunks / "chunk_00000.npz").stat()
    data = bytearray((chunks / "chunk_00001.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (chunks / "chunk_00001.npz").write_bytes(bytes(data))
    (chunks / "chunk_00002.npz").unlink()
    (chunks / ".lqtjax-killed.tmp").mkdir()  # what a SIGKILL mid-write leaves
    (chunks / ".lqtjax-killed.tmp" / "chunk_00002.npz").write_bytes(b"half")
    with pytest.raises(ValueError, match=r"chunk_00001.npz: missing or damaged"):
        batch.load_results(tmp_path)
    calls = []
    m = batch.run_chunks(_toy(calls), refs, tmp_path, chunk_size=4, metadata={}, extras=(x0,))
    assert m.computed == (1, 2) and len(calls) == 2 and m.complete
    assert _no_temporaries(tmp_path)
    now = (chunks / "chunk_00000.npz").stat()
    assert (now.st_ino, now.st_mtime_ns) == (kept.st_ino, kept.st_mtime_ns)
    out = batch.load_results(tmp_path)
    want = _toy_direct(refs, x0)
    np.testing.assert_array_equal(out["y"], want["y"])
    np.testing.assert_array_equal(out["k"], np.arange(B) % 4)  # each chunk's own row index


def test_chunk_size_on_resume(tmp_path):
    """Also: a memory-mapped input has the digest of the same array in memory."""
    refs, x0 = _references(), np.zeros((B, 4))
    np.save(tmp_path / "refs.npy", refs)
    mapped = np.load(tmp_path / "refs.npy", mmap_mode="r")
    assert batch.input_digest(mapped, {}, (x0,)) == batch.input_digest(refs, {}, (x0,))
    batch.run_chunks(_toy(), mapped, tmp_path, chunk_size=4, metadata={}, extras=(x0,))
    (tmp_path / "chunks" / "chunk_00002.npz").unlink()
    with pytest.raises(ValueError, match=r"chunks of 4 references, more than the 3"):
        batch.run_chunks(_toy(), refs, tmp_path, chunk_size=3, metadata={}, extras=(x0,))
    calls = []  # a larger budget keeps the recorded, smaller chunk size
    m = batch.run_chunks(_toy(calls), refs, tmp_path, chunk_size=8, metadata={}, extras=(x0,))
    assert m.chunk_size == 4 and m.computed == (2,) and calls == [(4, N + 1, 2)]


def test_processes_split_the_chunks_and_join(tmp_path):
    """The multi-host path: process k of K takes chunks i = k (mod K); load_results joins."""
    refs, x0 = _references(), np.zeros((B, 4))
    kw = dict(chunk_size=2, metadata={"run": 1}, extras=(x0,), process_count=3)
    m0 = batch.run_chunks(_toy(), refs, tmp_path, process_index=0, **kw)
    assert m0.computed == (0, 3) and not m0.complete
    with pytest.raises(ValueError, match=r"incomplete, 4 of 6 chunks missing \(first \[1, 2, 4"):
        batch.load_results(tmp_path)
    batch.run_chunks(_toy(), refs, tmp_path, process_index=2, **kw)
    m1 = batch.run_chunks(_toy(), refs, tmp_path, process_index=1, **kw)
    assert m1.computed == (1, 4) and m1.complete
    assert sorted(p.name for p in tmp_path.glob("manifest*")) == [
        "manifest.0-of-3.json", "manifest.1-of-3.json", "manifest.2-of-3.json"]
    np.testing.assert_array_equal(batch.load_results(tmp_path)["y"], _toy_direct(refs, x0)["y"])
    # a later run with another process count adopts every finished chunk
    m = batch.run_chunks(_toy(), refs, tmp_path, chunk_size=2, metadata={"run": 1},
                         extras=(x0,), process_index=0, process_count=1)
    assert m.computed == () and m.complete


def test_a_second_writer_is_refused(tmp_path):
    fcntl = pytest.importorskip("fcntl")
    refs, x0 = _references(b=3), np.zeros((3, 4))
    with open(tmp_path / ".manifest.json.lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running run_chunks holds it
        with pytest.raises(ValueError, match=r"another run is writing manifest\.json"):
            batch.run_chunks(_toy(), refs, tmp_path, chunk_size=2, metadata={}, extras=(x0,))
    m = batch.run_chunks(_toy(), refs, tmp_path, chunk_size=2, metadata={}, extras=(x0,))
    assert m.complete


def test_bad_arguments(tmp_path):
    refs, x0 = _references(b=3), np.zeros((3, 4))
    with pytest.raises(ValueError, match=r"extras\[0\].*3 references.*\(2, 4\)"):
        batch.run_chunks(_toy(), refs, tmp_path, chunk_size=2, metadata={}, extras=(x0[:2],))
    with pytest.raises(TypeError, match="metadata must be a dict"):
        batch.run_chunks(_toy(), refs, tmp_path, chunk_size=2, metadata=[1], extras=(x0,))
    with pytest.raises(TypeError, match="JSON-serialisable"):
        batch.run_chunks(_toy(), refs, tmp_path, chunk_size=2, metadata={"f": object()})
    with pytest.raises(ValueError, match="chunk_size must be a positive integer, got 0"):
        batch.run_chunks(_toy(), refs, tmp_path, chunk_size=0, metadata={})
    with pytest.raises(ValueError, match=r"process_index .* \[0, 2\), got 2"):
        batch.run_chunks(_toy(), refs, tmp_path, chunk_size=2, metadata={}, process_index=2,
                         process_count=2)
    with pytest.raises(ValueError, match=r"result 'y' has shape \(1, 51, 2\).*chunk's 2"):
        batch.run_chunks(lambda r: {"y": r[:1]}, refs, tmp_path / "a", chunk_size=2,
                         metadata={}, shard=False)
    with pytest.raises(ValueError, match=r"no manifest\.json"):
        batch.load_results(tmp_path / "nothing")


def test_progress_bar_only_on_a_terminal(tmp_path, monkeypatch):
    class Terminal(pyio.StringIO):
        def isatty(self):
            return True

    refs, x0 = _references(b=4), np.zeros((4, 4))
    for tty, progress, shown in ((False, True, False), (True, False, False), (True, True, True)):
        err = Terminal() if tty else pyio.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        batch.run_chunks(_toy(), refs, tmp_path / f"{tty}{progress}", chunk_size=2, metadata={},
                         extras=(x0,), progress=progress)
        assert ("4/4" in err.getvalue() and "ref" in err.getvalue()) == shown, err.getvalue()


# --- subprocesses: interrupted runs, and sharding over four CPU devices ----------------------

CHILD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)  # as the tests: shard=True places float64
    sys.path.insert(0, {tests!r})
    from test_batch import _references, _toy
    from lqtjax import batch
    from lqtjax.files import atomic as io
    out, flag = Path(sys.argv[1]), Path(sys.argv[2])
    calls, toy = [], _toy()
    def solve_chunk(refs, x0):
        calls.append(1)
        if len(calls) == 2:          # the first chunk is published: wait here to be stopped
            flag.touch()
            time.sleep(60)
        return toy(refs, x0)
    refs = _references()
    with io.exit_on_signals("child"):
        batch.run_chunks(solve_chunk, refs, out, chunk_size=3, metadata={{"q": 1}},
                         extras=(np.ones((len(refs), 4)),))
""")


def _env(**extra):
    path = os.pathsep.join([str(ROOT), str(ROOT / "tests")])  # the library, tests/oracles.py
    return {**os.environ, "PYTHONPATH": path, "JAX_PLATFORMS": "cpu", **extra}


def test_interrupted_run_resumes_without_recomputing(tmp_path):
    """Ctrl-C after the first chunk: exit 130, no temporaries; the resumed run computes only
    the rest, keeps chunk 0's file, and equals an uninterrupted run exactly."""
    script, out, flag = tmp_path / "child.py", tmp_path / "out", tmp_path / "waiting"
    script.write_text(CHILD.format(tests=str(ROOT / "tests" / "batch")))
    child = subprocess.Popen([sys.executable, str(script), str(out), str(flag)], cwd=ROOT,
                             env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not flag.exists() and child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert flag.exists(), child.communicate(timeout=5)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 130 and b"child: interrupted" in err, err
    assert batch.read_manifest(out).done == (0,) and _no_temporaries(out)
    kept = (out / "chunks" / "chunk_00000.npz").stat()

    refs, x0, calls = _references(), np.ones((B, 4)), []
    m = batch.run_chunks(_toy(calls), refs, out, chunk_size=3, metadata={"q": 1}, extras=(x0,))
    assert m.computed == (1, 2, 3) and len(calls) == 3 and m.complete
    now = (out / "chunks" / "chunk_00000.npz").stat()
    assert (now.st_ino, now.st_mtime_ns) == (kept.st_ino, kept.st_mtime_ns)
    batch.run_chunks(_toy(), refs, tmp_path / "whole", chunk_size=3, metadata={"q": 1},
                     extras=(x0,))
    resumed, whole = batch.load_results(out), batch.load_results(tmp_path / "whole")
    assert resumed.keys() == whole.keys()
    for name in whole:
        np.testing.assert_array_equal(resumed[name], whole[name])


SHARDED = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from lqtjax import batch
    sys.path.insert(0, {tests!r})
    from test_batch import _discrete_problem
    _, refs, x0, solve_chunk = _discrete_problem()
    seen = []
    def solve(r, x):
        seen.append(len(r.sharding.device_set))
        return solve_chunk(r, x)
    sharded = batch.shard_solve(solve, refs, x0)              # 12 on 4 devices
    padded = batch.shard_solve(solve, refs[:10], x0[:10])     # 10 padded to 12 (same compile)
    batch.run_chunks(solve, refs[:10], sys.argv[1], chunk_size=12, metadata={{}},
                     extras=(x0[:10],), shared=("G",), shard=True)
    chunked = batch.load_results(sys.argv[1])
    f = jax.jit(lambda a, b: jnp.cumsum(jnp.sin(a), axis=1) * b[:, None, :2])
    a32, b32 = refs.astype(np.float32), (1.0 + x0).astype(np.float32)
    y32 = batch.shard_solve(f, a32[:10], b32[:10])
    # chunks of 3 padded to 4 for the devices; a shared output of length 4 is not trimmed
    g = jax.jit(lambda a, b: {{"y": f(a, b), "t": jnp.arange(4.0)}})
    batch.run_chunks(g, a32[:10], sys.argv[1] + "32", chunk_size=3, metadata={{}},
                     extras=(b32[:10],), shared=("t",))
    c32 = batch.load_results(sys.argv[1] + "32")
    np.savez(sys.argv[2], **{{f"sharded_{{k}}": v for k, v in sharded.items()}},
             **{{f"padded_{{k}}": v for k, v in padded.items()}},
             **{{f"chunked_{{k}}": v for k, v in chunked.items()}},
             y32=y32, y32_plain=f(a32[:10], b32[:10]), c32_y=c32["y"], c32_t=c32["t"])
    # the passes stay sharded: no collective in the compiled solve (a solve with a
    # batch-sharded right-hand side once made XLA all-gather the references)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    mesh = Mesh(np.array(jax.local_devices()), ("batch",))
    put = lambda a: jax.device_put(a, NamedSharding(mesh, PartitionSpec("batch")))
    hlo = jax.jit(solve_chunk).lower(put(refs), put(x0)).compile().as_text()
    collectives = sum(hlo.count(op) for op in
                      ("all-gather", "all-reduce", "all-to-all", "collective-permute"))
    print(json.dumps({{"devices": len(jax.local_devices()), "seen": seen,
                      "out_devices": len(sharded["x"].sharding.device_set),
                      "collectives": collectives}}))
""")


def test_sharded_equals_unsharded_on_four_cpu_devices(tmp_path):
    """lqt.solve with the batch sharded over 4 CPU devices (in a subprocess, which runs while
    this process solves the same batch unsharded) equals the unsharded solve to 1e-12."""
    script, results = tmp_path / "sharded.py", tmp_path / "sharded.npz"
    script.write_text(SHARDED.format(tests=str(ROOT / "tests" / "batch")))
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4")
    child = subprocess.Popen([sys.executable, str(script), str(tmp_path / "out"), str(results)],
                             cwd=ROOT, env=_env(XLA_FLAGS=flags.strip()),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _, refs, x0, solve_chunk = _discrete_problem()
        batch.run_chunks(solve_chunk, refs, tmp_path / "plain", chunk_size=5, metadata={},
                         extras=(x0,), shared=("G",), shard=False)  # one device, chunks of 5
        plain = batch.load_results(tmp_path / "plain")
        out, err = child.communicate(timeout=300)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, err
    info = json.loads(out.strip().splitlines()[-1])
    assert info["devices"] == 4 and info["out_devices"] == 4
    assert info["seen"] == [4, 4, 4]  # each call's inputs spread over the four devices
    assert info["collectives"] == 0
    got = np.load(results)
    for case, n in (("sharded", 12), ("padded", 10), ("chunked", 10)):
        for name, want in plain.items():
            a, want_n = got[f"{case}_{name}"], want if name == "G" else want[:n]
            assert a.shape == want_n.shape and a.dtype == np.float64, (case, name)
            assert np.max(np.abs(a - want_n)) <= 1e-12 * np.max(np.abs(want)), (case, name)
    assert got["y32"].dtype == np.float32 and got["y32"].shape == (10, N + 1, 2)
    np.testing.assert_allclose(got["y32"], got["y32_plain"], rtol=1e-6, atol=1e-6)
    assert got["c32_y"].dtype == np.float32 and got["c32_y"].shape == (10, N + 1, 2)
    np.testing.assert_allclose(got["c32_y"], got["y32_plain"], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(got["c32_t"], np.arange(4.0))
