"""The package's layers (envs → library → vision → experiments) and its one source of defaults."""

import ast
import inspect
from pathlib import Path

import pytest
import yaml
from sb3_contrib import RecurrentPPO
from stable_baselines3 import A2C

from sb3_selfreflect import SelfReflectAC, paper_hyperparameters
from sb3_selfreflect.experiments.protocol import SELFREFLECT_PRESET
from sb3_selfreflect.experiments.zoo import ZOO_KEYS

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sb3_selfreflect"
# What each part may not import. The library is common/ and selfreflect_ac/.
FORBIDDEN = {
    ROOT / "envs": ("sb3_selfreflect",),
    PACKAGE / "common": ("sb3_selfreflect.selfreflect_ac", "sb3_selfreflect.vision", "sb3_selfreflect.experiments"),
    PACKAGE / "selfreflect_ac": ("sb3_selfreflect.vision", "sb3_selfreflect.experiments"),
    PACKAGE / "vision": ("sb3_selfreflect.selfreflect_ac", "sb3_selfreflect.experiments"),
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
    for path in folder.glob("*.py"):
        for module in imported_modules(path):
            for forbidden in FORBIDDEN[folder]:
                assert not (module == forbidden or module.startswith(forbidden + ".")), f"{path.name} imports {module}"
            if folder != ROOT / "envs":  # inside the package, the top-level module would import itself
                assert module != "sb3_selfreflect", f"{path.name} imports the top-level package"
            if folder.name in ("common", "selfreflect_ac") and module.startswith("envs"):
                assert module == "envs.actions", f"the library imports a world: {path.name} imports {module}"


def test_no_grab_bag_modules() -> None:
    names = {path.name for path in [*PACKAGE.rglob("*.py"), *(ROOT / "envs").glob("*.py")]}
    assert not names & {"utils.py", "helpers.py", "misc.py", "common.py"}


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
    for env_id, entry in yaml.safe_load((ROOT / "zoo_configs" / config).read_text()).items():
        restated = {k: v for k, v in entry.items() if k not in ZOO_KEYS and k in defaults and defaults[k] == v}
        assert not restated, f"{config}, {env_id}: {restated} restate the constructor's defaults"


def test_the_protocol_preset_names_only_its_differences() -> None:
    defaults = constructor_defaults(SelfReflectAC)
    assert SELFREFLECT_PRESET and all(defaults[k] != v for k, v in SELFREFLECT_PRESET.items())


def test_the_visual_homing_yaml_entry_is_the_papers_configuration() -> None:
    # YAML cannot call paper_hyperparameters(): its copy must stay equal to it (the actor step is the
    # protocol's, scaled to the features).
    entry = yaml.safe_load((ROOT / "zoo_configs" / "selfreflect_ac.yml").read_text())["VisualHoming-v0"]
    paper = paper_hyperparameters()
    policy_kwargs = eval(entry["policy_kwargs"])  # rl-zoo3 evaluates this string the same way
    assert policy_kwargs == paper.pop("policy_kwargs")
    paper.pop("actor_learning_rate")
    defaults = constructor_defaults(SelfReflectAC)  # the entry names only what differs from them
    assert {key: entry.get(key, defaults[key]) for key in paper} == paper
