"""Config overrides from command lines and node parameters, as the dotted keys `load_config`
takes: the pipeline switches every tool shares, and 'dotted.key=yaml-value' items (--set, the
node's `overrides`) with errors in one line that quote the item."""

from __future__ import annotations

from typing import Iterable

import yaml

from .errors import ConfigError

EXAMPLE = "e.g. lgr.topk=3"


def yaml_problem(exc: yaml.YAMLError) -> str:
    """What a YAML parser error says, in one line (without the position marks)."""
    parts = [getattr(exc, "context", None), getattr(exc, "problem", None)]
    text = ", ".join(p for p in parts if p) or str(exc)
    return " ".join(text.split())


def parse_override(item, source: str = "override") -> tuple[str, object]:
    """(key, value) of one 'dotted.key=yaml-value' item; ConfigError naming `source` and the
    item when it is not KEY=VALUE or its value is not YAML."""
    if not isinstance(item, str) or "=" not in item:
        raise ConfigError(f"{source} {item!r}: expected KEY=VALUE, {EXAMPLE}")
    key, text = item.split("=", 1)
    if not key.strip():
        raise ConfigError(f"{source} {item!r}: nothing before '='; expected KEY=VALUE, {EXAMPLE}")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(
            f"{source} {item!r}: the value {text!r} is not valid YAML "
            f"({yaml_problem(exc)}); expected KEY=VALUE with a YAML value, "
            f"{EXAMPLE}"
        ) from None
    return key.strip(), value


def parse_overrides(items: Iterable, source: str = "override") -> dict:
    """Dotted overrides of 'dotted.key=yaml-value' items (a later item wins)."""
    return dict(parse_override(item, source) for item in items)


def overrides_from_switches(
    matcher: str | None = None,
    max_iterations: int | None = None,
    no_classifier: bool = False,
    node_selection: str | None = None,
    refine: str | None = None,
    device: str | None = None,
    extra: Iterable[str] = (),
    source: str = "override",
) -> dict:
    """Dotted config overrides of the pipeline switches, then of the `extra` items."""
    ov: dict = {}
    if matcher:
        ov["matcher.name"] = matcher
    if max_iterations is not None:
        ov["pipeline.max_local_iterations"] = max_iterations
    if no_classifier:
        ov["classifier.enabled"] = False
    if node_selection:
        ov["refined_nodes.method"] = node_selection
    if refine:
        ov["pipeline.refine"] = refine
    if device:
        ov["pipeline.device"] = device
    ov.update(parse_overrides(extra, source))
    return ov
