"""The base of every YAML schema: strict pydantic models, YAML files, one-sentence validation errors.

The plan (:mod:`eelrom.config`) and the robot file (:mod:`eelrom.mesh.robot_file`) are both
built on :class:`Strict`; this module imports neither.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from .errors import ConfigError
from .fem import params


class Strict(BaseModel):
    """Base model: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, validate_default=True)

    def to(self, cls: type) -> Any:
        """This section's values as the plain dataclass ``cls`` of the numerical code (its fields only).

        Returns
        -------
        An instance of ``cls``, lists turned into tuples.
        """
        return cls(**params.frozen({k: v for k, v in self.model_dump().items() if k in cls.__dataclass_fields__}))


def load_yaml(path: str | Path) -> dict:
    """The mapping at the top of the YAML file ``path``.

    Returns
    -------
    dict

    Raises
    ------
    ConfigError
        When the file is missing, not YAML, or holds no mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top level")
    return data


def format_validation_error(exc: ValidationError, root: type[BaseModel], prefix: str = "") -> str:
    """The first error of ``exc``, raised validating the model ``root`` (at ``prefix``), as one sentence.

    Returns
    -------
    str
        Names the key and, for an unknown one, the keys allowed beside it.
    """
    errs = exc.errors()
    e = errs[0]
    loc = ".".join(str(p) for p in (prefix.split(".") if prefix else []) + list(e["loc"]))
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        text = f"unknown config key '{loc}'"
        parent = _model_at(root, [str(p) for p in (prefix.split(".") if prefix else []) + list(e["loc"])][:-1])
        if parent is not None:
            text += f" (allowed: {', '.join(parent.model_fields)})"
    elif not e["loc"]:
        text = f"invalid config{(' ' + loc) if loc else ''}: {msg}"
    else:
        text = f"invalid config value {loc} = {e.get('input')!r}: {msg}"
    if len(errs) > 1:
        text += f" (and {len(errs) - 1} more)"
    return text


def _model_at(model: type[BaseModel], path: list[str]) -> type[BaseModel] | None:
    for p in path:
        field = model.model_fields.get(p)
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return None
        model = field.annotation
    return model


def canonical_json(obj: Any) -> str:
    """Deterministic JSON: sorted keys, no whitespace; pydantic models are dumped first."""
    if isinstance(obj, BaseModel):
        obj = obj.model_dump(mode="json")
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
