"""The pushing primitives (paper, Sections III-A2, III-B1, III-C1, IV-C), one module each, and
the one registry the rest of the code reads them from.

All geometry is in the table frame; heights are fingertip-centre heights above the table.
theta is measured from +x toward +y. A primitive returns a ``Push`` or an ``Invalid`` with a
reason a person can read.

To add a primitive: write its module (a ``PRIMITIVE = Primitive(...)`` entry: name, action
space, validity, visual state, execution) and add it to ``REGISTRY`` below.
"""

from __future__ import annotations

from policies.primitives import push_obstacle as _push_obstacle
from policies.primitives import push_target as _push_target
from policies.primitives import slide as _slide
from policies.primitives.base import ActionSpace, Primitive
from policies.primitives.push_obstacle import push_obstacle, push_obstacle_valid
from policies.primitives.push_target import push_target, push_target_start
from policies.primitives.slide import slide, slide_valid

REGISTRY: dict[str, Primitive] = {p.name: p for p in (_push_target.PRIMITIVE, _push_obstacle.PRIMITIVE, _slide.PRIMITIVE)}

__all__ = ["ActionSpace", "Primitive", "REGISTRY", "primitive", "action_spaces", "valid_primitives",
           "push_target", "push_target_start", "push_obstacle", "push_obstacle_valid", "slide", "slide_valid"]


def primitive(name: str) -> Primitive:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown primitive {name!r}; known: {', '.join(REGISTRY)}") from None


def action_spaces(spec) -> dict[str, ActionSpace]:
    """Each registered primitive's action space."""
    return {name: p.action_space(spec) for name, p in REGISTRY.items()}


def valid_primitives(obs, spec, names=None) -> dict[str, bool]:
    """Which primitives (all registered, or those named) can change the scene: the paper's
    validity, by each primitive's own test."""
    return {n: bool(primitive(n).valid(obs, spec)[0]) for n in (REGISTRY if names is None else names)}
