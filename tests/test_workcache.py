"""The validation scripts' cache is keyed by the package's code (validation/workcache.py).

Until the eighth session the N = 512 benchmarks read a cached network made by an earlier version of
the packing code (1249 bonds where the current code makes 1257); these tests pin the rule that retires
such files.
"""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
import workcache  # noqa: E402


@pytest.fixture
def fake_package(tmp_path, monkeypatch):
    pkg = tmp_path / "agf_net"
    (pkg / "data").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "data" / "default.toml").write_text("n = 512\n")
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0")
    monkeypatch.setattr(workcache, "PACKAGE", pkg)
    monkeypatch.setattr(workcache, "WORK", tmp_path / "_work")  # never the real cache
    workcache.code_digest.cache_clear()
    yield pkg
    workcache.code_digest.cache_clear()


def digest():
    workcache.code_digest.cache_clear()
    return workcache.code_digest()


def test_digest_follows_source_and_data_but_not_bytecode(fake_package):
    d0 = digest()
    assert len(d0) == 12 and d0 == digest()  # deterministic
    (fake_package / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\1")
    (fake_package / "notes.txt").write_text("not code")
    assert digest() == d0
    (fake_package / "a.py").write_text("x = 2\n")
    d1 = digest()
    assert d1 != d0
    (fake_package / "data" / "default.toml").write_text("n = 5000\n")
    d2 = digest()
    assert d2 not in (d0, d1)
    (fake_package / "a.py").rename(fake_package / "b.py")  # same bytes, another module
    assert digest() != d2


def test_digest_follows_the_c_source_and_the_kernels_in_use(fake_package, monkeypatch):
    """The compiled kernels' source, which kernels run, and the CPU kernels that NumPy's and
    SciPy's OpenBLAS chose (another choice makes another packing of the same seed: a cache
    written under OPENBLAS_CORETYPE=Sandybridge once poisoned the Haswell runs' chart)."""
    from agf_net import blas, kernels

    d0 = digest()
    (fake_package / "_kernels.c").write_text("int x;\n")
    d1 = digest()
    assert d1 != d0
    monkeypatch.setattr(kernels, "backend", lambda: "numpy" if kernels.native is not None else "compiled")
    d2 = digest()
    assert d2 != d1
    # a choice other than this process's own (a run under OPENBLAS_CORETYPE=Sandybridge has
    # Sandybridge already)
    other = {k: f"not-{v}" for k, v in blas.kernels().items()} or {"numpy": "Sandybridge"}
    monkeypatch.setattr(blas, "kernels", lambda: other)
    assert digest() not in (d1, d2)


def test_work_path_carries_the_digest(fake_package):
    p = workcache.work_path("relaxed_n512_seed1")
    assert p.parent == workcache.WORK
    assert p.name == f"relaxed_n512_seed1.{digest()}.npz"
    (fake_package / "a.py").write_text("x = 3\n")
    workcache.code_digest.cache_clear()  # the digest is computed once per process
    assert workcache.work_path("relaxed_n512_seed1") != p


def test_benchmark_caches_are_keyed(tmp_path, monkeypatch):
    # the real package: every cache path of the benchmarks goes through work_path
    from bench_equilibrium import relaxed_network  # noqa: F401  (imports cleanly)
    from speed_accuracy import initial_path

    monkeypatch.setattr(workcache, "WORK", tmp_path / "_work")  # never the real cache

    workcache.code_digest.cache_clear()
    assert initial_path(512, 1).name == f"sa_init_n512_p1_px.{workcache.code_digest()}.npz"


def test_work_path_removes_the_files_of_other_code_versions(fake_package):
    work = workcache.WORK
    work.mkdir()
    d = digest()
    stale = work / "relaxed_n512_seed1.0123456789ab.npz"
    other_stem = work / "relaxed_n5000_seed1.0123456789ab.npz"
    keep = [work / "relaxed_n512_seed1.npz", work / "relaxed_n512_seed1.notadigest.npz", other_stem]
    for p in [stale, *keep]:
        p.write_bytes(b"x")
    p = workcache.work_path("relaxed_n512_seed1")
    assert p == work / f"relaxed_n512_seed1.{d}.npz"
    assert not stale.exists() and all(q.exists() for q in keep)
