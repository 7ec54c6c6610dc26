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
BUILD_SCRIPTS = {ROOT / "avatar" / "assets" / "build_default_body.py"}  # run by developers, not users
# optional extras: module -> (extra, the only files that may import it; they are loaded only for
# the feature that needs it, and say which extra to install when it is missing)
OPTIONAL = {"ray": ("ray", {"avatar/batch_ray.py"})}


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
