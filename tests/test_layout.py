"""The package's layout: its layers import only downwards and its modules stay short."""
import ast

from hip_lite import PACKAGE_DIR

# lowest first: a module may import its own layer and those before it
LAYERS = ["core", "envs", "action", "visual", "task", "planners", "report", ""]


def _layer(module: str) -> int:
    """The layer of a module path relative to hip_lite/ (a top-level module: the last)."""
    first = module.split("/")[0]
    return LAYERS.index(first if (PACKAGE_DIR / first).is_dir() else "")


def _imported(path) -> set[str]:
    """The hip_lite modules a file imports, anywhere in it, as paths relative to hip_lite/."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hip_lite."):
            found.add(node.module.removeprefix("hip_lite.").replace(".", "/"))
            found |= {f"{node.module.removeprefix('hip_lite.').replace('.', '/')}/{a.name}" for a in node.names}
    return {m for m in found if (PACKAGE_DIR / f"{m}.py").exists() or (PACKAGE_DIR / m).is_dir()}


def test_no_module_imports_a_higher_layer():
    for path in PACKAGE_DIR.rglob("*.py"):
        module = str(path.relative_to(PACKAGE_DIR).with_suffix(""))
        higher = [m for m in _imported(path) if _layer(m) > _layer(module)]
        assert not higher, f"{module} imports {higher} from a higher layer"


def test_modules_stay_short():
    long = {str(p.relative_to(PACKAGE_DIR)): n for p in PACKAGE_DIR.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 450}
    assert not long, long
