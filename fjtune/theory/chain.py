"""The gain-dependent levels of Theorem 3.1's chain (docs/theorem.md §1: V, R, delta, O, Q; §2: F1-F12).

:func:`evaluate` takes one gain vector and one vector of free constants and returns every level
as a :class:`ChainLevels` record (a pytree, so ``jax.vmap`` batches it); :func:`certify` is the
batched, jitted entry point that sweeps call.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .bounds import Bounds, b_constants, eps6, eps45, eps_d, radii, region_constants, state_ranges

DELTA_MODES = ("printed", "tight")  # (40)-(42) as printed, or with the dropped gain factors kept

Scalar = Float[Array, ""]

CONSTANT_NAMES = ("alpha1", "alpha5", "beta2", "beta3", "beta4", "beta6", *(f"a{i}" for i in range(1, 16)), "rho")
CONDITION_NAMES = (
    "k1 > O1/alpha1",
    "k2 > O2/(1-epsK)",
    "k01 > O3/lambda_m",
    "k3 > O4/alpha3",
    "k4 > O5/alpha4",
    "k02 > O6/alpha5",
)
CERTIFY_BATCH = 256
DELTA_NAMES = ("d10", "d11", "d12", "d20", "d21", "d22", "d23", "d30", "d31", "d32", "d33")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ChainLevels:
    """Every level of Theorem 3.1's chain at one gain vector and one vector of free constants
    (:func:`evaluate`, docs/theorem.md §1); under ``jax.vmap`` each field gains the batch axes
    in front. ``check.json`` writes it out (:func:`fjtune.theory.certificate.record`)."""

    certified: Bool[Array, ""]  # Theorem 3.1 holds: every (45) ratio and precondition > 1, epsK, epsJ < 1 (A3, A4)
    min_ratio: Float[Array, ""]  # the smallest of the (45) ratios and the preconditions: certified iff > 1
    v_max: Float[Array, ""]  # level V: V_max, the bound on V(0) over R0, with V_P(0) of (30) (F3, F4)
    radii: Float[Array, "5"]  # level R: the radii of |xb1|, |xb2| = |e2|, |xb3|, |xb4|, |e4|
    ranges: Float[Array, "4"]  # level R: x1max, x2max, x3max, x4max, the state's sups over R
    M: Float[Array, "3"]  # level R: M1, M2, M3, the sups over R of |F1|, |F2|, |C| of (9)
    b: Float[Array, "6"]  # level R: b11, b12, b21, b22, b23, b24, A6's bound functions over R
    eps: Float[Array, "3"]  # level R: eps4, eps5, eps6, the coefficients of xb2, e2, xb3 in Delta F4 (F7)
    eps_d: Float[Array, ""]  # level R: eps_d, the bound on |d1|, |d2| over R (F9)
    deltas: Float[Array, "11"]  # level delta: delta_10 ... delta_33 of (40)-(42), in DELTA_NAMES order
    weights: Float[Array, "6"]  # level F: alpha1 ... alpha6
    O: Float[Array, "6"]  # level O: O1 ... O6 of (44) (F2, F8)  # noqa: E741 the paper's symbol
    k02_terms: Float[Array, "5"]  # alpha4, alpha5, a12, cc, O6_rest: O6 = O6_rest + (alpha4 k02 + cc)^2 / 4 a12 (F1)
    required: Float[Array, "6"]  # (45): the gain each condition requires, O_i over its coefficient
    ratios: Float[Array, "6"]  # (45): each gain over the gain it requires
    Q: Float[Array, "6"]  # level Q: Q's diagonal, coefficient times gain minus O_i, each > 0 in (45)
    k02_interval: Float[Array, "2"]  # F1: (k02_lo, k02_hi) solving (45)'s last condition; nan when empty or verbatim
    k02_feasibility: Float[Array, ""]  # F1: (a12 alpha5^2/alpha4^2 - alpha5 cc/alpha4) / O6_rest, > 1 iff nonempty
    preconditions: Float[Array, " p"]  # F4: k1, k2, k2 k3 (and k3 with printed deltas), each required > 1
    necessary_required: Float[Array, "4"]  # F12: the closed-form lower bounds on k2, k01, k4, k02
    necessary_actual: Float[Array, "4"]  # F12: k2, k01, k4, k02 themselves
    lambda_q: Float[Array, ""]  # level Q: lambda_q, Q's smallest entry
    eps0: Float[Array, ""]  # (46): eps0 = eps1^2/4a13 + eps1^2/4a14 + eps2^2/4a15 + delta_10 + delta_20 + delta_30
    mu: Float[Array, ""]  # (46): mu = sqrt((eps0 + 2 rho^2 eps_d^2) / lambda_q); nan unless certified
    ball_ratio: Float[Array, ""]  # F11: V_max / (sup of V on the mu-ball + sup of V_P on R); nan unless lambda_q > 0
    ball_check_ok: Bool[Array, ""]  # F11: certified and ball_ratio >= 1 (false when verbatim)
    q1_error_bound: Float[Array, ""]  # F11: |q1 - qr|'s bound, mu with V's condition number; nan unless certified


def weights(k: Float[Array, "6"], c: Float[Array, "22"]) -> dict[str, Scalar]:
    """alpha1..alpha6 (level F): alpha2 = beta2/k1^2, alpha3 = beta3/k2^2,
    alpha4 = beta4/(k2 k3)^2, alpha6 = beta6/(k2 k3)^2."""
    k1, k2, _, k3, _, _ = k
    alpha1, alpha5, beta2, beta3, beta4, beta6 = c[:6]
    return dict(
        alpha1=alpha1,
        alpha2=beta2 / k1**2,
        alpha3=beta3 / k2**2,
        alpha4=beta4 / (k2 * k3) ** 2,
        alpha5=alpha5,
        alpha6=beta6 / (k2 * k3) ** 2,
    )


def lk_integrands(b_ij: Float[Array, "6"], x: Float[Array, "4"]) -> Float[Array, "3"]:
    """(P11, P21, P2) of (30) at state norms x: P_j1 = B_j1^2 |x1|^2 + B_j2^2 |x2|^2,
    P2 = B23^2 |x3|^2 + B24^2 |x4|^2."""
    b11, b12, b21, b22, b23, b24 = b_ij
    return jnp.stack(
        [
            b11**2 * x[0] ** 2 + b12**2 * x[1] ** 2,
            b21**2 * x[0] ** 2 + b22**2 * x[1] ** 2,
            b23**2 * x[2] ** 2 + b24**2 * x[3] ** 2,
        ]
    )


def v_max(b: Bounds, k1, c: Float[Array, "22"]) -> Scalar:
    """Level V: a bound on V(0) over R0 that depends on k1 and the free constants only (F3, F4).

    Needs k2 > 1, k2 k3 > 1 (alpha3, alpha4, alpha6 bounded by beta3, beta4, beta6) and the
    delay bounds tau_bar (V_P(0) is proportional to the delays).
    """
    alpha1, alpha5, beta2, beta3, beta4, beta6 = c[:6]
    i, lKi = b.initial, b.plant["lambda_K0inv"]
    xb2 = b.v0 + k1 * b.u0
    e2 = xb2 - b.eta10
    quad = xb2 @ b.M_init @ xb2 + e2 @ b.M_init @ e2
    b0 = b_constants(b, b.x0_norms)  # the B's at the initial state (constant history)
    P11, P21, P2 = lk_integrands(b0, b.x0_norms)
    V_P0 = 0.5 * beta2 / k1**2 * (b.tau_bar[0] * P11 + b.tau_bar[1] * P21) + 0.5 * beta6 * b.tau_bar[1] * P2
    return (
        0.5 * alpha1 * i["c1"] ** 2
        + 0.5 * quad
        + 0.5 * beta3 * (i["c7"] + i["c3"] * lKi) ** 2
        + 0.5 * beta4 * (i["c8"] + i["c7"] + i["c3"] * lKi) ** 2
        + 0.5 * alpha5 * b.e4_0**2
        + V_P0
    )


def deltas(
    b: Bounds, b_ij: Float[Array, "6"], k: Float[Array, "6"], c: Float[Array, "22"], delta_mode: str
) -> dict[str, Scalar]:
    """delta_ij of (40)-(42) (F10: d10, d20, d30 are sups over t).

    "printed" drops the gain factors by k1 > 1, k3 > 1, k2 > 1, k2 k3 > 1; "tight" keeps them.
    """
    k1, k2, _, k3, _, _ = k
    beta2, beta6 = c[2], c[5]
    b11, b12, b21, b22, b23, b24 = b_ij
    lKi, ref = b.plant["lambda_K0inv"], b.reference
    tight = delta_mode == "tight"
    f1 = 1.0 / k1**2 if tight else 1.0  # (40): alpha2 = beta2/k1^2
    f23 = 1.0 / (k2 * k3) ** 2 if tight else 1.0  # (41), (42): alpha6 = beta6/(k2 k3)^2
    f3 = 1.0 / k3**2 if tight else 1.0  # (41): k2^2 / (k2 k3)^2
    f2 = 1.0 / k2**2 if tight else 1.0  # (42): k3^2 / (k2 k3)^2
    sup_d10 = jnp.max((b11**2 + b21**2) * b.qr_sq + (b12**2 + b22**2) * b.qr_d**2)
    return dict(
        d10=beta2 * f1 * sup_d10,
        d11=beta2 * ((b11**2 + b21**2) * f1 + 2.0 * (b12**2 + b22**2)),
        d12=2.0 * beta2 * (b12**2 + b22**2) * f1,
        d20=beta6 * b23**2 * ref["K0inv_F0_max"] ** 2 * f23,
        d21=2.0 * beta6 * b23**2 * f23,
        d22=4.0 * beta6 * b23**2 * lKi**2 * f3,
        d23=4.0 * beta6 * b23**2 * lKi**2 * f3,
        d30=beta6 * b24**2 * ref["K0inv_F0d_max"] ** 2 * f23,
        d31=4.0 * beta6 * b24**2 * f23,
        d32=4.0 * beta6 * b24**2 * f23,
        d33=2.0 * beta6 * b24**2 * f2,
    )


def k02_interval(alpha4, alpha5, a12, cc, O6_rest) -> Float[Array, "2"]:
    """F1: alpha5 k02 > O6_rest + (alpha4 k02 + cc)^2 / 4 a12 is a quadratic in k02.

    Roots (lo, hi) of -(alpha4^2/4a12) k^2 + (alpha5 - alpha4 cc/2a12) k - (O6_rest + cc^2/4a12);
    NaN when empty, i.e. unless a12 alpha5^2/alpha4^2 - alpha5 cc/alpha4 > O6_rest.
    """
    A = alpha4**2 / (4.0 * a12)
    B = alpha5 - alpha4 * cc / (2.0 * a12)
    C = O6_rest + cc**2 / (4.0 * a12)
    D = B**2 - 4.0 * A * C
    ok = (D > 0) & (B > 0)
    s = jnp.sqrt(jnp.where(ok, D, 1.0))
    return jnp.where(ok, jnp.stack([(B - s) / (2.0 * A), (B + s) / (2.0 * A)]), jnp.nan)


def necessary(
    b: Bounds, k: Float[Array, "6"], b24_min, delta_mode: str, verbatim: bool
) -> tuple[Float[Array, "4"], Float[Array, "4"]]:
    """F12: closed-form necessary conditions, valid for every choice of free constants.

    (required, actual) for: k2 > (lambda_M k1 + lambda_K/k1 [+ lambda_Mdot/2])/(1-epsK) (AM-GM on
    (alpha1+M1+lK)^2/4a1 with a1 < alpha1 k1); k01 > (1+epsK) k2/lambda_m; k4 > 2 k3 (a10 < alpha3 k3
    and AM-GM); k02 > 4 b24 lambda_Jinv k2 k3 (printed; tight: 4 b24 lambda_Jinv), b24 >= its
    value on the reference alone (AM-GM on d31/alpha5 + alpha5 lJinv^2/alpha6).
    """
    k1, k2, k01, k3, k4, k02 = k
    P = b.plant
    mdot = 0.0 if verbatim else 0.5 * P["lambda_Mdot"]
    k23 = 1.0 if delta_mode == "tight" else k2 * k3
    required = jnp.stack(
        [
            (P["lambda_M"] * k1 + P["lambda_K"] / k1 + mdot) / (1.0 - P["epsK"]),
            (1.0 + P["epsK"]) * k2 / P["lambda_m"],
            2.0 * k3,
            4.0 * b24_min * P["lambda_Jinv"] * k23,
        ]
    )
    return required, jnp.stack([k2, k01, k4, k02])


def precondition_names(delta_mode: str) -> tuple[str, ...]:
    """F4: V_max and (40)-(42) need k1 > 1, k2 > 1, k2 k3 > 1; the printed (41) also bounds
    1/k3^2 by 1, so it needs k3 > 1."""
    return ("k1 > 1", "k2 > 1", "k2 k3 > 1") + (("k3 > 1",) if delta_mode == "printed" else ())


def preconditions(k: Float[Array, "6"], delta_mode: str) -> Float[Array, " p"]:
    """The quantities that :func:`precondition_names` requires to exceed 1."""
    k1, k2, _, k3, _, _ = k
    return jnp.stack([k1, k2, k2 * k3] + ([k3] if delta_mode == "printed" else []))


def level_O(
    b: Bounds,
    k: Float[Array, "6"],
    w: dict,
    a: dict,
    rho,
    M: Float[Array, "3"],
    eps456: Float[Array, "3"],
    d: dict,
    verbatim: bool,
) -> tuple[Float[Array, "6"], Scalar, Scalar]:
    """O1..O6 of (44) with F2 (alpha5 epsJ k4 in the xb4-e4 term) and F8 (+ lambda_Mdot/2), and
    the pieces of O6 = O6_rest + (alpha4 k02 + cc)^2 / 4 a12 (F1)."""
    k1, k2, k01, k3, k4, k02 = k
    al1, al2, al3, al4, al5, al6 = (w[f"alpha{i}"] for i in range(1, 7))
    M1, M2, M3 = M
    P = b.plant
    lK, lKi, lJi = P["lambda_K"], P["lambda_K0inv"], P["lambda_Jinv"]
    eps3, eps7 = P["eps3"], P["eps7"]
    eps4, eps5, eps6_k3 = eps456
    mdot = 0.0 if verbatim else 0.5 * P["lambda_Mdot"]
    half_rho = 1.0 / (2.0 * rho**2)
    O1 = a[1] + a[2] + a[3] + d["d11"]
    O2 = (
        M2
        + (al1 + M1 + lK) ** 2 / (4 * a[1])
        + a[4]
        + a[5]
        + a[6]
        + a[13]
        + half_rho
        + 2.0 / al2
        + d["d12"]
        + d["d22"]
        + mdot
    )
    O3 = (
        (1 + P["epsK"]) * k2
        + M3
        + (M1 + lK) ** 2 / (4 * a[2])
        + (M2 + M3) ** 2 / (4 * a[4])
        + a[7]
        + a[8]
        + a[9]
        + a[14]
        + half_rho
        + 2.0 / al2
        + d["d23"]
        + mdot
    )
    O4 = lK**2 / (4 * a[5]) + (lK + al3 * lKi * k01 * k2) ** 2 / (4 * a[7]) + a[10] + a[11] + d["d21"] + d["d33"]
    O5 = (
        (al4 * lKi * k01 * k2 * k3) ** 2 / (4 * a[8])
        + (al3 + al4 * k3**2) ** 2 / (4 * a[10])
        + al4 * k3
        + a[12]
        + d["d32"]
    )
    cc = al4 * k3 + al5 * (eps7 if verbatim else P["epsJ"]) * k4 + al5 * eps7
    O6_rest = (
        al5**2 * (eps3**2 / (4 * a[3]) + eps4**2 / (4 * a[6]) + eps5**2 / (4 * a[9]))
        + (al3 + al5 * eps6_k3) ** 2 / (4 * a[11])
        + al5 * P["lambda_dJB"]
        + al5**2 * a[15]
        + al5**2 * lJi**2 / (4 * rho**2)
        + (1 / al2 + 1 / al6) * al5**2 * lJi**2
        + d["d31"]
    )
    O6 = O6_rest + (al4 * k02 + cc) ** 2 / (4 * a[12])
    return jnp.stack([O1, O2, O3, O4, O5, O6]), cc, O6_rest


def ball_ratio(b: Bounds, V, w: dict, b_ij: Float[Array, "6"], ranges: Float[Array, "4"], mu_sq) -> Scalar:
    """F11 post-check: V_max / (sup of V over the mu-ball + sup of V_P over R); >= 1 needed."""
    al = [w[f"alpha{i}"] for i in range(1, 7)]
    c_hi = jnp.max(jnp.stack([al[0], b.plant["lambda_M"], al[2], al[3], al[4]])) / 2
    P11, P21, P2 = lk_integrands(b_ij, ranges)
    VP_R = 0.5 * al[1] * (b.tau_bar[0] * P11 + b.tau_bar[1] * P21) + 0.5 * al[5] * b.tau_bar[1] * P2
    return V / (c_hi * mu_sq + VP_R)


def condition_number(b: Bounds, w: dict) -> Scalar:
    """c_hi / c_lo of c_lo |e|^2 <= V_e <= c_hi |e|^2 (the class-K factor of Khalil Thm 4.18, F11)."""
    al = jnp.stack([w["alpha1"], w["alpha3"], w["alpha4"], w["alpha5"]])
    return jnp.maximum(al.max(), b.plant["lambda_M"]) / jnp.minimum(al.min(), b.plant["lambda_m"])


@functools.partial(jax.jit, static_argnames=("delta_mode", "verbatim"))
def evaluate(
    b: Bounds, k: Float[Array, "6"], c: Float[Array, "22"], *, delta_mode: str = "printed", verbatim: bool = False
) -> ChainLevels:
    """Every level of the chain for one gain vector k and free constants c (eqs. 40-46)."""
    k1, k2, k01, k3, k4, k02 = k
    a = dict(zip(range(1, 16), c[6:21]))
    rho = c[21]
    w = weights(k, c)
    P = b.plant
    epsK, epsJ = P["epsK"], P["epsJ"]

    # levels V, R, delta, O
    V = v_max(b, k1, c)
    r = radii(V, P["lambda_m"], w["alpha1"], w["alpha3"], w["alpha4"], w["alpha5"])
    ranges = state_ranges(b, r, k1, k2, k3)
    M = region_constants(b, k1, r[0], r[1])
    b_ij = b_constants(b, ranges)
    epsd = eps_d(b, ranges)
    eps456 = jnp.stack([eps45(b, k2), eps45(b, k2), eps6(b, k3)])
    d = deltas(b, b_ij, k, c, delta_mode)
    O, cc, O6_rest = level_O(b, k, w, a, rho, M, eps456, d, verbatim)  # noqa: E741 the paper's symbol

    # (45), Q and (46)
    coef = jnp.stack([w["alpha1"], 1 - epsK, P["lambda_m"], w["alpha3"], w["alpha4"], w["alpha5"]])
    Q = coef * k - O
    ratios = coef * k / O
    lam_q = jnp.min(Q)
    eps0 = (
        P["eps1"] ** 2 / (4 * a[13])
        + P["eps1"] ** 2 / (4 * a[14])
        + P["eps2"] ** 2 / (4 * a[15])
        + d["d10"]
        + d["d20"]
        + d["d30"]
    )
    mu_sq = (eps0 + 2 * rho**2 * epsd**2) / jnp.where(lam_q > 0, lam_q, 1.0)  # finite gradients

    pre = preconditions(k, delta_mode)
    min_ratio = jnp.minimum(jnp.min(ratios), jnp.min(pre))
    certified = (min_ratio > 1) & (epsK < 1) & (epsJ < 1) & jnp.isfinite(min_ratio)
    ball = jnp.where(lam_q > 0, ball_ratio(b, V, w, b_ij, ranges, mu_sq), jnp.nan)
    b24_min = b_constants(b, state_ranges(b, jnp.zeros(5), k1, k2, k3))[5]  # R shrunk to qr
    nec_req, nec_act = necessary(b, k, b24_min, delta_mode, verbatim)
    al4, al5 = w["alpha4"], w["alpha5"]
    return ChainLevels(
        certified=certified,
        min_ratio=min_ratio,
        v_max=V,
        radii=r,
        ranges=ranges,
        M=M,
        b=b_ij,
        eps=eps456,
        eps_d=epsd,
        deltas=jnp.stack([d[n] for n in DELTA_NAMES]),
        weights=jnp.stack([w[f"alpha{i}"] for i in range(1, 7)]),
        O=O,
        k02_terms=jnp.stack([al4, al5, a[12], cc, O6_rest]),
        required=O / coef,
        ratios=ratios,
        Q=Q,
        k02_interval=jnp.full(2, jnp.nan) if verbatim else k02_interval(al4, al5, a[12], cc, O6_rest),
        k02_feasibility=(a[12] * al5**2 / al4**2 - al5 * cc / al4) / O6_rest,  # > 1 iff nonempty (F1)
        preconditions=pre,
        necessary_required=nec_req,
        necessary_actual=nec_act,
        lambda_q=lam_q,
        eps0=eps0,
        mu=jnp.where(certified, jnp.sqrt(mu_sq), jnp.nan),
        ball_ratio=ball,
        ball_check_ok=jnp.asarray(False) if verbatim else certified & (ball >= 1),
        q1_error_bound=jnp.where(certified, jnp.sqrt(mu_sq * condition_number(b, w)), jnp.nan),
    )


@functools.partial(jax.jit, static_argnames=("delta_mode", "verbatim"))
def certify(
    bounds: Bounds,
    gains: Float[Array, "B 6"],
    constants: Float[Array, "*B 22"],
    *,
    delta_mode: str = "printed",
    verbatim: bool = False,
) -> dict[str, Array]:
    """Theorem 3.1 for a batch of gain vectors: certified (B,), min_ratio (B,), mu (B,).

    ``constants`` is one vector of free constants (CONSTANT_NAMES order) or one per gain
    vector. ``bounds`` (gain-free) is computed once by :func:`fjtune.theory.compute_bounds`.
    """
    c = jnp.broadcast_to(constants, gains.shape[:1] + (len(CONSTANT_NAMES),))

    def one(kc):
        out = evaluate(bounds, *kc, delta_mode=delta_mode, verbatim=verbatim)
        return {"certified": out.certified, "min_ratio": out.min_ratio, "mu": out.mu}

    # batches keep the (batch, time grid) temporaries in cache
    return jax.lax.map(one, (gains, c), batch_size=CERTIFY_BATCH)
