"""Flat parameter vector θ of the law, with named slices.

All gains, bounds, estimates and reference coefficients are **inputs** of the
generated law function, never constants baked into it: changing a YAML value needs
no regeneration. Only n (links), m (constraint rows) and the constraint shape fix
the graph.

Joint-space vectors (ψ, β1, β2, η2…η4, ΔN̄, Δw̄) are given in the **paper's order**
(dependent joints first, then independent; control_law.md §1) — the config layer
maps them from joint names. Regressor-space vectors (Δφ̄, η1) follow φ = link masses
in ordinary link order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LawLayout"]


@dataclass(frozen=True)
class LawLayout:
    n: int
    m: int

    def fields(self) -> list[tuple[str, int]]:
        n, m = self.n, self.m
        k = n - m
        return [
            ("psi", n),            # ψ = diag(psi), step 1 (paper ψ = 20 I)
            ("beta1", n),          # β1, step 2
            ("beta2", n),          # β2, step 3
            ("Lambda", k),         # Λ = diag, position error gain of s
            ("Lambda_lambda", m),  # Λ_λ = diag, force filter gain (m×m; printed m×n: typo)
            ("alpha", m),          # α, force filter pole
            ("eta1", n),           # η1 (r = n link masses)
            ("eta2", n),
            ("eta3", n),
            ("eta4", n),
            ("dphi_bar", n),       # Δφ̄ ≥ |Δφ|
            ("dN_bar", n),         # ΔN̄ ≥ |ΔN|
            ("dw_bar", n),         # Δw̄ ≥ |Δw|
            ("u", 1),              # ρ(t) = u + (ρ_max − u) tanh(v_ρ t / (ρ_max − u))  (step1.py)
            ("v_rho", 1),
            ("rho_max", 1),
            ("q2d_offset", k),     # q2d(t) = offset + amp sin(omega t + phase) (+ start blend)
            ("q2d_amp", k),
            ("q2d_omega", k),
            ("q2d_phase", k),
            ("lamd_offset", m),    # λd(t) likewise
            ("lamd_amp", m),
            ("lamd_omega", m),
            ("lamd_phase", m),
            ("blend_T", 1),        # start blend duration (0: off)
            ("q2_0", k),           # measured state at the start, for the blend
            ("q2dot_0", k),
            ("lam_0", m),
            ("z1_off", n),         # z̃1(0), z̃2(0) at the start, for the blend of z1d, z2d (paper order)
            ("z2_off", n),
            ("delta_weighted", 1),
            ("nominal_reference", 1),  # 0: f0's q̈2 from the model (paper); 1: q̈2d + Λ ė_p (step2.py)  # 0: δ uses E^T z̃2 (paper); 1: E^T J_m0 K⁻¹ z̃2 (control_law.md §4)
            ("force_filter_omega", m),  # ω = 2π f_c of the force measurement filter (step1.py; 0: off)
            # baselines (fjr_control/baselines.py; unused by the smooth sliding-mode law)
            ("rigid_kp", k),       # rigid computed torque: q̈2 = q̈2d + kd ė_p + kp e_p
            ("rigid_kd", k),
            ("rigid_force_kp", m),  # λ_c = λd + kp λ̃ + ki ∫λ̃
            ("rigid_force_ki", m),
            ("rigid_deflection_damping", n),  # −d (q̇_m − q̇): zero on a stiff joint, damps the spring mode
            ("pdpi_kp", k),        # cascaded PD position / PI force: J^T τ_link ∋ kp e_p + kd ė_p
            ("pdpi_kd", k),
            ("pdpi_force_kp", m),  # λ_c = λd + kp λ̃ + ki ∫λ̃
            ("pdpi_force_ki", m),
            ("pdpi_rotor_kp", n),  # inner loop kp (θ_d − q_m) − kd q̇_m, paper order
            ("pdpi_rotor_kd", n),
        ]

    def slices(self) -> dict[str, slice]:
        out, i = {}, 0
        for name, size in self.fields():
            out[name] = slice(i, i + size)
            i += size
        return out

    @property
    def size(self) -> int:
        return sum(s for _, s in self.fields())

    START_FIELDS = ("q2_0", "q2dot_0", "lam_0", "z1_off", "z2_off")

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
