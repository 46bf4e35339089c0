"""The package's layout: its layers import only downwards, its modules stay short, the README maps them all."""
import ast
import re
import subprocess
import sys

from hip_lite import PACKAGE_DIR, REPO_ROOT

# lowest first: a module may import its own layer and those before it
LAYERS = ["core", "envs", "action", "visual", "task", "baselines", "planners", "report", ""]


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


def test_the_readme_maps_every_module_of_the_tree():
    readme = (REPO_ROOT / "README.md").read_text()
    block = readme.split("## The package", 1)[1].split("```text", 1)[1].split("```", 1)[0]
    named, folder = set(), ""
    for line in block.splitlines():
        indent, names = len(line) - len(line.lstrip()), re.split(r"\s{2,}", line.strip())[0]   # names, then what they are
        if indent == 2:
            folder = names if names.endswith("/") else ""
        if indent in (2, 4):
            named |= {(folder if indent == 4 else "") + n for n in re.findall(r"\b\w+\.py\b", names)}
    tree = {str(p.relative_to(PACKAGE_DIR)) for p in PACKAGE_DIR.rglob("*.py") if p.name not in ("__init__.py", "__main__.py")}
    assert tree - named == set(), f"modules the README does not map: {sorted(tree - named)}"
    assert named - tree == set(), f"modules the README maps that do not exist: {sorted(named - tree)}"


def test_only_the_video_model_flushes_denormal_floats():
    """Importing the video model switches torch to flushing denormal floats for the whole process
    (`visual.noise_model`); the other levels, the `train` registry, the planner registry and the report
    must not import it, or models that never trained with it (and notebooks 02 and 04) would compute differently.
    Nor may the baselines' policies: they read w as the video model does (`core.text`), not through it."""
    # One interpreter imports the modules in turn (a new one each cost ~2 s): flushing, once on, stays on, so the
    # first module that prints True is the one that switched it.
    probe = ("import importlib, sys, torch\n"
             "for module in sys.argv[1:]:\n"
             "    importlib.import_module(module); print(module, (torch.tensor([1e-39]) * 1.0).item() == 0.0)")
    keeps = ["hip_lite.models", "hip_lite.planners", "hip_lite.report.results", "hip_lite.report.visualize",
             "hip_lite.report.ladder", "hip_lite.task.subgoal_classifier", "hip_lite.action.inverse_dynamics",
             "hip_lite.planners.policies"]
    out = subprocess.run([sys.executable, "-c", probe, *keeps, "hip_lite.visual.noise_model"], capture_output=True,
                         text=True, check=True)
    assert out.stdout.split("\n")[:-1] == [f"{m} False" for m in keeps] + ["hip_lite.visual.noise_model True"]


def test_notebooks_name_the_installed_kernel_as_jupyter_does():
    """A notebook whose kernelspec differs from the installed kernel's (its display name) opens as modified
    in JupyterLab, and autosave then rewrites the committed file."""
    import json
    from ipykernel.kernelspec import KERNEL_NAME, get_kernel_dict
    expected = {"name": KERNEL_NAME, "display_name": get_kernel_dict()["display_name"], "language": "python"}
    for path in sorted((REPO_ROOT / "notebooks").glob("*.ipynb")):
        assert json.loads(path.read_text())["metadata"]["kernelspec"] == expected, path.name
