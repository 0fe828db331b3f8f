"""The numba cache guard (plfsep_mb.kernel_cache): a change in any kernel source removes every
cached kernel of the package, since numba only tracks a kernel's own file."""
from plfsep_mb.kernel_cache import STAMP_NAME, invalidate_stale_kernel_cache


def _tree(root):
    (root / "core" / "__pycache__").mkdir(parents=True)
    (root / "core" / "a.py").write_text("@njit(cache=True)\ndef f(x):\n    return x\n")
    (root / "core" / "b.py").write_text("@njit(cache=True)\ndef g(x):\n    return f(x)\n")
    (root / "plain.py").write_text("x = 1\n")
    for name in ("a.f-1.py311.nbi", "a.f-1.py311.1.nbc", "b.g-1.py311.1.nbc"):
        (root / "core" / "__pycache__" / name).write_bytes(b"machine code")


def test_changed_callee_source_clears_every_cached_kernel(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    _tree(tmp_path)
    assert invalidate_stale_kernel_cache(tmp_path) == 3          # no stamp yet: cleared once
    assert (tmp_path / "__pycache__" / STAMP_NAME).exists()
    (tmp_path / "core" / "__pycache__" / "b.g-1.py311.1.nbc").write_bytes(b"new code")
    assert invalidate_stale_kernel_cache(tmp_path) == 0          # sources unchanged: kept
    (tmp_path / "plain.py").write_text("x = 2\n")
    assert invalidate_stale_kernel_cache(tmp_path) == 0          # not a kernel source
    (tmp_path / "core" / "a.py").write_text("@njit(cache=True)\ndef f(x):\n    return 2 * x\n")
    assert invalidate_stale_kernel_cache(tmp_path) == 1          # the caller's cache goes too
    assert not list((tmp_path / "core" / "__pycache__").glob("*.nb*"))


def test_numba_cache_dir_set_by_the_user_is_left_alone(tmp_path, monkeypatch):
    _tree(tmp_path)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    assert invalidate_stale_kernel_cache(tmp_path) == 0
    assert len(list((tmp_path / "core" / "__pycache__").glob("*.nb*"))) == 3


_COMPILE_ELSEWHERE = r"""
import numba
from plfsep_mb import kernel_cache
from plfsep_mb.core.modal import modal_energy

sig = (numba.float64[::1],) * 3
assert not kernel_cache.is_cached(modal_energy, sig)          # a fresh cache
child = kernel_cache.compile_in_child(modal_energy, sig)
kernel_cache.finish_child(child)
assert child.returncode == 0, child.returncode
assert kernel_cache.is_cached(modal_energy, sig)              # the child wrote it
modal_energy.compile(sig)
assert modal_energy.stats.cache_hits[sig] == 1 and not modal_energy.stats.cache_misses.get(sig)


@numba.njit
def local(x):                       # a kernel of __main__: a child cannot import it
    return x + 1.0


bad = kernel_cache.compile_in_child(local, (numba.float64,))
kernel_cache.finish_child(bad)
assert bad.returncode != 0
assert local(1.0) == 2.0            # the caller's own compile is the result
slow = kernel_cache.compile_in_child(modal_energy, (numba.float32[::1],) * 3)
kernel_cache.finish_child(slow, kill=True)
assert slow.poll() is not None      # killed and reaped: no process left behind
print("ok")
"""


def test_a_kernel_compiled_by_a_child_process_is_loaded_from_the_cache(tmp_path):
    """compile_in_child fills numba's disk cache for the caller (a cache hit, no compile), a child that
    cannot compile leaves the caller's compile as the result, and a killed child is reaped."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    out = subprocess.run([sys.executable, "-c", _COMPILE_ELSEWHERE], env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
