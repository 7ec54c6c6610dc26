"""Every third-party module the packages import at run time is a declared dependency, so that
`pip install motion2avatar` (no extras) runs every verb."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bridge", "splat_cpu", "avatar")
BUILD_SCRIPTS = {ROOT / "avatar" / "body" / "assets" / "build_default_body.py"}  # run by developers, not users
# optional extras: module -> (extra, the only files that may import it; they are loaded only for
# the feature that needs it, and say which extra to install when it is missing)
OPTIONAL = {"ray": ("ray", {"avatar/batch_ray.py"}), "hypothesis": ("test", {"bridge/testing.py"})}


def imported_modules() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            if path in BUILD_SCRIPTS:
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    found.setdefault(name.split(".")[0], set()).add(str(path.relative_to(ROOT)))
    return found


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_every_third_party_import_is_a_declared_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {normalise(re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0]) for d in project["dependencies"]}
    dists = packages_distributions()
    extras = project.get("optional-dependencies", {})
    missing = {}
    for module, files in imported_modules().items():
        if module in sys.stdlib_module_names or module in PACKAGES or module == "__future__":
            continue
        if module in OPTIONAL:
            extra, allowed = OPTIONAL[module]
            assert files <= allowed, f"{module} (extra [{extra}]) imported outside {sorted(allowed)}: {sorted(files)}"
            assert any(normalise(re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0]) == normalise(module)
                       for d in extras.get(extra, [])), f"{module} is not in the [{extra}] extra"
            continue
        owners = {normalise(d) for d in dists.get(module, [module])}
        if not owners & declared:
            missing[module] = sorted(files)
    assert not missing, f"imported but not declared in pyproject.toml dependencies: {missing}"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_imports() -> dict[str, set[str]]:
    """module -> the project modules it imports, anywhere in its body (a deferred import inside
    a function is a dependency too). `from pkg import name` counts as importing pkg.name when
    that is a module, else pkg."""
    modules = {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py") if p not in BUILD_SCRIPTS}
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            for t in targets:
                # importing a.b.c runs a/__init__ and a/b/__init__ too
                parts = t.split(".")
                deps |= {".".join(parts[:i]) for i in range(1, len(parts) + 1)} & modules.keys()
        deps.discard(name)
        graph[name] = deps
    return graph


def test_no_import_circles():
    graph = project_imports()
    state: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1 and not m.startswith(d + "."):  # a package's own modules may load it
                circles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def test_packages_stay_small_and_layered():
    """At most 12 modules directly in a folder; bridge imports neither splat_cpu nor avatar, and
    splat_cpu does not import avatar."""
    for pkg in PACKAGES:
        for folder in [ROOT / pkg, *(p.parent for p in (ROOT / pkg).rglob("__init__.py"))]:
            count = len(list(folder.glob("*.py")))
            assert count <= 12, f"{folder.relative_to(ROOT)} holds {count} modules"
    graph = project_imports()
    for m, deps in graph.items():
        top = {d.split(".")[0] for d in deps}
        if m.startswith("bridge"):
            assert not top & {"splat_cpu", "avatar"}, (m, deps)
        if m.startswith("splat_cpu"):
            assert "avatar" not in top, (m, deps)


def _run_loading(argv: list[str]) -> tuple[int, list[str]]:
    """`motion2avatar ARGV` in a fresh interpreter: (exit status, which of torch and warp it loaded)."""
    import subprocess

    code = ("import sys; from avatar.cli import main; "
            f"rc = main({argv!r}); print(rc, [m for m in ('torch', 'warp') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    rc, loaded = out.strip().splitlines()[-1].split(" ", 1)
    return int(rc), ast.literal_eval(loaded)


def test_converting_a_motion_to_glb_loads_neither_torch_nor_warp(tmp_path):
    """`import torch` alone takes 2-3 s on these machines, 4x the rest of `convert`: reading a
    motion, the default body and the glTF writer stay numpy-only (torch loads for IK, HumanML3D
    features and fitted avatars, when they run)."""
    from avatar.demo import procedural_walk

    procedural_walk(seconds=1.0, fps=30.0).save(tmp_path / "walk.npz")
    assert _run_loading(["convert", str(tmp_path / "walk.npz"), str(tmp_path / "walk.glb")]) == (0, [])
    assert (tmp_path / "walk.glb").stat().st_size > 0


def test_rendering_the_default_avatar_does_not_load_torch(tmp_path):
    """The default avatar poses and rasterizes in numpy arrays, so `render` with it (video,
    contact sheet, frames) never pays for `import torch`."""
    from avatar.demo import procedural_walk

    procedural_walk(seconds=0.5, fps=30.0).save(tmp_path / "walk.npz")
    rc, loaded = _run_loading(["render", str(tmp_path / "walk.npz"), "--out", str(tmp_path / "sheet.png"),
                               "--size", "64"])
    assert rc == 0 and "torch" not in loaded
    assert (tmp_path / "sheet.png").stat().st_size > 0
