"""The CLIs' persistent compilation cache (``experiments.compilation_cache``): where it goes, that
programs land there, and that a configured cache or the environment variable takes precedence."""

import json
import os
import subprocess
import sys

import jax

from experiments.compilation_cache import use_compilation_cache

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_SCRIPT = """
import json, jax, jax.numpy as jnp
from experiments.compilation_cache import use_compilation_cache
path = use_compilation_cache()
jax.jit(lambda x: jnp.sin(x) * 2)(jnp.arange(3.0)).block_until_ready()
print(json.dumps(path))
"""


def _run(tmp_path, **env_vars):
    """Runs ``_SCRIPT`` in a fresh interpreter with HOME and XDG_CACHE_HOME in ``tmp_path`` and
    every program cached (no minimum compile time); returns what use_compilation_cache returned."""
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(HOME=str(tmp_path / "home"), PYTHONPATH=REPO, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PLATFORMS="cpu", **env_vars)
    result = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(result.stdout.splitlines()[-1])


def _files_under(path):
    return [os.path.join(d, f) for d, _, names in os.walk(path) for f in names]


def test_by_default_programs_are_cached_under_the_users_cache_home(tmp_path):
    assert _run(tmp_path) == str(tmp_path / "home" / ".cache" / "tfdp_jax" / "xla")
    assert _files_under(tmp_path / "home" / ".cache" / "tfdp_jax" / "xla")
    xdg = tmp_path / "xdg"
    assert _run(tmp_path, XDG_CACHE_HOME=str(xdg)) == str(xdg / "tfdp_jax" / "xla")
    assert _files_under(xdg / "tfdp_jax" / "xla")


def test_the_environment_variable_chooses_the_directory_or_turns_the_cache_off(tmp_path):
    chosen = tmp_path / "chosen"
    assert _run(tmp_path, JAX_COMPILATION_CACHE_DIR=str(chosen)) == str(chosen)
    assert _files_under(chosen)
    assert _run(tmp_path, JAX_COMPILATION_CACHE_DIR="") is None
    assert os.listdir(tmp_path) == ["chosen"]  # nothing written anywhere else


def test_a_cache_already_configured_is_kept():
    configured = jax.config.jax_compilation_cache_dir  # the test suite's (tests/conftest.py)
    assert configured
    assert use_compilation_cache() == configured
    assert jax.config.jax_compilation_cache_dir == configured
