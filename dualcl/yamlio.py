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
    if p.is_dir():
        raise ValueError(f"{what} {p} is a folder, expected a YAML file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{what} {p} is not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{what} {p} must hold a mapping of keys, got {type(data).__name__}")
    return data


def number_hint(value) -> str:
    """For a value that was meant as a number but arrived as text: how to write it in YAML.
    YAML 1.1 (PyYAML) reads ``1e9`` or ``5e-4`` as strings: a float needs a dot and a signed
    exponent (``1.0e+9``, ``5.0e-4``) or plain digits. Empty for anything else."""
    if not isinstance(value, str):
        return ""
    try:
        number = float(value)
    except ValueError:
        return ""
    mantissa, exponent = f"{number:e}".split("e")
    mantissa = mantissa.rstrip("0") + ("0" if mantissa.rstrip("0").endswith(".") else "")
    return f" (YAML reads {value!r} as text, not a number: write it as {mantissa}e{int(exponent):+d} or in plain digits)"
