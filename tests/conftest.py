"""Shared test set-up: a persistent compilation cache so each XLA program compiles once per machine,
and the heaviest test files handed out first.

pytest-xdist's ``--dist loadfile`` gives whole files to the workers in collection order
(``--no-loadscope-reorder`` in ``pyproject.toml``, pytest-xdist >= 3.8, keeps the order below
instead of sorting the files by their number of tests). Most of the suite's time is XLA
compiling and the files' times differ a hundredfold, so the heaviest go first, which keeps both
workers of the CI machine busy until the end (longest processing time first). The durations
behind the order, and the suite's times, are in ``benchmarks/RESULTS.md`` ("The test suite").
"""

import os

import jax

_TESTS_DIR = os.path.dirname(os.path.abspath(__file__))
_CACHE_DIR = os.path.join(os.path.dirname(_TESTS_DIR), ".jax_cache")
jax.config.update("jax_compilation_cache_dir", _CACHE_DIR)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# Heaviest first; files not named run after these, in collection order.
HEAVIEST_FIRST = (
    "test_eval.py",
    "test_sim_tasks.py",
    "test_training.py",
    "test_sim_disturbance.py",
    "test_sim_keyboard.py",
    "test_pipeline.py",
    "test_faults.py",
    "test_import_data.py",
    "test_sim_compiling.py",
    "test_sim_place_cube.py",
    "test_policy.py",
    "test_models.py",
)
_missing = [name for name in HEAVIEST_FIRST if not os.path.exists(os.path.join(_TESTS_DIR, name))]
assert not _missing, f"tests/conftest.py: HEAVIEST_FIRST names files that do not exist: {_missing}"


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(HEAVIEST_FIRST)}
    # a stable sort: each file keeps its own order
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
