"""Keyword arguments from text: a command line's ``KEY=VALUE`` items, and rl-zoo3's keyword strings."""

import ast
import contextlib
from collections.abc import Mapping
from typing import Any

import yaml


def key_values(items: list[str]) -> dict[str, Any]:
    """
    ``KEY=VALUE`` items as keyword arguments, each value read as YAML (``true``, ``[0, 90]``,
    ``block``), and a string that is a number as the number (YAML 1.1 reads ``3e-4`` and ``1e5`` as
    strings).

    :param items: e.g. ``["layout=block", "forward_step=0.25"]``
    :raises ValueError: naming an item that is not ``KEY=VALUE`` with ``KEY`` a Python name
    """
    keywords: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"{item!r} is not KEY=VALUE with KEY a keyword's name (e.g. layout=block)")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ValueError(f"{item!r}: the value is not YAML") from error
        if isinstance(value, str):
            with contextlib.suppress(ValueError):
                value = float(value)
        keywords[key] = value
    return keywords


def literal_keywords(text: str, namespace: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """
    ``"{'norm_obs': True}"`` or ``"dict(net_arch=[64], activation_fn=nn.ReLU)"``, the ways rl-zoo3's
    YAML writes keyword arguments as a string, read without evaluating any code (rl-zoo3 ``eval``-s
    them): literals, ``dict(...)`` of them, and attributes of the modules in ``namespace`` (e.g.
    ``{"nn": torch.nn}``) that are classes.

    :raises ValueError: naming what is neither
    """
    try:
        expression = ast.parse(text.strip(), mode="eval").body
    except SyntaxError as error:
        raise ValueError(f"{text!r} is not a Python expression") from error
    value = _literal(expression, namespace or {})
    if not isinstance(value, dict):
        raise ValueError(f"{text!r} is not a dict of keyword arguments")
    return value


def _literal(node: ast.expr, namespace: Mapping[str, Any]) -> Any:
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
        if node.args or any(keyword.arg is None for keyword in node.keywords):
            raise ValueError("dict(...) with positional or ** arguments")
        return {keyword.arg: _literal(keyword.value, namespace) for keyword in node.keywords}
    if isinstance(node, ast.Dict):
        if any(key is None for key in node.keys):
            raise ValueError("a dict with ** unpacking")
        return {_literal(key, namespace): _literal(value, namespace) for key, value in zip(node.keys, node.values)}  # type: ignore[arg-type]
    if isinstance(node, ast.List | ast.Tuple):
        items = [_literal(item, namespace) for item in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in namespace:
        found = getattr(namespace[node.value.id], node.attr, None)
        if not isinstance(found, type):
            raise ValueError(f"{node.value.id}.{node.attr} is not a class of {node.value.id}")
        return found
    if isinstance(node, ast.Constant):
        return node.value
    if (
        isinstance(node, ast.UnaryOp)
        and isinstance(node.op, ast.USub | ast.UAdd)
        and isinstance(node.operand, ast.Constant)
    ):
        number = node.operand.value
        if type(number) in (int, float):
            return -number if isinstance(node.op, ast.USub) else number  # type: ignore[operator]
    raise ValueError(f"{ast.unparse(node)!r} is not a literal")
