"""Flat parameter vector θ of the law, with named slices — named as the parameters are.

Every input of the generated law is a controller parameter tagged with its space
(``Param.law`` in controller_config.py), and its slice of θ carries the parameter's own
name (``th["reference.q2d.amplitude"]``): from YAML to the law there are no renames, and a
new gain is its schema entry, the step that uses it and the YAML. Gains are inputs, never
constants baked into the generated code, so changing a value needs no regeneration; only
n, m and the constraint shape fix the graph. 'joint' vectors are in the paper's order
(dependent joints first, docs/law.md §1), mapped from joint order by
``controller.law_parameters``; 'link' vectors (η1, Δφ̄) follow φ = the link masses.
The start-dependent fields (START_FIELDS) are the law's own, set at the start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller_config import CONTROLLER_SCHEMA

__all__ = ["LawLayout", "LAW_INPUTS"]

#: The controller parameters that are inputs of the law, in θ's order, with their spaces.
LAW_INPUTS: tuple[tuple[str, str], ...] = tuple((p.name, p.law) for p in CONTROLLER_SCHEMA.params if p.law)


@dataclass(frozen=True)
class LawLayout:
    n: int
    m: int

    # the law's own fields, set at the start from the first measured state (Controller.start):
    # q2(0), q̇2(0), λ(0) for the reference blend; z̃1(0), z̃2(0) (paper order) for the error blend
    START_FIELDS = ("q2_0", "q2dot_0", "lam_0", "z1_off", "z2_off")

    def fields(self) -> list[tuple[str, int]]:
        n, m = self.n, self.m
        k = n - m
        size = {"joint": n, "link": n, "independent": k, "row": m, "scalar": 1}
        start = {"q2_0": k, "q2dot_0": k, "lam_0": m, "z1_off": n, "z2_off": n}
        return [(name, size[space]) for name, space in LAW_INPUTS] + [(f, start[f]) for f in self.START_FIELDS]

    def slices(self) -> dict[str, slice]:
        out, i = {}, 0
        for name, size in self.fields():
            out[name] = slice(i, i + size)
            i += size
        return out

    @property
    def size(self) -> int:
        return sum(s for _, s in self.fields())

    def pack(self, **values) -> np.ndarray:
        """θ from named values; the start-dependent fields (START_FIELDS) default to 0."""
        sl = self.slices()
        for name in self.START_FIELDS:
            values.setdefault(name, np.zeros(sl[name].stop - sl[name].start))
        missing = set(sl) - set(values)
        extra = set(values) - set(sl)
        if missing or extra:
            raise ValueError(f"law parameters: missing {sorted(missing)}, unknown {sorted(extra)}")
        theta = np.zeros(self.size)
        for name, s in sl.items():
            v = np.atleast_1d(np.asarray(values[name], dtype=float))
            if v.size != s.stop - s.start:
                raise ValueError(f"law parameter {name!r} needs {s.stop - s.start} entries, got {v.size}")
            theta[s] = v
        return theta

    def unpack(self, theta) -> dict:
        return {name: theta[s] for name, s in self.slices().items()}
