"""Reading YAML files that must hold a mapping (configs, weights files), with errors naming the file."""
from __future__ import annotations

import os
from pathlib import Path

import yaml


def read_yaml_mapping(path: str | os.PathLike, what: str = "file") -> dict:
    """The mapping in the YAML file at ``path`` ({} for an empty file). Plain YAML only: nothing
    in it is evaluated. Raises FileNotFoundError or ValueError naming ``what`` and the path."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what} {p} does not exist")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{what} {p} is not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{what} {p} must hold a mapping of keys, got {type(data).__name__}")
    return data
