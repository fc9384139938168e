"""The architecture as a test: one installed name (physkel) and one import direction, dynamics <- drivers <-
service. An ast walk over every module's imports (absolute and relative, at any depth in the file)."""
import ast
import io
import subprocess
import sys
import tarfile
import tomllib
from functools import cache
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


@cache
def _module_names() -> frozenset[str]:
    return frozenset(".".join(name) for layer in LAYERS for _, name in _modules(layer))


def _imported(path: Path, name: list[str]) -> set[str]:
    """Absolute names of every module this file imports: import statements, importlib.import_module /
    __import__ calls with a constant name, and any string constant that is exactly the name of one of our
    modules (a table of modules imported later by name, as service/bridges/__init__.py has)."""
    package = name if path.name == "__init__.py" else name[:-1]
    ours = _module_names()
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
        elif isinstance(node, ast.Call) and _is_dynamic_import(node.func) and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            out.add(node.args[0].value)
        elif isinstance(node, ast.Constant) and node.value in ours:
            out.add(node.value)
    return out


def _is_dynamic_import(func: ast.expr) -> bool:
    """importlib.import_module, import_module (imported from importlib) or __import__."""
    if isinstance(func, ast.Attribute):
        return func.attr == "import_module" and isinstance(func.value, ast.Name) and func.value.id == "importlib"
    return isinstance(func, ast.Name) and func.id in ("import_module", "__import__")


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


def test_the_walk_sees_imports_by_name(tmp_path):
    cli = _imported(REPO / "service/cli.py", ["physkel", "service", "cli"])
    assert "physkel.drivers.usb" in cli                                  # __import__("physkel.drivers.usb", ...)
    bridges = _imported(REPO / "service/bridges/__init__.py", ["physkel", "service", "bridges"])
    assert "physkel.service.bridges.follow" in bridges                   # importlib.import_module("...")
    assert {"physkel.service.bridges.ros2", "physkel.service.bridges.vmc"} <= bridges   # the BRIDGES table
    probe = tmp_path / "probe.py"
    probe.write_text("import importlib\nfrom importlib import import_module\nimportlib.import_module('a.b')\n"
                     "import_module('c')\n__import__('d.e', fromlist=['f'])\nimportlib.import_module(name)\n"
                     "log = 'physkel.serve'\n")
    assert _imported(probe, ["physkel", "probe"]) == {"importlib", "importlib.import_module", "a.b", "c", "d.e"}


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


def test_an_install_puts_only_physkel_and_its_data_into_site_packages(tmp_path):
    """What `pip install --target DIR .` lays down from a clean copy of the committed tree (`git archive
    HEAD`, so the checkout gets no build/ or egg-info): physkel with its package data, its dist-info with
    the licence, and the script; nothing else."""
    if subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True).returncode != 0:
        pytest.skip("not a git checkout: no committed tree to build from")
    src = tmp_path / "src"
    src.mkdir()
    archive = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", "HEAD"], capture_output=True,
                             check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(src, filter="data")
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                           "--target", str(tmp_path / "site"), str(src)], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    site = tmp_path / "site"
    top = sorted(p.name for p in site.iterdir())
    assert top[0] == "bin" and top[1] == "physkel" and top[2].startswith("physkel-") and len(top) == 3, top
    pkg = site / "physkel"
    for data in ("service/view/static/vendor/msgpack.min.js", "service/view/static/vendor/LICENSE.msgpack",
                 "service/view/static/index.html", "service/view/static/view.js",
                 "service/samples/LICENSE.microsoft-LabanotationSuite.txt", "config/default.toml"):
        assert (pkg / data).is_file(), data
    assert (pkg / "config/default.toml").read_bytes() == (REPO / "config/default.toml").read_bytes()
    samples = sorted(p.name for p in (pkg / "service/samples").glob("*.csv"))
    assert samples == sorted(p.name for p in (src / "service/samples").glob("*.csv")) and samples
    info = site / top[2]
    assert (info / "licenses/LICENSE").read_text() == (src / "LICENSE").read_text()
    metadata = (info / "METADATA").read_text()
    assert "License-Expression: MIT" in metadata and "License-File: LICENSE" in metadata
    check = subprocess.run([sys.executable, "-c",
                            "import sys; sys.path.insert(0, sys.argv[1]); import physkel.service.cli, "
                            "physkel.dynamics.online, physkel.drivers.files; print(physkel.__file__)",
                            str(site)], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert check.returncode == 0 and str(site) in check.stdout, check.stderr[-2000:]
