"""The package's layers import downwards only (``DESIGN.md``): read from each module's source.

Top to bottom: eval, training, policy, models, diffusion, data, sim, trace, and under them all
``files`` (atomic writes) and ``jitting`` (``top_level_jit``), which import nothing of the
package. ``trace``, ``diffusion`` and ``models`` import nothing else of the package but those two;
``sim`` imports only ``trace`` and those two.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "tfdp_jax"
ORDER = ["eval", "training", "policy", "models", "diffusion", "data", "sim", "trace", "files", "jitting"]
BASE = {"files", "jitting"}
ALLOWED = {layer: set(ORDER[i + 1:]) for i, layer in enumerate(ORDER)}
ALLOWED.update(trace=BASE, diffusion=BASE, models=BASE, sim={"trace"} | BASE, files=set())


def _package_imports(path: pathlib.Path) -> set[str]:
    """The layers (``tfdp_jax.<layer>``) that ``path`` imports, at any depth of its code; a
    relative import, which would hide its layer, counts as the layer ``relative``."""
    layers = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            layers.add("relative")
            continue
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module] if isinstance(node, ast.ImportFrom) else [])
        layers.update(n.split(".")[1] for n in names if n.startswith("tfdp_jax."))
    return layers


@pytest.mark.parametrize("layer", ORDER)
def test_a_layer_imports_only_the_layers_below_it(layer):
    files = sorted((PACKAGE / layer).rglob("*.py")) or sorted(PACKAGE.glob(f"{layer}.py"))
    assert files, f"no modules in tfdp_jax/{layer}"
    upward = {str(f.relative_to(PACKAGE)): sorted(_package_imports(f) - ALLOWED[layer] - {layer})
              for f in files}
    assert not {f: v for f, v in upward.items() if v}, f"tfdp_jax/{layer} may import only {sorted(ALLOWED[layer])}"
