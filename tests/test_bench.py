"""The benchmarks time what their targets state: one BLAS thread."""

import ast
from pathlib import Path

import pytest

BENCH = Path(__file__).parent.parent / "bench"
TIMED = sorted(p for p in BENCH.glob("*.py")
               if "_timing" in p.read_text() and p.name != "_timing.py")
#: Modules that load numpy's BLAS (OpenBLAS reads its thread count when it loads).
LOADS_BLAS = ("numpy", "scipy", "boxgrasp", "clients", "httpx", "torch")


@pytest.mark.parametrize("path", TIMED, ids=lambda p: p.name)
def test_a_timed_benchmark_sets_one_thread_before_numpy_loads(path):
    """``bench/_timing`` sets ``OPENBLAS_NUM_THREADS=1`` when it is imported; imported after
    numpy, the benchmark would time two threads."""
    first_blas = timing = None
    for node in ast.parse(path.read_text()).body:  # the module's own, top-level imports
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        if timing is None and any(n == "_timing" for n in names):
            timing = node.lineno
        if first_blas is None and any(n.split(".")[0] in LOADS_BLAS for n in names):
            first_blas = node.lineno
    assert timing is not None, f"{path.name} times with _timing but does not import it"
    assert first_blas is None or timing < first_blas, (
        f"{path.name}: _timing (line {timing}) after a module that loads BLAS "
        f"(line {first_blas})")
    assert len(TIMED) >= 8


def test_a_page_written_again_keeps_what_was_written_after_its_figures():
    import importlib.util

    # Loaded from its file: bench/ on sys.path would shadow the service package (its
    # bench/service.py) for every process started after it.
    spec = importlib.util.spec_from_file_location("bench_page", BENCH / "page.py")
    page_module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(page_module)
    written_after_the_figures = page_module.written_after_the_figures

    page = ("# Title\n\nWhat it measures.\n\n## The figures\n\n```\nmedian 5.2x\n```\n\n"
            "## Against the tree before\n\nA note.\n\n## Another change\n\nMore.\n")
    kept = written_after_the_figures(page)
    assert kept == "## Against the tree before\n\nA note.\n\n## Another change\n\nMore.\n"
    assert written_after_the_figures("# Title\n\n## The figures\n\n```\n5x\n```\n") == ""
    assert written_after_the_figures("# A page without figures\n\n## Notes\n") == ""
