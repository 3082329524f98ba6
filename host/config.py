"""Gains from a config file and from ``--gain NAME=VALUE``, under the paper's names.

The file is JSON (``{"Kp": 8000, "Kffc": 0.825}``) or TOML (top-level keys or a ``[gains]``
table). Command-line gains override the file. Values are checked by the controller itself
(names it does not know and non-finite numbers are refused there, with its list of gains).
"""

import json
import os

from r4cosim.host.errors import ConfigError

__all__ = ["load_gains", "split_item", "name_values"]


def _read_file(path):
    if not os.path.isfile(path):
        raise ConfigError(f"config file '{path}' not found")
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise ConfigError(f"config file '{path}' cannot be read: {e.strerror}") from None
    if path.lower().endswith(".toml"):
        import tomllib
        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"config file '{path}' is not valid TOML: {e}") from None
    else:
        try:
            data = json.loads(raw.decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"config file '{path}' is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file '{path}' must hold a table of gains by name")
    if "gains" in data:
        if not isinstance(data["gains"], dict):
            raise ConfigError(f"config file '{path}': 'gains' must be a table of NAME = VALUE")
        others = sorted(k for k in data if k != "gains")
        if others:    # keys beside the [gains] table would otherwise be ignored without a word
            raise ConfigError(f"config file '{path}' has keys outside its [gains] table: {', '.join(others)}; "
                              "put every gain in [gains]")
        data = data["gains"]
    return data


def split_item(flag, item):
    """``'NAME=VALUE'`` as (name, value), both stripped; ConfigError naming ``flag`` otherwise."""
    if not isinstance(item, str) or "=" not in item:
        raise ConfigError(f"{flag} needs NAME=VALUE, got '{item}'")
    k, v = item.split("=", 1)
    return k.strip(), v.strip()


def name_values(items, flag, what):
    """(name, value) pairs of a dict or of ``'NAME=VALUE'`` strings (as ``flag`` takes them; None:
    none); anything else is refused with ``what`` (e.g. "guards must be a dict of NAME: BOUND")."""
    if items is None:
        return []
    if isinstance(items, dict):
        return list(items.items())
    if isinstance(items, (str, bytes)) or not hasattr(items, "__iter__"):
        raise ConfigError(f"{what} or a list of 'NAME=VALUE' strings, got {items!r}")
    return [split_item(flag, item) for item in items]


def load_gains(config_path=None, gain_items=()):
    """Merge a config file and NAME=VALUE strings into one dict of gains (strings or numbers)."""
    gains = {}
    if config_path:
        gains.update(_read_file(config_path))
    gains.update(split_item("--gain", item) for item in gain_items or ())
    return gains
