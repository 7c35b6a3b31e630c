"""
The distribution as a user installs it: a wheel (not an editable install) in a fresh virtualenv,
beside another project's top-level ``envs`` package, its commands run from an empty folder. The
virtualenv reads its dependencies from this interpreter's site-packages (nothing downloads); this
project only from the wheel.
"""

import shutil
import subprocess
import sys
import urllib.request
import zipfile
from pathlib import Path

import pytest
from local_servers import free_ports, studio_address

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def build_wheel(source_files: dict[str, Path], folder: Path) -> Path:
    """Copy ``source_files`` (name in the source → file or folder) to ``folder/source``; build its wheel there."""
    source = folder / "source"
    for name, path in source_files.items():
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "*.so"))
        else:
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(path, source / name)
    # PyPA's front end; offline: the backend is this interpreter's setuptools, not a fresh download.
    build = [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(folder / "dist")]
    subprocess.run([*build, str(source)], check=True, capture_output=True)
    return next((folder / "dist").glob("*.whl"))


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """The virtualenv's bin folder, this project's wheel and another project's ``envs`` installed in it."""
    root = tmp_path_factory.mktemp("install")
    files = {name: ROOT / name for name in ("setup.py", "setup.cfg", "pyproject.toml", "README.md", "sb3_selfreflect")}
    ours = build_wheel(files, root / "ours")
    other = root / "other"
    (other / "envs").mkdir(parents=True)
    (other / "envs" / "__init__.py").write_text('PROJECT = "another project"\n')
    (other / "setup.cfg").write_text("[metadata]\nname = other-envs\nversion = 1.0\n\n[options]\npackages = envs\n")
    (other / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools"]\nbuild-backend = "setuptools.build_meta"\n'
    )
    theirs = build_wheel({"envs": other / "envs", **{n: other / n for n in ("setup.cfg", "pyproject.toml")}}, root)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root / "venv")], check=True)
    site = next((root / "venv" / "lib").glob("python*/site-packages"))
    # A path a .pth names is added as it is: the .pth files there (this checkout's editable install) do not run.
    (site / "dependencies.pth").write_text("\n".join(p for p in sys.path if p.endswith("site-packages")) + "\n")
    python = root / "venv" / "bin" / "python"
    for wheel in (ours, theirs):
        install = [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", "--no-index"]
        subprocess.run([*install, str(wheel)], check=True, capture_output=True)
    (root / "empty").mkdir()
    return root / "venv" / "bin"


def run(venv: Path, *command: str, timeout: float = 300) -> subprocess.CompletedProcess:
    empty = venv.parents[1] / "empty"
    return subprocess.run(list(command), cwd=empty, capture_output=True, text=True, timeout=timeout)


def test_the_wheel_holds_one_top_level_package_with_its_worlds_configs_and_page(venv: Path) -> None:
    wheel = next((venv.parents[1] / "ours" / "dist").glob("*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert {name.split("/")[0] for name in names if ".dist-info/" not in name} == {"sb3_selfreflect"}
    for shipped in ("envs/homing/visual_homing.py", "zoo_configs/selfreflect_ac.yml", "studio/static/index.html"):
        assert f"sb3_selfreflect/{shipped}" in names, shipped
    # The policy actor's step, compiled when the wheel was built, with its interface for type checkers.
    assert any(
        name.startswith("sb3_selfreflect/selfreflect_ac/_policy_step.") and name.endswith(".so") for name in names
    )
    assert "sb3_selfreflect/selfreflect_ac/_policy_step.pyi" in names


def test_another_projects_envs_installs_beside_it_and_the_worlds_make_by_module(venv: Path) -> None:
    code = (
        "import envs, sb3_selfreflect, gymnasium as gym; print(envs.PROJECT); print(sb3_selfreflect.__file__); "
        "print(type(gym.make('sb3_selfreflect.envs:VisualHoming-v0').unwrapped).__module__)"
    )
    result = run(venv, str(venv / "python"), "-c", code)
    assert result.returncode == 0, result.stderr[-2000:]
    project, package, module = result.stdout.split("\n")[:3]
    assert project == "another project" and module == "sb3_selfreflect.envs.homing.visual_homing"
    assert Path(package).is_relative_to(venv.parent), f"not the wheel's: {package}"


def test_train_with_the_shipped_entry_from_an_empty_folder(venv: Path) -> None:
    result = run(venv, str(venv / "sb3-selfreflect"), "train", "--algo", "selfreflect_ac", "--env", "GridHoming-v0",
                 "-n", "300", "-f", "logs")  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert (venv.parents[1] / "empty" / "logs/selfreflect_ac/GridHoming-v0_1/GridHoming-v0.zip").is_file()


def test_the_paper_from_an_empty_folder(venv: Path) -> None:
    result = run(venv, str(venv / "sb3-selfreflect"), "paper", "--seed", "0", "--out", "paper", timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert (venv.parents[1] / "empty" / "paper/seed_0/episodes.json").is_file()


def test_the_car_studio_serves_its_page_from_the_wheel(venv: Path) -> None:
    port, camera = free_ports(2)
    command = [str(venv / "sb3-selfreflect"), "car-studio", "--port", str(port), "--camera-port", str(camera)]
    studio = subprocess.Popen(
        command, cwd=venv.parents[1] / "empty", stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        _, address = studio_address(studio)
        page = urllib.request.urlopen(address.group(1), timeout=10).read().decode()
        assert '<canvas id="map"' in page
    finally:
        studio.terminate()
        studio.wait(timeout=30)
