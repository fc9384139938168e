"""The architecture as a test: one installed name (physkel) and one import direction, dynamics <- drivers <-
service. An ast walk over every module's imports (absolute and relative, at any depth in the file)."""
import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("dynamics", "drivers", "service")
# what each layer may import of physkel's own packages
ALLOWED = {"dynamics": {"dynamics"}, "drivers": {"dynamics", "drivers"}, "service": set(LAYERS)}


def _modules(folder: str):
    for path in sorted((REPO / folder).rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield path, ["physkel", *parts]


def _imported(path: Path, name: list[str]) -> set[str]:
    """Absolute names of every module an import statement in this file refers to."""
    package = name if path.name == "__init__.py" else name[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            out.add(module)
            out.update(f"{module}.{alias.name}" for alias in node.names)
    return out


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "physkel" and parts[1] in LAYERS else None


@pytest.mark.parametrize("layer", LAYERS)
def test_each_layer_imports_only_what_is_below_it(layer):
    bad = []
    for path, name in _modules(layer):
        for module in _imported(path, name):
            other = _layer(module)
            if other is not None and other not in ALLOWED[layer]:
                bad.append(f"{path.relative_to(REPO)} imports {module}")
    assert not bad, "\n".join(bad)


def test_the_streaming_path_does_not_import_the_batch_path():
    path = REPO / "dynamics" / "online.py"
    imported = _imported(path, ["physkel", "dynamics", "online"])
    assert not any(m.startswith("physkel.dynamics.offline") for m in imported), imported


def test_nothing_imports_the_old_top_level_names():
    bad = []
    for folder in (*LAYERS, "tests", "benchmarks", "examples"):
        for path, name in _modules(folder):
            for module in _imported(path, name):
                if module.split(".")[0] in LAYERS:
                    bad.append(f"{path.relative_to(REPO)} imports {module}")
    assert not bad, "\n".join(bad)


def test_pyproject_lists_every_package_under_the_one_name():
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert setuptools["package-dir"] == {"physkel": "."}
    on_disk = {"physkel"} | {"physkel." + ".".join(p.parent.relative_to(REPO).parts)
                             for layer in LAYERS for p in (REPO / layer).rglob("__init__.py")}
    assert set(setuptools["packages"]) == on_disk


def test_an_install_puts_only_physkel_into_site_packages(tmp_path):
    """What `pip install --target DIR .` lays down: physkel, its dist-info and the script; nothing else."""
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                           "--target", str(tmp_path / "site"), str(REPO)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    top = sorted(p.name for p in (tmp_path / "site").iterdir())
    assert top[0] == "bin" and top[1] == "physkel" and top[2].startswith("physkel-") and len(top) == 3, top
    check = subprocess.run([sys.executable, "-c",
                            "import sys; sys.path.insert(0, sys.argv[1]); import physkel.service.cli, "
                            "physkel.dynamics.online, physkel.drivers.files; print(physkel.__file__)",
                            str(tmp_path / "site")], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert check.returncode == 0 and str(tmp_path / "site") in check.stdout, check.stderr[-2000:]
