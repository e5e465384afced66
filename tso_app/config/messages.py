"""pydantic's validation errors and TOML syntax errors turned into one line that names the
file, the ``[section] key`` and what is allowed (``BadInput``)."""

from __future__ import annotations

import re
from typing import Any, Sequence

from pydantic import (
    BaseModel,
    ValidationError,
)

from tso_app.errors import BadInput

from tso_app.config.schema import AppConfig, toml_value

# --------------------------------------------------------------------------- messages


def toml_syntax_error(e: Exception, label: str) -> BadInput:
    msg = str(e)
    line = getattr(e, "lineno", None)
    col = getattr(e, "colno", None)
    m = re.search(r"\s*\(at line (\d+), column (\d+)\)\s*$", msg)
    if m:
        line, col = line or int(m.group(1)), col or int(m.group(2))
        msg = msg[: m.start()]
    msg = re.sub(r"\s*\(at end of document\)\s*$", " (at end of file)", msg)
    where = f"{label}:{line}:{col}" if line else label
    return BadInput(f"TOML syntax error: {msg}", file=where)


def _number(x: Any) -> str:
    """0.0 -> '0', 0.25 -> '0.25' (limits read as the user would write them)."""
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


def _model_at(loc: Sequence[Any]) -> type[BaseModel] | None:
    """The model whose fields the error at ``loc`` belongs to (for listing allowed keys)."""
    model: type[BaseModel] = AppConfig
    for part in loc[:-1]:
        field = model.model_fields.get(part) if isinstance(part, str) else None
        ann = getattr(field, "annotation", None)
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        model = ann
    return model


_TYPE_WORDS = {
    "float_type": "must be a number",
    "int_type": "must be a whole number",
    "int_from_float": "must be a whole number",
    "bool_type": "must be true or false",
    "string_type": 'must be a string in quotes, e.g. "..."',
    "tuple_type": "must be an array, e.g. [1, 2, 3]",
    "list_type": "must be an array, e.g. [1, 2, 3]",
    "finite_number": "must be a finite number (not nan or inf)",
}


def _field_name(loc: Sequence[Any]) -> str:
    """('safety', 'workspace_min', 2) -> '[safety] workspace_min[2]'"""
    if not loc:
        return ""
    head = f"[{loc[0]}]"
    rest = ""
    for part in loc[1:]:
        rest += f"[{part}]" if isinstance(part, int) else (f" {part}" if not rest else f".{part}")
    return head + rest


def _describe(err: dict[str, Any]) -> tuple[str, str | None, str]:
    """(field, value shown or None, problem) for one pydantic error."""
    kind, loc, ctx = err["type"], tuple(err["loc"]), err.get("ctx") or {}
    value: str | None = None if isinstance(err["input"], dict) else toml_value(err["input"])
    if kind == "extra_forbidden":
        model = _model_at(loc)
        allowed = ", ".join(model.model_fields) if model else "?"
        if len(loc) == 1:
            if isinstance(err["input"], dict):
                return f"[{loc[0]}]", None, f"unknown section; allowed: {allowed}"
            return str(loc[0]), None, f"unknown key outside any section; sections: {allowed}"
        return _field_name(loc), None, f"unknown key; allowed: {allowed}"
    if kind == "missing":
        what = "section" if len(loc) == 1 else "key"
        return _field_name(loc), None, f"missing {what} (every key of the default config.toml is required)"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return _field_name(loc), value, f"must be a table, i.e. a [{loc[0]}] section"
    if kind in _TYPE_WORDS:
        problem = _TYPE_WORDS[kind]
        if kind in ("float_type", "int_type", "bool_type") and isinstance(err["input"], str):
            problem += ", not a string (no quotes)"
        elif kind == "int_type" and isinstance(err["input"], float):
            problem += " (no decimal point)"
        return _field_name(loc), value, problem
    bounds = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
    if kind in bounds:
        return _field_name(loc), value, f"must be {bounds[kind]} {_number(next(iter(ctx.values())))}"
    if kind == "literal_error":
        expected = str(ctx.get("expected", "?")).replace(" or ", ", ").replace("'", '"')
        return _field_name(loc), value, f"must be one of {expected}"
    msg = str(err["msg"])
    msg = msg.removeprefix("Value error, ")
    if not loc:
        return "", None, msg
    return _field_name(loc), value, msg[:1].lower() + msg[1:]


def validation_error_to_bad_input(e: ValidationError, label: str) -> BadInput:
    """The first error as a one-line BadInput, with a count of the others."""
    # An unknown key first: a typo shows up as both "unknown widht" and "missing width", and
    # the unknown one points at the line to fix.
    errors = sorted(e.errors(include_url=False), key=lambda err: err["type"] != "extra_forbidden")
    field, value, problem = _describe(errors[0])
    if len(errors) > 1:
        n = len(errors) - 1
        problem += f" (and {n} more problem{'s' if n > 1 else ''})"
    return BadInput(problem, file=label, field=field or None, value=value)
