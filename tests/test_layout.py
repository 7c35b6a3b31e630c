"""The package's layers (worlds → library → vision → experiments), how it installs, and its one source of defaults."""

import ast
import importlib.util
import inspect
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from sb3_contrib import RecurrentPPO
from stable_baselines3 import A2C

from sb3_selfreflect import SelfReflectAC
from sb3_selfreflect.experiments.protocol import REFLECTION_PRESET, SELFREFLECT_PRESET, ProtocolConfig
from sb3_selfreflect.experiments.zoo import ZOO_CONFIGS, ZOO_KEYS

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sb3_selfreflect"
# What each part may not import. The library is common/ and selfreflect_ac/.
WORLDS = PACKAGE / "envs"
FORBIDDEN = {
    # The worlds know nothing of the learning: any RL library may use them.
    WORLDS: tuple(
        f"sb3_selfreflect.{part}" for part in ("common", "selfreflect_ac", "vision", "experiments", "studio")
    ),
    PACKAGE / "common": ("sb3_selfreflect.selfreflect_ac", "sb3_selfreflect.vision", "sb3_selfreflect.experiments"),
    PACKAGE / "selfreflect_ac": ("sb3_selfreflect.vision", "sb3_selfreflect.experiments"),
    PACKAGE / "vision": ("sb3_selfreflect.selfreflect_ac", "sb3_selfreflect.experiments"),
    # The CLI starts the studio by its module's name; nothing below imports it.
    PACKAGE / "experiments": ("sb3_selfreflect.studio",),
    PACKAGE / "studio": ("sb3_selfreflect.vision",),
}


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at any depth of its code."""
    modules = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules.add(node.module)
    return modules


@pytest.mark.parametrize("folder", list(FORBIDDEN), ids=lambda folder: folder.relative_to(ROOT).as_posix())
def test_each_layer_imports_only_the_layers_below_it(folder: Path) -> None:
    for path in folder.rglob("*.py"):
        for module in imported_modules(path):
            for forbidden in FORBIDDEN[folder]:
                assert not (module == forbidden or module.startswith(forbidden + ".")), f"{path.name} imports {module}"
            assert module != "sb3_selfreflect", f"{path.name} imports the top-level package"
            if folder.name in ("common", "selfreflect_ac") and module.startswith("sb3_selfreflect.envs"):
                assert module == "sb3_selfreflect.envs.actions", (
                    f"the library imports a world: {path.name} imports {module}"
                )


def test_no_grab_bag_modules() -> None:
    names = {path.name for path in PACKAGE.rglob("*.py")}
    assert not names & {"utils.py", "helpers.py", "misc.py", "common.py"}


def test_the_worlds_do_not_import_the_hardware_link() -> None:
    # A new world is a folder of sb3_selfreflect/envs/ and a register() call; none of them loads nxt-python.
    for package in ("homing", "car", "grid"):
        for path in (WORLDS / package).rglob("*.py"):
            for module in imported_modules(path):
                link = module.startswith(("sb3_selfreflect.envs.nxt", "nxt"))
                assert not link, f"{path.relative_to(ROOT)} imports {module}"
    loaded = subprocess.run(
        [sys.executable, "-c", "import sys, sb3_selfreflect.envs; print(' '.join(sorted(sys.modules)))"],
        capture_output=True, text=True, check=True, cwd=ROOT,
    ).stdout.split()  # fmt: skip
    link = [m for m in loaded if m.startswith(("sb3_selfreflect.envs.nxt", "nxt"))]
    assert not link, "importing the worlds loads the robot's link"
    worlds = {
        f"sb3_selfreflect.envs.{world}" for world in ("homing.visual_homing", "car.sonar_car", "grid.grid_homing")
    }
    assert worlds <= set(loaded)


def test_the_worlds_make_from_a_bare_interpreter_by_module_and_id() -> None:
    # Gymnasium's "module:Env-v0" imports the module that registers the id: no import beforehand.
    code = (
        "import gymnasium as gym; "
        "env = gym.make('sb3_selfreflect.envs:GridHoming-v0'); print(type(env.unwrapped).__module__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert out.strip() == "sb3_selfreflect.envs.grid.grid_homing"


def constructor_defaults(cls: type) -> dict:
    return {
        name: parameter.default
        for name, parameter in inspect.signature(cls.__init__).parameters.items()
        if parameter.default is not inspect.Parameter.empty
    }


@pytest.mark.parametrize(
    ("config", "algorithm"),
    [("selfreflect_ac.yml", SelfReflectAC), ("a2c.yml", A2C), ("ppo_lstm.yml", RecurrentPPO)],
)
def test_yaml_entries_name_only_what_differs_from_the_constructor(config: str, algorithm: type) -> None:
    defaults = constructor_defaults(algorithm)
    for env_id, entry in yaml.safe_load((ZOO_CONFIGS / config).read_text()).items():
        restated = {k: v for k, v in entry.items() if k not in ZOO_KEYS and k in defaults and defaults[k] == v}
        assert not restated, f"{config}, {env_id}: {restated} restate the constructor's defaults"


def test_the_protocol_preset_names_only_its_differences() -> None:
    defaults = constructor_defaults(SelfReflectAC)
    assert SELFREFLECT_PRESET and all(defaults[k] != v for k, v in SELFREFLECT_PRESET.items())


def test_the_visual_homing_yaml_entry_is_the_protocols_selfreflect_ac() -> None:
    # YAML cannot call make_model(): its entry must stay what the protocol builds, the constructor's
    # defaults with the protocol's preset and ε annealed over the 30 training episodes.
    entry = yaml.safe_load((ZOO_CONFIGS / "selfreflect_ac.yml").read_text())["VisualHoming-v0"]
    hyperparameters = {k: v for k, v in entry.items() if k not in ZOO_KEYS}
    assert hyperparameters == {**SELFREFLECT_PRESET, "exploration_episodes": ProtocolConfig().training_episodes}
    (reflection,) = [
        c for c in entry["callback"] if isinstance(c, dict) and "sb3_selfreflect.SelfReflectionCallback" in c
    ]
    assert (
        reflection["sb3_selfreflect.SelfReflectionCallback"] == REFLECTION_PRESET == ProtocolConfig().reflection_kwargs
    )


@pytest.mark.parametrize("script", sorted((ROOT / "scripts").glob("*.py")), ids=lambda path: path.name)
def test_every_script_imports(script: Path, monkeypatch, tmp_path) -> None:
    # A script's own imports are checked by nothing else until someone runs it (a renamed function
    # of bench_general.py once broke diagnose_general.py); their main() runs only as __main__.
    # In an empty folder: the quickstart runs as it is imported, and saves its model where it runs.
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location(f"script_{script.stem}", script)
    assert spec is not None and spec.loader is not None
    spec.loader.exec_module(importlib.util.module_from_spec(spec))


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="not a git checkout")
def test_no_trained_model_or_weights_are_kept_in_the_repository() -> None:
    # A model is what a command makes (the quickstart's zip, a run's policy.pth), not a source.
    tracked = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, check=True).stdout
    models = [name for name in tracked.split() if name.endswith((".zip", ".pth", ".pt", ".pkl", ".npz", ".onnx"))]
    assert models == []


def test_every_subpackage_has_a_layer_rule() -> None:
    subpackages = {path.parent for path in PACKAGE.glob("*/__init__.py")}
    assert subpackages == set(FORBIDDEN)
