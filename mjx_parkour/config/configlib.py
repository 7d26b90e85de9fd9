"""Generic machinery for configs built from nested frozen dataclasses.

A config file is a Python file under ``configs/`` (or anywhere on disk) that defines
``get_config()`` returning a dataclass. The command line is ``config=NAME key.sub=value ...``;
each override is parsed according to the declared type of the field it sets and applied with
``dataclasses.replace``, and then every dataclass in the tree that defines ``validate()`` is
validated. Resolved configs round-trip through JSON with :func:`save_json` / :func:`load_json`.
:func:`from_items` builds any dataclass from ``key=value`` items the same way: it parses the
arguments of every entry point (``mjx_parkour.config.cli``).

This module knows nothing about the concrete ``TrainConfig``; the package's ``__init__.py``
(``mjx_parkour.config``) composes these functions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import enum
import hashlib
import importlib.util
import json
import math
import os
import sys
import time
import traceback
import typing
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

from mjx_parkour.config.parse import BadValue, convert, type_name


class ConfigError(ValueError):
    """A config file, override, or JSON config is invalid; the message says what and where."""


def load_config_file(name_or_path: str, configs_dir: Path) -> Any:
    """Runs a config file and returns the dataclass its ``get_config()`` builds.

    Args:
        name_or_path: ``"moe_dense"`` or ``"moe_dense.py"`` (looked up in ``configs_dir``), or a
            filesystem path to a ``.py`` file (anything containing a path separator).
        configs_dir: directory holding the named configs, usually the repo's ``configs/``.
    Returns:
        The config dataclass, not yet overridden or validated.
    Raises:
        ConfigError: the file does not exist (the message lists the configs in ``configs_dir``),
            raises (the message names the file, line and error), defines no callable
            ``get_config``, or it returns something other than a dataclass.
    """
    path = _resolve_config_path(name_or_path, Path(configs_dir))
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    module_name = f"_mjx_parkour_config_{path.stem}_{digest}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"cannot load config file {str(path)!r}")
    module = importlib.util.module_from_spec(spec)
    # Registered so dataclasses and typing.get_type_hints can resolve the file's annotations.
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        raise _file_error(path, "running it", e) from e
    get_config = getattr(module, "get_config", None)
    if not callable(get_config):
        raise ConfigError(f"config file {str(path)!r} does not define a get_config() function")
    try:
        cfg = get_config()
    except Exception as e:
        raise _file_error(path, "get_config()", e) from e
    if not _is_dataclass_instance(cfg):
        raise ConfigError(
            f"get_config() in {str(path)!r} must return a dataclass instance, "
            f"got {type(cfg).__name__}"
        )
    return cfg


def _file_error(path: Path, what: str, e: Exception) -> ConfigError:
    """Names the file and the innermost of its lines in the traceback (the error may come from a
    config class it calls, e.g. a ValueError of EnvConfig)."""
    lines = [f.lineno for f in traceback.extract_tb(e.__traceback__) if Path(f.filename) == path]
    if isinstance(e, SyntaxError) and e.lineno is not None:
        lines.append(e.lineno)
    where = f", line {lines[-1]}" if lines else ""
    return ConfigError(f"config file {str(path)!r}{where}: {what} raised {type(e).__name__}: {e}")


def available_configs(configs_dir: Path) -> list[str]:
    """Names of the config files in ``configs_dir`` (``*.py`` without ``__init__``/``_private``)."""
    configs_dir = Path(configs_dir)
    if not configs_dir.is_dir():
        return []
    return sorted(p.stem for p in configs_dir.glob("*.py") if not p.name.startswith("_"))


def load(name_or_path: str, overrides: Sequence[str], configs_dir: Path) -> Any:
    """:func:`load_config_file`, then :func:`apply_overrides` (which validates)."""
    return apply_overrides(load_config_file(name_or_path, configs_dir), overrides)


def apply_overrides(cfg: Any, overrides: Sequence[str]) -> Any:
    """Applies ``a.b.c=value`` overrides in order, then validates the whole tree.

    Args:
        cfg: a (usually frozen) dataclass, possibly with nested dataclass fields.
        overrides: items ``dotted.key=value``; the value is parsed by the field's declared type:
            int, float, bool (true/false/1/0), str (optionally quoted), ``None`` for Optional
            fields (none/null), tuples as ``(512,256,128)``, ``512,256,128`` or ``()``, unions
            such as ``int | None``, ``Literal[...]``, enums (by name or value) and ``Path``.
    Returns:
        A new dataclass; ``cfg`` is unchanged.
    Raises:
        ConfigError: unknown key (lists the valid keys at that level), a value that does not
            parse as the field's type, an item without ``=``, or a failed ``validate()``.
    """
    for item in overrides:
        key = _item_key(item)
        cfg = _set_path(cfg, key.split("."), item.partition("=")[2].strip(), key)
    validate_tree(cfg)
    return cfg


def validate_tree(cfg: Any) -> None:
    """Calls ``validate()`` on every dataclass in the tree that defines it, children first.

    Raises:
        ConfigError: wrapping a ``ValueError`` from a ``validate()``, naming where it failed.
    """
    _validate(cfg, "")


def split_items(cls: type, argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Splits ``key=value`` items into those that set a top-level field of ``cls`` and the rest.

    Used where one command line sets two things, e.g. train's run arguments (``config=``,
    ``resume=``) and the overrides of the config they load.

    Returns:
        ``(own, rest)``, each in command-line order.
    Raises:
        ConfigError: an item has no ``=`` or an empty key.
    """
    names = _init_fields(cls)
    own, rest = [], []
    for item in argv:
        key = _item_key(item)
        (own if key in names else rest).append(item)
    return own, rest


def from_items(cls: type, items: Sequence[str], values: Mapping[str, Any] | None = None) -> Any:
    """Builds a dataclass of type ``cls`` from ``key=value`` items over its top-level fields.

    Each value is parsed by its field's declared type as :func:`apply_overrides` parses it;
    fields not given take their defaults, and the result is validated (:func:`validate_tree`).

    Args:
        cls: a (usually frozen) dataclass; fields without a default must be given.
        items: ``key=value`` strings.
        values: field values that are already typed (say, a command line's positional items).
    Raises:
        ConfigError: an item without ``=``, an unknown key (lists the valid ones), a key given
            twice, a value that does not parse as its field's type, a missing required key, or a
            failed ``validate()``.
    """
    fields = _init_fields(cls)
    hints = type_hints(cls)
    kwargs: dict[str, Any] = dict(values or {})
    raw_given: dict[str, str] = {}
    for item in items:
        key = _item_key(item)
        raw = item.partition("=")[2].strip()
        if key not in fields:
            raise _unknown_key(key, "", fields)
        if key in kwargs:
            before = raw_given.get(key, kwargs[key])
            raise ConfigError(f"{key}= given twice ({before!r} and {raw!r})")
        kwargs[key] = _parse_field(hints.get(key, Any), raw, key)
        raw_given[key] = raw
    missing = _missing_required(fields, kwargs)
    if missing:
        raise ConfigError(f"missing required keys: {', '.join(missing)}")
    obj = cls(**kwargs)
    validate_tree(obj)
    return obj


def to_dict(cfg: Any) -> Any:
    """Converts a dataclass tree to JSON-compatible values (tuples become lists).

    Only ``init=True`` fields are written, so :func:`from_dict` can rebuild the object;
    derived ``@property`` values are never written.
    """
    if _is_dataclass_instance(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.init}
    if isinstance(cfg, enum.Enum):
        return to_dict(cfg.value)
    if isinstance(cfg, Path):
        return str(cfg)
    if isinstance(cfg, Mapping):
        return {str(k): to_dict(v) for k, v in cfg.items()}
    if isinstance(cfg, list | tuple):
        return [to_dict(v) for v in cfg]
    if cfg is None or isinstance(cfg, bool | int | float | str):
        return cfg
    if hasattr(cfg, "item") and getattr(cfg, "shape", None) == ():
        return cfg.item()  # numpy scalars
    raise ConfigError(f"cannot convert {type(cfg).__name__} value {cfg!r} to JSON")


def dotted(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config dict (``to_dict``'s) as ``{dotted key: value}``."""
    out = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def from_dict(cls: type, d: Mapping[str, Any]) -> Any:
    """Rebuilds a dataclass of type ``cls`` from :func:`to_dict` output.

    Keys missing from ``d`` take the field's default. Does not call ``validate()``.

    Raises:
        ConfigError: unknown keys, missing required keys, or values of the wrong type.
    """
    if not isinstance(d, Mapping):
        raise ConfigError(f"a {cls.__name__} config must be a JSON object, got {d!r}")
    return _dataclass_from_json(cls, d, "")


def save_json(cfg: Any, path: str | os.PathLike) -> None:
    """Writes a dataclass (or a JSON-compatible mapping) to ``path`` atomically, indented.

    Raises:
        OSError: it could not be written (one line naming ``path``); an older file stays whole.
    """
    data = to_dict(cfg)
    text = json.dumps(data, indent=2) + "\n"
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{time.monotonic_ns()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # Mode 0o666 less the umask, as open() gives the run's other files (mkstemp gives 0600).
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise OSError(f"could not write {str(path)!r}: {e.strerror or e}") from e
        raise


def load_json(cls: type, path: str | os.PathLike) -> Any:
    """Reads a config written by :func:`save_json` into ``cls`` and validates it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {str(path)!r} does not exist")
    with path.open() as f:
        data = json.load(f)
    cfg = from_dict(cls, data)
    validate_tree(cfg)
    return cfg


def _resolve_config_path(name_or_path: str, configs_dir: Path) -> Path:
    if os.sep in name_or_path or "/" in name_or_path:
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(f"config file {name_or_path!r} does not exist")
        return path
    name = name_or_path if name_or_path.endswith(".py") else name_or_path + ".py"
    path = configs_dir / name
    if not path.is_file():
        names = ", ".join(available_configs(configs_dir)) or "(none)"
        raise ConfigError(
            f"unknown config {name_or_path!r}: no {name} in {str(configs_dir)!r}; "
            f"available configs: {names}"
        )
    return path


def _is_dataclass_instance(obj: Any) -> bool:
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)


def _init_fields(obj_or_cls: Any) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(obj_or_cls) if f.init}


def type_hints(cls: type) -> dict[str, Any]:
    """The resolved field annotations of a dataclass (unresolvable ones as Any)."""
    try:
        return typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - an unresolvable annotation falls back to untyped parsing
        return {f.name: Any if isinstance(f.type, str) else f.type for f in dataclasses.fields(cls)}


def _unknown_key(name: str, prefix: str, valid: Collection[str]) -> ConfigError:
    full = f"{prefix}.{name}" if prefix else name
    where = f"under {prefix!r}" if prefix else "at the top level"
    close = difflib.get_close_matches(name, list(valid), n=1)
    hint = f" (did you mean {f'{prefix}.{close[0]}' if prefix else close[0]!r}?)" if close else ""
    return ConfigError(
        f"unknown key {full!r}{hint}; valid keys {where}: {', '.join(sorted(valid))}"
    )


def _set_path(obj: Any, parts: list[str], raw: str, full: str, depth: int = 0) -> Any:
    prefix = ".".join(full.split(".")[:depth])
    if not _is_dataclass_instance(obj):
        raise ConfigError(
            f"cannot set {full!r}: {prefix!r} is not a nested config "
            f"(it holds a {type(obj).__name__})"
        )
    name = parts[0]
    fields = _init_fields(obj)
    if name not in fields:
        raise _unknown_key(name, prefix, fields)
    if len(parts) > 1:
        child = _set_path(getattr(obj, name), parts[1:], raw, full, depth + 1)
        return dataclasses.replace(obj, **{name: child})
    tp = type_hints(type(obj)).get(name, Any)
    if _is_dataclass_instance(getattr(obj, name)) or (
        isinstance(tp, type) and dataclasses.is_dataclass(tp)
    ):
        sub = ", ".join(sorted(_init_fields(getattr(obj, name) or tp)))
        raise ConfigError(f"{full!r} is a nested config; set its fields instead: {sub}")
    return dataclasses.replace(obj, **{name: _parse_field(tp, raw, full)})


def _parse_field(tp: Any, raw: str, full: str) -> Any:
    try:
        return convert(tp, raw, True)
    except BadValue:
        raise ConfigError(f"{full} expects {type_name(tp)}, got {raw!r}") from None


def _item_key(item: str) -> str:
    key, sep, _ = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"argument {item!r} is not of the form key=value")
    return key.strip()


def _missing_required(fields: Mapping[str, dataclasses.Field], given: Collection[str]) -> list[str]:
    return [
        name
        for name, f in fields.items()
        if f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
        and name not in given
    ]


def _validate(obj: Any, path: str) -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        # A non-finite setting passes every `x > 0` check and diverges or overflows later.
        raise ConfigError(f"{path or 'value'} must be a finite number, got {obj}")
    if _is_dataclass_instance(obj):
        for f in dataclasses.fields(obj):
            _validate(getattr(obj, f.name), f"{path}.{f.name}" if path else f.name)
        validate = getattr(obj, "validate", None)
        if callable(validate):
            try:
                validate()
            except ConfigError:
                raise
            except ValueError as e:
                where = f"{path!r}" if path else "the top level"
                raise ConfigError(f"invalid config at {where}: {e}") from e
    elif isinstance(obj, tuple | list):
        for i, item in enumerate(obj):
            _validate(item, f"{path}[{i}]")


def _dataclass_from_json(cls: type, d: Any, path: str) -> Any:
    if not isinstance(d, Mapping):
        raise BadValue
    fields = _init_fields(cls)
    unknown = [k for k in d if k not in fields]
    if unknown:
        raise _unknown_key(unknown[0], path, fields)
    hints = type_hints(cls)
    kwargs = {}
    for key, value in d.items():
        key_path = f"{path}.{key}" if path else key
        tp = hints.get(key, Any)
        try:
            kwargs[key] = convert(tp, value, False, key_path, _dataclass_from_json)
        except BadValue:
            raise ConfigError(f"{key_path} expects {type_name(tp)}, got {value!r}") from None
    missing = _missing_required(fields, kwargs)
    if missing:
        where = f"under {path!r}" if path else "at the top level"
        raise ConfigError(f"missing required keys {where}: {', '.join(missing)}")
    return cls(**kwargs)
