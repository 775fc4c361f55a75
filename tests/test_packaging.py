"""The wheel and the sdist: the package and its run-time data in, tests/benches/docs/results out.

The distributions are built from a copy of the packaging files and ``src/`` in a temporary folder
(setuptools' PEP 517 hooks, no build isolation: a few seconds), beside decoy ``tests/``,
``bench/``, ``docs/results/``, ``examples/`` and ``scripts/`` files that must not be shipped.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGING_FILES = ("pyproject.toml", "MANIFEST.in", "README.md", "LICENSE", "CHANGELOG.md",
                   "CITATION.cff")
DECOYS = ("tests/test_decoy.py", "bench/bench_decoy.py", "docs/results/quick/decoy.safetensors",
          "docs/index.md", "examples/decoy.py", "scripts/decoy.py")


def _package_files() -> list[str]:
    """Every file of the package source (paths relative to ``src/``), caches left out."""
    src = ROOT / "src"
    return sorted(p.relative_to(src).as_posix() for p in (src / "megadagger").rglob("*")
                  if p.is_file() and "__pycache__" not in p.parts
                  and p.suffix not in (".pyc", ".nbi", ".nbc"))


@pytest.fixture(scope="module")
def dists(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[str], list[str]]:
    """(names in the wheel, names in the sdist without its top folder)."""
    pytest.importorskip("setuptools")
    work = tmp_path_factory.mktemp("pkg")
    for name in PACKAGING_FILES:
        shutil.copy2(ROOT / name, work / name)
    shutil.copytree(ROOT / "src", work / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc",
                                                  "*.egg-info"))
    for decoy in DECOYS:
        (work / decoy).parent.mkdir(parents=True, exist_ok=True)
        (work / decoy).write_text("decoy\n")
    out = work / "out"
    code = ("from setuptools import build_meta as b; "
            f"b.build_wheel({str(out)!r}); b.build_sdist({str(out)!r})")
    subprocess.run([sys.executable, "-c", code], cwd=work, check=True, capture_output=True,
                   timeout=120)
    (wheel,) = out.glob("*.whl")
    (sdist,) = out.glob("*.tar.gz")
    with zipfile.ZipFile(wheel) as z:
        wheel_names = z.namelist()
    with tarfile.open(sdist) as t:
        sdist_names = [n.split("/", 1)[1] for n in t.getnames() if "/" in n]
    return wheel_names, sdist_names


def test_the_wheel_holds_every_package_file_and_nothing_else(dists: tuple[list[str], list[str]]) -> None:
    wheel, _ = dists
    expected = set(_package_files())
    shipped = {n for n in wheel if not n.split("/", 1)[0].endswith(".dist-info")}
    assert shipped == expected, (sorted(expected - shipped), sorted(shipped - expected))
    # the data read at run time through importlib.resources is in (the set equality above covers
    # it; named here so that a failure says what breaks)
    for needed in ("megadagger/experiments/protocols/method-comparison.yaml",
                   "megadagger/tracks/known/map0.yaml", "megadagger/py.typed"):
        assert needed in wheel
    meta = [n for n in wheel if n.endswith(".dist-info/METADATA")]
    assert len(meta) == 1 and [n for n in wheel if n.endswith("licenses/LICENSE")]


def test_the_sdist_leaves_out_tests_benches_docs_and_results(dists: tuple[list[str], list[str]]) -> None:
    _, sdist = dists
    tops = {n.split("/", 1)[0] for n in sdist}
    assert not tops & {"tests", "bench", "docs", "examples", "scripts", "results"}, sorted(tops)
    for name in ("pyproject.toml", "README.md", "LICENSE", "CHANGELOG.md", "CITATION.cff"):
        assert name in sdist
    assert {f"src/{f}" for f in _package_files()} <= set(sdist)


def test_the_version_comes_from_the_package_metadata() -> None:
    import tomllib
    from importlib import metadata

    import megadagger

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    try:
        installed = metadata.version("megadagger")
    except metadata.PackageNotFoundError:
        pytest.skip("megadagger is not installed (source tree on sys.path)")
    assert megadagger.__version__ == installed
    assert installed == declared, "reinstall: the installed metadata is older than pyproject.toml"

    from typer.testing import CliRunner

    from megadagger.cli.main import app

    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"megadagger {installed}"


def test_citation_cites_the_paper_first_and_the_software() -> None:
    import yaml

    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    paper = cff["preferred-citation"]
    assert paper["title"] == "MEGA-DAgger: Imitation Learning with Multiple Imperfect Experts"
    assert [a["family-names"] for a in paper["authors"]] == ["Sun", "Yang", "Zhou", "Liu", "Mangharam"]
    types = sorted(r["type"] for r in cff["references"])
    assert types == ["article", "software"]
    declared = __import__("tomllib").loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert cff["version"] == declared


def test_a_package_installed_inside_another_repository_records_no_commit(tmp_path: Path) -> None:
    """A wheel installed into ``.venv/`` of some other project: that project's HEAD is not the
    package's commit (the package's version identifies it instead)."""
    from megadagger.experiments.provenance import _git_commit, provenance

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True,
                              text=True).stdout

    site = tmp_path / ".venv" / "lib" / "site-packages" / "megadagger"
    site.mkdir(parents=True)
    (site / "__init__.py").write_text("x = 1\n")
    (tmp_path / ".gitignore").write_text(".venv/\n")
    (tmp_path / "app.py").write_text("y = 1\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm", "init")
    assert git("rev-parse", "HEAD").strip()  # the surrounding repository has a commit ...
    assert _git_commit(site) is None  # ... which is not the package's
    assert _git_commit(tmp_path) == git("rev-parse", "HEAD").strip()  # a tracked folder: its HEAD
    versions = provenance()["versions"]
    assert "megadagger" in versions  # the installed version (None only without an install)
