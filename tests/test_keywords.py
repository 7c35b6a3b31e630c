"""Keyword arguments from text: command lines' KEY=VALUE items and rl-zoo3's keyword strings, read without eval."""

import pytest
import torch as th

from sb3_selfreflect.experiments.keywords import key_values, literal_keywords


def test_command_line_values_read_as_yaml_with_numbers_as_numbers() -> None:
    values = key_values(["lr=3e-4", "n=1e5", "steps=2048", "on=true", "angles=[0, 90]", "policy=dict(a=1)"])
    assert values == {"lr": 3e-4, "n": 1e5, "steps": 2048, "on": True, "angles": [0, 90], "policy": "dict(a=1)"}
    assert key_values([]) == {}
    for bad in ("layout", "=block", "forward step=1", "x=[1, 2"):
        with pytest.raises(ValueError, match=r"is not KEY=VALUE|the value is not YAML"):
            key_values([bad])


def test_rl_zoo3_keyword_strings_are_read_as_literals_and_torch_classes() -> None:
    namespace = {"nn": th.nn}
    text = "dict(net_arch=dict(pi=[64, 64], vf=[32]), activation_fn=nn.ReLU, ortho_init=False, log_std_init=-2.0)"
    assert literal_keywords(text, namespace) == {
        "net_arch": {"pi": [64, 64], "vf": [32]},
        "activation_fn": th.nn.ReLU,
        "ortho_init": False,
        "log_std_init": -2.0,
    }
    assert literal_keywords("{'norm_obs': True, 'clip_obs': 10.0}") == {"norm_obs": True, "clip_obs": 10.0}
    assert literal_keywords("dict(lstm_hidden_size=64)") == {"lstm_hidden_size": 64}
    signed = literal_keywords("dict(a=-3, b=+1.5, c=None, d=(1, 'x'), e=[-1e-3], f=b'z')")
    assert signed == {"a": -3, "b": 1.5, "c": None, "d": (1, "x"), "e": [-0.001], "f": b"z"}
    assert type(signed["a"]) is int and type(signed["d"]) is tuple


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("dict(x=__import__('os').system('true'))", "is not a literal"),
        ("dict(x=1 + 2)", "is not a literal"),
        ("dict(x=-'a')", "is not a literal"),
        ("dict(x=-True)", "is not a literal"),
        ("dict(x=not 1)", "is not a literal"),
        ("dict(activation_fn=nn.ReLU)", "is not a literal"),  # no namespace given: nn is unknown
        ("dict(f=nn.functional)", "is not a class of nn"),
        ("dict(**other)", r"positional or \*\* arguments"),
        ("[1, 2]", "is not a dict"),
        ("dict(a=", "is not a Python expression"),
    ],
)
def test_anything_but_literals_is_refused_before_it_runs(text: str, message: str) -> None:
    namespace = {"nn": th.nn} if "functional" in text else {}
    with pytest.raises(ValueError, match=message):
        literal_keywords(text, namespace)
