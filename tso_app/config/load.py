"""Reading the config: a TOML file (the packaged default, or --config), validated against
``tso_app.config.schema``, and ``--set`` overrides applied on top. Every problem is a
``BadInput`` with one line naming the file and the key (``tso_app.config.messages``)."""

from __future__ import annotations

import re
import stat
from pathlib import Path
from typing import Any

from pydantic import (
    ValidationError,
)

from tso_app.errors import BadInput

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from tso_app.config.messages import toml_syntax_error, validation_error_to_bad_input
from tso_app.config.schema import MAX_CONFIG_BYTES, SECTIONS, AppConfig, toml_value

# --------------------------------------------------------------------------- loading


def default_config_path() -> Path:
    """The packaged default config.

    One source of truth: the top-level ``config.toml`` (the commented file users copy).
    ``tso_app/default_config.toml`` is a symlink to it in the source tree, and a real copy
    inside a built wheel (package data), so both an editable and a normal install find it.
    """
    here = Path(__file__).resolve().parents[1]
    packaged = here / "default_config.toml"
    if packaged.is_file():
        return packaged
    top = here.parent / "config.toml"
    if top.is_file() and (here.parent / "pyproject.toml").is_file():
        return top
    raise BadInput(
        "the packaged default config is missing from this install; pass --config PATH",
        file=packaged,
    )


def load_config(path: str | Path | None = None) -> AppConfig:
    """Read and validate a config file (None: the packaged default).

    Raises BadInput (one line naming the file and the key) for a missing or unreadable
    file, a TOML syntax error, an unknown key, a wrong type or a value out of range.
    """
    p = default_config_path() if path is None else Path(path)
    label = str(p if path is None else path)
    try:
        st = p.stat()
        if stat.S_ISDIR(st.st_mode):
            raise BadInput("is a folder; expected a TOML config file", file=label)
        if not stat.S_ISREG(st.st_mode):  # a FIFO would block forever, /dev/zero never end
            raise BadInput("is not a regular file (a pipe or a device?); expected a TOML config file", file=label)
        if st.st_size > MAX_CONFIG_BYTES:
            raise BadInput(f"is {st.st_size} bytes; a config file is at most {MAX_CONFIG_BYTES}", file=label)
        with open(p, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise BadInput("config file not found", file=label) from None
    except OSError as e:
        raise BadInput(f"cannot read the config file: {e.strerror or e}", file=label) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise BadInput(f"not UTF-8 text (bad byte at offset {e.start})", file=label) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise toml_syntax_error(e, label) from None
    except RecursionError:
        raise BadInput("TOML nested too deeply to be a config", file=label) from None
    cfg = validate_config(data, label)
    cfg._source = p.resolve()
    return cfg


def validate_config(data: dict[str, Any], label: str) -> AppConfig:
    """Validate an already parsed config; ``label`` names its origin in error messages."""
    try:
        return AppConfig.model_validate(data)
    except ValidationError as e:
        missing = _missing_keys(e)
        if missing:
            raise _missing_keys_error(missing, label) from None
        raise validation_error_to_bad_input(e, label) from None
    except RecursionError:
        raise BadInput("nested too deeply to be a config", file=label) from None


def _missing_keys(e: ValidationError) -> list[tuple[str, ...]]:
    """The keys (or sections) a config lacks, when that is all that is wrong with it."""
    errors = e.errors(include_url=False)
    if not errors or any(err["type"] != "missing" for err in errors):
        return []
    return [tuple(str(x) for x in err["loc"]) for err in errors]


def _missing_keys_error(missing: list[tuple[str, ...]], label: str) -> BadInput:
    """One line: the keys an older config lacks, with the packaged config's values."""
    try:
        packaged = tomllib.loads(default_config_path().read_text())
    except (BadInput, OSError, tomllib.TOMLDecodeError):
        packaged = {}
    parts = []
    for loc in missing:
        if len(loc) == 1:
            parts.append(f"[{loc[0]}] (the whole section)")
            continue
        value = packaged.get(loc[0], {}).get(loc[1])
        shown = "" if value is None else f" = {toml_value(value)}"
        parts.append(f"[{loc[0]}] {loc[1]}{shown}")
    n = len(parts)
    return BadInput(f"missing {n} key{'s' if n > 1 else ''} that this version needs (the packaged config.toml has "
                    f"them): {'; '.join(parts)}", file=label)


def parse_override(text: str) -> tuple[str, Any]:
    """``"section.key=VALUE"`` -> (dotted key, value). VALUE is read as a TOML value
    (``5``, ``0.1``, ``true``, ``[0, 1]``, ``"x"``); anything else is taken as a bare string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(r"[A-Za-z_][\w]*\.[A-Za-z_][\w]*", key):
        raise BadInput("expected SECTION.KEY=VALUE, e.g. episode.max_steps=5", field=f"--set {text}")
    value = value.strip()
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value


def apply_overrides(cfg: AppConfig, overrides: "list[tuple[str, Any]] | tuple[str, Any]",
                    value: Any = None) -> AppConfig:
    """A new, validated config with every ``(section.key, value)`` of ``overrides`` set (cfg is
    unchanged). All are applied first and the result validated once, so coupled keys
    (``workspace_min`` and ``workspace_max``) are judged together, whatever their order. The
    old form ``apply_overrides(cfg, "section.key", value)`` sets one."""
    if isinstance(overrides, str):
        overrides = [(overrides, value)]
    data = cfg.model_dump()
    keys = []
    for dotted_key, v in overrides:
        section, _, key = dotted_key.partition(".")
        if not key or section not in data:
            allowed = ", ".join(SECTIONS)
            raise BadInput(f"unknown section {section!r}; allowed: {allowed}", field=f"--set {dotted_key}")
        data[section][key] = list(v) if isinstance(v, tuple) else v
        keys.append(dotted_key)
    if not keys:
        return cfg
    try:
        new = validate_config(data, "--set " + ", --set ".join(dict.fromkeys(keys)))
    except BadInput as e:
        raise _blame_the_override(e, keys) from None
    new._source = cfg.source
    new._overridden = cfg._overridden | frozenset(keys)
    return new


def _blame_the_override(e: BadInput, keys: list[str]) -> BadInput:
    """The refusal of several --set values, naming the one whose key the error is about when
    there is one (``[safety] workspace_max`` -> ``--set safety.workspace_max``)."""
    m = re.match(r"\[(\w+)\] (\w+)", e.field or "")
    if len(keys) > 1 and m and f"{m.group(1)}.{m.group(2)}" in keys:
        return BadInput(e.problem, file=f"--set {m.group(1)}.{m.group(2)}", field=e.field, value=e.value)
    return e
