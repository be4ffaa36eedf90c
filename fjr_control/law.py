"""The paper's three-step smooth sliding-mode backstepping law as one generated function.

:func:`build_law_function` assembles steps 1–3 (step1.py, step2.py, step3.py) on one CasADi SX
graph with inputs

    X = (q, q̇2, q_m, q̇_m, λ, e_λ)   (reduced.py),  t,  θ (layout.py),  p0 (nominal model)

and generates C for it once (fjr_plant.codegen); :class:`SmoothSlidingModeLaw` evaluates it and
advances the law's internal states between samples; :func:`law_graph` gives the intermediate
expressions. Joint-space outputs are in ordinary joint order; ``s`` is in the paper's order
``[e_λ; ė_p + Λ e_p]``. Why CasADi, and the internal states: docs/law.md §7.6.
"""

from __future__ import annotations

# CasADi, not sympy: jtimes gives N0 = L_f0 z1d and w0 = L_f0 z2d directly on a graph with shared
# subexpressions, in seconds for n = 2–4, as plain C at a few µs a call; sympy's expanded trees of the
# second Lie derivative grow much larger and its code generation is slower to build
import casadi as cs
import numpy as np
from scipy.linalg import expm

from fjr_plant.codegen import compile_function
from fjr_plant.constraint import Partition
from fjr_plant.model import FlexibleJointRobot

from .layout import LawLayout
from .reduced import PaperFrame, Variables, force_filter_omega
from .step1 import step1
from .step2 import adaptation_rate, step2
from .step3 import step3

__all__ = ["build_law_function", "SmoothSlidingModeLaw", "OUTPUT_NAMES", "law_graph"]

OUTPUT_NAMES = ("tau", "e_lam_dot", "q2d", "q2d_dot", "lamd", "e_p", "e_p_dot", "lam_tilde", "s",
                "z1_tilde", "z2_tilde", "rho", "V3", "z1d", "N0", "z2d", "w0", "phi1", "delta")


def law_graph(robot: FlexibleJointRobot, part: Partition, force_filter: bool = False, adaptation: bool = False):
    """Symbols and step results (for tests that need intermediate expressions).

    ``force_filter``: X carries the force measurement filter's states ζ (step1.py);
    ``adaptation``: X carries the adapted link masses φ̂ last (docs/adaptation.md)."""
    layout = LawLayout(robot.n, robot.m)
    X = Variables(robot.n, robot.m, force_filter, adaptation)
    theta = cs.SX.sym("theta", layout.size)
    p0 = cs.SX.sym("p0", robot.layout.size)
    th = layout.unpack(theta)
    F = PaperFrame(robot, part, X, p0)
    s1 = step1(F, th)
    s2 = step2(F, s1, th)
    s3 = step3(F, s1, s2, th)
    return X, theta, p0, F, s1, s2, s3


def build_law_function(robot: FlexibleJointRobot, part: Partition, force_filter: bool = False,
                       adaptation: bool = False) -> cs.Function:
    """The law as one CasADi Function (X, t, θ, p0) → OUTPUT_NAMES. N0 and w0 are exact Lie
    derivatives by forward-mode AD on the graph: no finite difference; once generated to C, no
    graph building and no allocation per call. With ``adaptation`` X ends with φ̂ and the function
    has one more output, ``phi_hat_dot`` = Proj(Γ Yᵀ T s) (docs/adaptation.md); without it the
    function is the paper's law exactly as before."""
    X, theta, p0, F, s1, s2, s3 = law_graph(robot, part, force_filter, adaptation)
    Pt = F.P.T  # paper → ordinary
    outs = {
        "tau": Pt @ s3.tau, "e_lam_dot": s1.e_lam_dot, "q2d": s1.q2d, "q2d_dot": s1.q2d_dot,
        "lamd": s1.lamd, "e_p": s1.e_p, "e_p_dot": s1.e_p_dot, "lam_tilde": s1.lam_tilde, "s": s1.s,
        "z1_tilde": Pt @ s2.z1_tilde, "z2_tilde": Pt @ s3.z2_tilde, "rho": s1.rho, "V3": s3.V3,
        "z1d": Pt @ s1.z1d, "N0": Pt @ s2.N0, "z2d": Pt @ s2.z2d, "w0": Pt @ s3.w0, "phi1": s1.phi1,
        "delta": Pt @ s3.delta,
    }
    names = list(OUTPUT_NAMES)
    if adaptation:
        outs["phi_hat_dot"] = adaptation_rate(s1, X.phi_hat, LawLayout(robot.n, robot.m).unpack(theta))
        names.append("phi_hat_dot")
    return cs.Function("fjr_law", [X.X, X.t, theta, p0], [cs.densify(outs[k]) for k in names],
                       ["X", "t", "theta", "p0"], names)


class SmoothSlidingModeLaw:
    """Compiled law with fixed parameters θ and nominal model p0.

    ``compute(...)`` evaluates the law at one measured state; results are views into
    reused buffers (``self.out[name]``): copy what you keep.

    The law's internal states: the force filter ``ė_λ = −α e_λ + Λ_λ λ̃`` and, with the option
    ``force_measurement_filter_hz`` > 0, the force measurement filter ζ (step1.py), appended to X.
    Between samples :meth:`advance_filter` and :meth:`advance_zeta` advance them exactly. With
    ``adaptation`` the adapted masses φ̂ end X; :meth:`advance_phi_hat` advances them.
    """

    def __init__(self, robot: FlexibleJointRobot, part: Partition, theta: np.ndarray, p0: np.ndarray,
                 *, compiled: bool | None = None, function: cs.Function | None = None,
                 force_filter: bool = False, adaptation: bool = False):
        self.robot, self.part = robot, part
        self.n, self.m = robot.n, robot.m
        self.layout = LawLayout(self.n, self.m)
        # ``function``: another graph with the law's signature and outputs (baselines.py)
        self.function = (build_law_function(robot, part, force_filter, adaptation) if function is None
                         else function)
        self._f = compile_function(self.function, compiled=compiled)
        self.set_parameters(theta, p0)
        self.out = dict(zip(self.function.name_out(), self._f.outputs))
        n, m = self.n, self.m
        k = n - m
        x = self._f.inputs[0]
        self._q, self._q2dot = x[:n], x[n:n + k]
        self._qm, self._qmdot = x[n + k:2 * n + k], x[2 * n + k:3 * n + k]
        self._lam, self._e_lam_in = x[3 * n + k:3 * n + k + m], x[3 * n + k + m:3 * n + k + 2 * m]
        self.n_phi = n if adaptation else 0          # adapted link masses φ̂, last in X (0: off)
        self.n_zeta = x.size - (3 * n + k + 2 * m) - self.n_phi   # force measurement filter states (0: off)
        self._zeta_in = x[3 * n + k + 2 * m:3 * n + k + 2 * m + self.n_zeta]
        self._t = self._f.inputs[1]
        th = self.layout.unpack(self.theta)
        self._alpha = th["alpha"].copy()
        self._Lambda_lambda = th["Lambda_lambda"].copy()

    def set_parameters(self, theta: np.ndarray, p0: np.ndarray) -> None:
        """Change gains/estimates between control steps (never during one)."""
        theta = np.asarray(theta, float)
        p0 = np.asarray(p0, float)
        if theta.shape != (self.layout.size,) or p0.shape != (self.robot.layout.size,):
            raise ValueError("wrong size of law parameters")
        self.theta = theta.copy()
        self.p0 = p0.copy()
        self._f.inputs[2][:] = self.theta
        self._f.inputs[3][:] = self.p0
        th = self.layout.unpack(self.theta)
        self._alpha = th["alpha"].copy()
        self._Lambda_lambda = th["Lambda_lambda"].copy()
        self._filter_h = None                     # advance_filter's coefficients for this h
        self._omega_f = np.full(self.m, float(force_filter_omega(th)[0]))
        self._zeta_by_h: dict = {}                # advance_zeta's (Φ, Γ) per row, by h
        self._phi_min = th["link_mass_min"].copy()  # advance_phi_hat's box (adaptation)
        self._phi_max = th["link_mass_max"].copy()

    def compute(self, q, q2dot, qm, qmdot, lam, e_lam, t: float, zeta=None, phi_hat=None) -> dict:
        if self.n_zeta:
            self._zeta_in[:] = zeta
        if self.n_phi:
            self._f.inputs[0][-self.n_phi:] = phi_hat
        self._q[:] = q
        self._q2dot[:] = q2dot
        self._qm[:] = qm
        self._qmdot[:] = qmdot
        self._lam[:] = lam
        self._e_lam_in[:] = e_lam
        self._t[0] = t
        self._f.eval()
        return self.out

    def compute_X(self, X: np.ndarray, t: float) -> dict:
        self._f.inputs[0][:] = X
        self._t[0] = t
        self._f.eval()
        return self.out

    def advance_filter(self, e_lam: np.ndarray, lam_tilde: np.ndarray, h: float) -> np.ndarray:
        """Exact ZOH advance of ė_λ = −α e_λ + Λ_λ λ̃ over h (λ̃ held: zero-order hold of the
        measured force): ``e_λ(t+h) = e^{−αh} e_λ(t) + (1 − e^{−αh})/α · Λ_λ λ̃`` (h Λ_λ λ̃ for α = 0)."""
        if h != self._filter_h:                   # a sampled loop mostly repeats one h: compute once
            a = self._alpha
            self._decay = np.exp(-a * h)
            self._gain = np.where(a > 0, -np.expm1(-a * h) / np.where(a > 0, a, 1.0), h) * self._Lambda_lambda
            self._filter_h = h
        return self._decay * e_lam + self._gain * lam_tilde

    def advance_phi_hat(self, phi_hat: np.ndarray, rate: np.ndarray, h: float) -> np.ndarray:
        """φ̂ over h with its rate held (zero-order hold, as λ̃ in advance_filter), then projected:
        ``clip(φ̂ + h Proj(Γ ξ), link_mass_min, link_mass_max)`` (docs/adaptation.md). ``rate`` is the
        law's ``phi_hat_dot`` at the previous sample (already zero where a bound stops it); the
        clip keeps φ̂ in its box whatever h and the noise: the discrete form of the projection."""
        return np.clip(phi_hat + h * rate, self._phi_min, self._phi_max)

    def advance_zeta(self, zeta: np.ndarray, lam: np.ndarray, h: float) -> np.ndarray:
        """Exact ZOH advance of the force measurement filter (λ held over h; step1.py).

        Per row, ζ̇ = ω (S − I) ζ + ω e1 λ with S the shift; ζ(t+h) = Φ ζ + Γ λ from the
        matrix exponential of the augmented system, computed once per h."""
        m, r = self.m, self.n_zeta // self.m
        mats = self._zeta_by_h.get(h)
        if mats is None:
            # expm is imported with this module: a first import here cost 0.2–0.5 s inside one
            # control period — the 130–160 ms stall of every realtime run (controller compute max)
            Phi, Gam = [], []
            for i in range(m):
                w = float(self._omega_f[i])
                A = np.zeros((r + 1, r + 1))
                for j in range(r):
                    A[j, j] = -w
                    A[j, j - 1 if j else r] = w    # ζ(j−1) feeds ζj; λ (index r) feeds ζ1
                E = expm(A * h)
                Phi.append(E[:r, :r])
                Gam.append(E[:r, r])
            if len(self._zeta_by_h) >= 64:         # stamp differences are few (k periods); bound it anyway
                self._zeta_by_h.clear()
            mats = self._zeta_by_h[h] = (Phi, Gam)
        Phi, Gam = mats
        out = np.empty_like(zeta)
        for i in range(m):
            z = zeta[i::m]                          # row i's (ζ1, ζ2, ζ3): layout (ζ1 rows, ζ2 rows, …)
            out[i::m] = Phi[i] @ z + Gam[i] * lam[i]
        return out
