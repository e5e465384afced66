"""JSON for the twin's files (scene.json, a scene's to_json): finite numbers only.

JSON has no NaN or infinity (Python's json would write the bare words NaN / Infinity, which
other readers refuse), so a number that is not finite is an error naming where it is, before
anything is written. hardware/ keeps its own writer: it never imports the app (tso_app.runtime.record
has the app's)."""

from __future__ import annotations

import json
import math

import numpy as np


class NotFiniteValue(ValueError):
    """A number that is not finite was to be written as JSON (a bug: the file would not read)."""


def finite_dumps(obj, what: str, **kwargs) -> str:
    """JSON text of ``obj`` (json.dumps with ``kwargs``, allow_nan off); ``what`` names the file
    in the error, e.g. NotFiniteValue("scene.json: objects[1].position[2] = nan is not ...")."""
    stack = [("", obj)]
    while stack:
        key, value = stack.pop()
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if isinstance(value, (float, np.floating)) and not math.isfinite(value):
            raise NotFiniteValue(f"{what}: {key or 'the value'} = {float(value)} is not a finite number; "
                                 "JSON holds finite numbers only")
        if isinstance(value, dict):
            stack += [(f"{key}.{k}" if key else str(k), v) for k, v in reversed(list(value.items()))]
        elif isinstance(value, (list, tuple)):
            stack += [(f"{key}[{i}]", v) for i, v in reversed(list(enumerate(value)))]
    return json.dumps(obj, allow_nan=False, **kwargs)
