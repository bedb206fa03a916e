"""Compiled kernels (numba) of the tree's hot path: fused edges, potentials and resolve.

Each kernel loops over the batch and, per instance, does what the numpy classes do for one
edge of the root (``maps`` → ``leaves`` / ``clf`` → pullback), writing the same intermediate
results.  The formulas are those of the numpy code, term for term, so results agree with it
to round-off (tests/test_compiled.py checks 1e-12 on random inputs); the numpy code stays the
reference and the fallback without numba (``rmp_gym.rmp.fused``).

Two edge families cover the shipped tasks:

* ``block_edge``: a coordinate map (``Offset``, ``Select`` then ``Offset``: ``z = x[idx] − g``,
  J a selection) into a leaf of K blocks of dimension d: the goal attractor (GDS, or under a
  ``ClfLeaf``: nominal, learnable action, CLF projection) or the damper;
* ``distance_edge``: a distance map (``CircleDistance``, ``CirclesDistance``: points to
  circles; ``PairwiseDistance``: point to point; ``BoxDistance``: a point to a box's walls)
  into a scalar leaf: collision avoidance or distance preservation.

Both accumulate the pullback into the root's ``F (B, n)`` and ``MM (B, n, n)``.
``tree_stage`` and ``tree_potential`` evaluate a whole compiled tree (acceleration and rate
bound; V) in one call, and ``rk4_substep`` does one substep of the simulator
(``rmp_gym.sim.integrator``): the three later RK4 stages, the RK4 combination, the rollback of
instances whose stages left the finite numbers, V at the end and the configurations where the
clearance is sampled, with the numpy code's arithmetic operation for operation.  Both cut the
batch into cache-sized spans of consecutive instances (no instance's arithmetic depends on
the cut), and the kernels release the GIL, so that the simulator can step parts of a batch
on several threads (``rmp_gym.sim.threads``); ``pair_clearance`` is the robot teams'
clearance at those configurations.

The edge kernels and the potentials are written for blocks and points of any dimension d;
for d = 2 (every shipped task) each compiles its loop with d known (``_block_edge`` and the
like, inlined with the constant), which unrolls the loops over the coordinates and gives the
same arithmetic as the general loop, bit for bit; the small scalar helpers are inlined too.
tests/test_compiled.py runs both branches (planar and 3D trees) against the numpy code.
``resolve`` factorises ``LANES`` metrics side by side, and the distances between points of
``PAIR_LANES`` instances are computed side by side, their innermost loops over the instances
(vector instructions), each instance with the arithmetic it would have alone.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# leaf kinds of block_edge
GOAL, DAMPER = 0, 1
# nominal codes (ClfLeaf.nominal)
POTENTIAL, SPIRAL, SINUSOIDAL, GDS = 0, 1, 2, 3
# leaf kinds of distance_edge
COLLISION_QUADRATIC, COLLISION_EXPONENTIAL, PRESERVATION = 0, 1, 2
# geometries of a distance of distance_edge: to a point, to a circle's centre, to a plane
POINT, CENTRE, PLANE = 0, 1, 2

#: Instances computed side by side (their lanes) by ``resolve``'s Cholesky factorisation
#: (``LANES``) and by the distance edges between points (``PAIR_LANES``): the innermost loops
#: run over them, which the compiler turns into vector instructions; no instance's arithmetic
#: depends on the lanes it shares.  The pairs' lanes are fewer: their scattered additions
#: into the lanes' metrics stay in the first-level cache.
LANES, PAIR_LANES = 32, 8


@njit(cache=True, error_model="numpy", inline="always")
def _goal_scalars(z, zd, p):
    """The scalars of GoalAttractor.geometry for one block ``z, ż (d,)``: ``(w, c, g, ż·ż,
    ∇w·ż)`` with ``∇Φ = c z``, ``∇w = g z``; ``p = (w_u, w_l, σ, α, η, gain)``."""
    w_u, w_l, sigma, alpha, gain = p[0], p[1], p[2], p[3], p[5]
    r2 = 0.0
    for i in range(z.shape[0]):
        r2 += z[i] * z[i]
    e = (w_u - w_l) * math.exp((-0.5 / (sigma * sigma)) * r2)
    w = e + w_l
    r = max(math.sqrt(r2), 1e-150)
    ratio = math.tanh(alpha * r) / r
    coef = w * ratio if gain == 1.0 else gain * w * ratio
    gw = (-1.0 / (sigma * sigma)) * e
    speed2, gwzd = 0.0, 0.0
    for i in range(z.shape[0]):
        speed2 += zd[i] * zd[i]
        gwzd += gw * z[i] * zd[i]
    return w, coef, gw, speed2, gwzd


@njit(cache=True, error_model="numpy", nogil=True)
def block_edge(x, xd, idx, goal, t, act, kind, p, flags, F, MM, vec, M, blk, tot):
    """A coordinate map ``z_k = x[idx_k] − g_k`` into a block leaf, for every instance.

    x, xd (B, n); idx (K·d,) coordinates, goal (1 or B, K·d); t (1 or B,) s; act (B, K·d) or
    (0, 0) for none; kind: ``GOAL`` or ``DAMPER``; p: the leaf's parameters (goal:
    ``w_u, w_l, σ, α, η, gain, c, action_scale, v_ref``; damper: ``w, η``); flags (goal):
    ``clf, nominal, plain rate, inverse-metric weight, projection``.

    Adds the pullback ``Jᵀ f``, ``Jᵀ M J`` into the root's ``F (B, n)``, ``MM (B, n, n)`` and
    writes the leaf's ``f, ξ, ∇Φ, Bż, f_d`` into ``vec (5, B, K, d)``, its inertia into
    ``M (B, K, d, d)``, ``żᵀGż, λ, slack, α`` into ``blk (4, B, K)`` and ``V̇, bound`` into
    ``tot (2, B)``.
    """
    d = M.shape[2]
    if d == 2:  # planar blocks, the shipped tasks': compiled with d known (loops unrolled)
        _block_edge(x, xd, idx, goal, t, act, kind, p, flags, F, MM, vec, M, blk, tot, 2)
    else:
        _block_edge(x, xd, idx, goal, t, act, kind, p, flags, F, MM, vec, M, blk, tot, d)


@njit(cache=True, error_model="numpy", inline="always")
def _block_edge(x, xd, idx, goal, t, act, kind, p, flags, F, MM, vec, M, blk, tot, d):
    """``block_edge`` with blocks of dimension d (inlined where d is a constant)."""
    B = x.shape[0]
    K = idx.shape[0] // d
    f, xi, gphi, damping, nominal = vec[0], vec[1], vec[2], vec[3], vec[4]
    energy, lam, slack, alpha = blk[0], blk[1], blk[2], blk[3]
    vdot, bound = tot[0], tot[1]
    z = np.empty(d)
    zd = np.empty(d)
    acc = np.empty(d)
    clf, nom, plain, inverse, projection = flags[0], flags[1], flags[2], flags[3], flags[4]
    has_act = act.shape[0] > 0
    gb_rows = goal.shape[0]
    for b in range(B):
        gb = b if gb_rows > 1 else 0
        swirl_w = 1.0
        if clf and nom == SINUSOIDAL:
            swirl_w = math.sin(t[b if t.shape[0] > 1 else 0] / 4.0)
        vdot[b], bound[b] = 0.0, 0.0
        for k in range(K):
            for i in range(d):
                c = idx[k * d + i]
                z[i] = x[b, c] - goal[gb, k * d + i]
                zd[i] = xd[b, c]
            if kind == DAMPER:
                w, eta = p[0], p[1]
                spd2 = 0.0
                for i in range(d):
                    spd2 += zd[i] * zd[i]
                    xi[b, k, i] = 0.0
                    gphi[b, k, i] = 0.0
                    damping[b, k, i] = (eta * w) * zd[i]
                    for j in range(d):
                        M[b, k, i, j] = w if i == j else 0.0
                energy[b, k] = w * spd2
            else:
                w, coef, gw, spd2, gwzd = _goal_scalars(z, zd, p)
                for i in range(d):
                    gphi[b, k, i] = coef * z[i]
                    xi[b, k, i] = zd[i] * gwzd - (0.5 * spd2) * (gw * z[i])
                    damping[b, k, i] = (p[4] * w) * zd[i]
                    for j in range(d):
                        M[b, k, i, j] = w if i == j else 0.0
                energy[b, k] = w * spd2
            lam[b, k], slack[b, k], alpha[b, k] = 0.0, 0.0, 0.0
            if not clf:
                diss = 0.0
                for i in range(d):
                    f[b, k, i] = -gphi[b, k, i] - damping[b, k, i] - xi[b, k, i]
                    nominal[b, k, i] = f[b, k, i]
                    diss += zd[i] * damping[b, k, i]
                vdot[b] -= diss
                bound[b] -= diss
            else:
                wgt = M[b, k, 0, 0]
                speed = math.sqrt(spd2)
                gate = min(speed / p[8], 1.0)
                for i in range(d):
                    acc[i] = (p[7] * gate) * act[b, k * d + i] if has_act else 0.0
                for i in range(d):
                    if nom == GDS:
                        base = -gphi[b, k, i] - damping[b, k, i] - xi[b, k, i]
                    else:
                        base = -gphi[b, k, i]
                        if nom != POTENTIAL:
                            v = gphi[b, k, 1] if i == 0 else -gphi[b, k, 0]
                            sw = speed * v
                            base = base + (swirl_w * sw if nom == SINUSOIDAL else sw)
                    if has_act:
                        base = base + wgt * acc[i]
                    nominal[b, k, i] = base
                a_k = p[6] * (spd2 if plain else energy[b, k])
                cz, denom, zfd = 0.0, 0.0, 0.0
                for i in range(d):
                    cz += zd[i] * (gphi[b, k, i] + xi[b, k, i])
                    dirn = wgt * zd[i] if inverse else zd[i]
                    denom += zd[i] * dirn
                    zfd += zd[i] * nominal[b, k, i]
                bk = -cz - a_k
                excess = zfd - bk
                lk = max(excess, 0.0) / denom if denom > 0.0 else 0.0
                zf = 0.0
                for i in range(d):
                    dirn = wgt * zd[i] if inverse else zd[i]
                    fi = nominal[b, k, i] - lk * dirn if projection else nominal[b, k, i]
                    f[b, k, i] = fi
                    zf += zd[i] * fi
                lam[b, k], slack[b, k], alpha[b, k] = lk, bk - zf, a_k
                vdot[b] += zf + cz
                bound[b] -= a_k
            for i in range(d):
                ci = idx[k * d + i]
                F[b, ci] += f[b, k, i]
                for j in range(d):
                    MM[b, ci, idx[k * d + j]] += M[b, k, i, j]


@njit(cache=True, error_model="numpy", inline="always")
def _collision(s, sd, kind, p):
    """CollisionAvoidance.geometry at ``(s, ṡ)``: ``(M, ξ, ∇Φ, energy, damping)``;
    ``p = (ε, α_b, η, σ_gate)``."""
    eps, alpha_b, eta, gs = p[0], p[1], p[2], p[3]
    s2 = s * s
    w = 1.0 / (s2 * s2)
    dw = (-4.0 * w) / s
    approach = min(sd, 0.0)
    if kind == COLLISION_QUADRATIC:
        u, du = eps + approach * sd, 2.0 * approach
    else:
        gs2 = gs * gs
        e = math.exp(-0.5 * (approach * approach) / gs2)
        u, du = eps + 1.0 - e, approach / gs2 * e
    g = w * u
    sd2 = sd * sd
    damping = eta * g * sd if eta != 0.0 else 0.0
    return w * (u + 0.5 * sd * du), (0.5 * sd2) * u * dw, (alpha_b * w) * dw, g * sd2, damping


@njit(cache=True, error_model="numpy", inline="always")
def _scalar_leaf(s, sd, kind, p):
    """The scalar leaf's ``(M, ξ, ∇Φ, energy, damping)`` at ``(s, ṡ)`` (see
    ``distance_edge``)."""
    if kind == PRESERVATION:
        gain, eta, w = p[0], p[1], p[2]
        return w, 0.0, gain * w * s, w * (sd * sd), eta * w * sd
    return _collision(s, sd, kind, p)


@njit(cache=True, error_model="numpy", nogil=True)
def distance_edge(
    x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p, F, MM, out, vdot
):
    """A distance map into a scalar leaf, for every instance; adds the pullback into ``F``,
    ``MM`` (as ``block_edge``).

    Distance q starts at point ``pi[q]`` of ``x (B, N·dim)``; by the edge's geometry ``geo``
    it goes to point ``pj[q]`` (``POINT``: ``s = (‖Δ‖ − offset[q]) / R``, pairwise distances),
    to centre ``pj[q]`` of ``centers (1 or B, C, dim)`` (``CENTRE``: ``s = ‖Δ‖/R − 1``,
    circles) or to the plane of unit normal ``normals[q]`` (``PLANE``: ``s = (n·x_i +
    offset[q]) / R``, J̇ = 0, box walls); ``R = scales[·, q]``, ``scales (1 or B, P)``.
    kind: ``COLLISION_QUADRATIC``, ``COLLISION_EXPONENTIAL`` (``p = ε, α_b, η, σ_gate``) or
    ``PRESERVATION`` (``p = gain, η, w``).

    Writes the leaf's ``f, M, ξ, ∇Φ, energy, Bṡ`` into ``out (6, B, P)`` (``out (6, 0, P)``:
    not wanted, as in the whole-tree stages) and ``V̇`` into ``vdot (B,)``.
    """
    if geo == POINT and dim == 2:  # the teams' pairs: compiled with dim and kind known
        if kind == COLLISION_QUADRATIC:
            _pair_edge(x, xd, pi, pj, offset, scales, 2, COLLISION_QUADRATIC, p, F, MM, out, vdot)
        elif kind == PRESERVATION:
            _pair_edge(x, xd, pi, pj, offset, scales, 2, PRESERVATION, p, F, MM, out, vdot)
        else:
            _pair_edge(x, xd, pi, pj, offset, scales, 2, kind, p, F, MM, out, vdot)
    elif geo == POINT:
        _pair_edge(x, xd, pi, pj, offset, scales, dim, kind, p, F, MM, out, vdot)
    elif dim == 2:  # planar points, the shipped tasks': compiled with dim known
        _distance_edge(
            x, xd, pi, pj, geo, centers, normals, offset, scales, 2, kind, p, F, MM, out, vdot
        )
    else:
        _distance_edge(
            x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p, F, MM, out, vdot
        )


@njit(cache=True, error_model="numpy", inline="always")
def _distance_edge(
    x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p, F, MM, out, vdot
):
    """``distance_edge`` to circles (``CENTRE``) or planes (``PLANE``) with points of
    dimension dim (inlined where dim is a constant)."""
    B = x.shape[0]
    P = pi.shape[0]
    f, M, xi, gphi, energy, damping = out[0], out[1], out[2], out[3], out[4], out[5]
    delta = np.empty(dim)
    v = np.empty(dim)
    # per distance of an instance: the unit direction, the pulled-back force and metric
    # scalars and the rate term, computed for every distance first (iterations that do not
    # depend on each other, which the processor overlaps), then added into the root in the
    # order of the distances, the same additions in the same order as in one loop
    nrm, hs, ms, rates = np.empty((P, dim)), np.empty(P), np.empty(P), np.empty(P)
    cb_rows, sb_rows = centers.shape[0], scales.shape[0]
    keep = out.shape[1] > 0
    for b in range(B):
        cb = b if cb_rows > 1 else 0
        sb = b if sb_rows > 1 else 0
        for q in range(P):
            i, j = pi[q], pj[q]
            R = scales[sb, q]
            if geo == PLANE:
                s, vn = offset[q], 0.0
                for c in range(dim):
                    nrm[q, c] = normals[q, c]
                    s += nrm[q, c] * x[b, dim * i + c]
                    vn += nrm[q, c] * xd[b, dim * i + c]
                s, jd = s / R, 0.0
            else:
                r2 = 0.0
                for c in range(dim):
                    delta[c] = x[b, dim * i + c] - centers[cb, j, c]
                    v[c] = xd[b, dim * i + c]
                    r2 += delta[c] * delta[c]
                r = math.sqrt(r2)
                vn, vv = 0.0, 0.0
                for c in range(dim):
                    nrm[q, c] = delta[c] / r
                    vn += v[c] * nrm[q, c]
                    vv += v[c] * v[c]
                jd = vv - vn * vn
                s = r
                if R != 1.0:  # x / 1 is x: the divisions only where they change something
                    jd, s = jd / (r * R), s / R
                else:
                    jd = jd / r
                s = s - 1.0
            sd = vn / R if R != 1.0 else vn
            m, xq, gq, en, dq = _scalar_leaf(s, sd, kind, p)
            fq = -gq - dq - xq
            if keep:
                f[b, q], M[b, q] = fq, m
                xi[b, q], gphi[b, q], energy[b, q], damping[b, q] = xq, gq, en, dq
            rates[q] = sd * dq
            h = fq - m * jd
            if R != 1.0:
                h, m = h / R, m / (R * R)
            hs[q], ms[q] = h, m
        vdot[b] = 0.0
        for q in range(P):
            i = pi[q]
            vdot[b] -= rates[q]
            h, m = hs[q], ms[q]
            for c in range(dim):
                ri = dim * i + c
                F[b, ri] += h * nrm[q, c]
                mc = m * nrm[q, c]
                for e in range(dim):
                    MM[b, ri, dim * i + e] += mc * nrm[q, e]


@njit(cache=True, error_model="numpy", inline="always")
def _pair_edge(x, xd, pi, pj, offset, scales, dim, kind, p, F, MM, out, vdot):
    """``distance_edge`` between points (``POINT``), ``PAIR_LANES`` instances at a time
    (inlined where dim and kind are constants).

    Per distance, first every lane's unit direction, leaf and pulled-back force and metric
    scalars, the innermost loop over the lanes, on the lanes' copy of the state (vector
    instructions), then the lanes' pullbacks added into the root.  Each root entry of an
    instance receives its additions in the order of the distances, as in one loop over them:
    each instance's arithmetic is the same whichever lanes it shares.
    """
    B, n = x.shape
    P = pi.shape[0]
    W = PAIR_LANES
    X, XD, R = np.empty((n, W)), np.empty((n, W)), np.empty(W)
    leaf = np.empty((6, W))
    nrm, hs, ms, rates = np.empty((dim, W)), np.empty(W), np.empty(W), np.empty(W)
    per_instance = scales.shape[0] > 1
    keep = out.shape[1] > 0
    for lo in range(0, B, W):
        w = min(W, B - lo)
        for l in range(w):
            vdot[lo + l] = 0.0
            for k in range(n):
                X[k, l], XD[k, l] = x[lo + l, k], xd[lo + l, k]
        for q in range(P):
            i, j = dim * pi[q], dim * pj[q]
            for l in range(w):
                R[l] = scales[lo + l if per_instance else 0, q]
            for l in range(w):
                r2 = 0.0
                for c in range(dim):
                    dc = X[i + c, l] - X[j + c, l]
                    r2 += dc * dc
                r = math.sqrt(r2)
                vn, vv = 0.0, 0.0
                for c in range(dim):
                    nc = (X[i + c, l] - X[j + c, l]) / r
                    vc = XD[i + c, l] - XD[j + c, l]
                    nrm[c, l] = nc
                    vn += vc * nc
                    vv += vc * vc
                jd, s, Rl = vv - vn * vn, r - offset[q], R[l]
                if Rl != 1.0:
                    jd, s = jd / (r * Rl), s / Rl
                else:
                    jd = jd / r
                sd = vn / Rl if Rl != 1.0 else vn
                m, xs, gs, es, ds = _scalar_leaf(s, sd, kind, p)
                fs = -gs - ds - xs
                leaf[0, l], leaf[1, l], leaf[2, l] = fs, m, xs
                leaf[3, l], leaf[4, l], leaf[5, l] = gs, es, ds
                rates[l] = sd * ds
                h = fs - m * jd
                if Rl != 1.0:
                    h, m = h / Rl, m / (Rl * Rl)
                hs[l], ms[l] = h, m
            for l in range(w):
                b = lo + l
                if keep:
                    for k in range(6):
                        out[k, b, q] = leaf[k, l]
                vdot[b] -= rates[l]
                h, m = hs[l], ms[l]
                for c in range(dim):
                    ri, rj = i + c, j + c
                    F[b, ri] += h * nrm[c, l]
                    F[b, rj] -= h * nrm[c, l]
                    mc = m * nrm[c, l]
                    for e in range(dim):
                        wce = mc * nrm[e, l]
                        MM[b, ri, i + e] += wce
                        MM[b, rj, j + e] += wce
                        MM[b, ri, j + e] -= wce
                        MM[b, rj, i + e] -= wce


@njit(cache=True, error_model="numpy", inline="always")
def _goal_potential(z, p, table, far):
    """GoalAttractor.potential of one block: the closed-form ``log cosh`` part and the
    Gaussian part interpolated by ``table`` (``gauss_table``) up to ``r = 10σ``, ``far``
    (``_gaussian_part`` there) beyond."""
    w_u, w_l, sigma, alpha, gain = p[0], p[1], p[2], p[3], p[5]
    r2 = 0.0
    for i in range(z.shape[0]):
        r2 += z[i] * z[i]
    r = math.sqrt(r2)
    ar = alpha * r
    if ar < 20.0:
        small = math.sinh(0.5 * min(ar, 20.0))
        logcosh = math.log1p(2.0 * small * small)
    else:
        logcosh = ar + math.log1p(math.exp(-2.0 * ar)) - math.log(2.0)
    gauss = far if r >= 10.0 * sigma else _interpolate(table, 10.0 * sigma, r)
    return gain * (w_l / alpha * logcosh + (w_u - w_l) * gauss)


#: Chebyshev coefficients per panel of the goal potential's interpolant (``gauss_table``).
CHEB_NODES = 16


def gauss_panels(sigma: float, alpha: float) -> int:
    """Panels of ``gauss_table`` on ``[0, 10σ]``: each at most ``min(σ, 1/α)/2`` wide, so that
    the nearest poles of ``tanh(αρ)`` (``±iπ/2α``) and the Gaussian's growth off the real
    axis stay far from it; 16 coefficients then interpolate the rule to within 1e-14 of the
    potential's scale (tests/test_compiled.py)."""
    return int(math.ceil(20.0 * max(1.0, sigma * alpha)))


@njit(cache=True, error_model="numpy")
def gauss_table(sigma, alpha, panels, gl_x, gl_w):
    """Chebyshev coefficients ``(panels, CHEB_NODES)`` of ``_gaussian_part`` (the numpy
    code's Gauss–Legendre rule) on ``[0, 10σ]`` cut into ``panels`` equal panels: the values
    at each panel's Chebyshev points of the first kind, transformed."""
    D = CHEB_NODES
    width = 10.0 * sigma / panels
    table = np.zeros((panels, D))
    values = np.empty(D)
    for j in range(panels):
        for k in range(D):
            u = math.cos(math.pi * (k + 0.5) / D)
            values[k] = _gaussian_part(width * (j + 0.5 * (u + 1.0)), sigma, alpha, gl_x, gl_w)
        for m in range(D):
            acc = 0.0
            for k in range(D):
                acc += values[k] * math.cos(math.pi * m * (k + 0.5) / D)
            table[j, m] = (1.0 if m == 0 else 2.0) / D * acc
    return table


@njit(cache=True, error_model="numpy", inline="always")
def _interpolate(table, length, r):
    """The interpolant of ``table`` (panels of ``[0, length]``) at ``0 ≤ r ≤ length``
    (Clenshaw's recurrence on r's panel)."""
    panels = table.shape[0]
    width = length / panels
    j = min(int(r / width), panels - 1)
    u = 2.0 * (r - j * width) / width - 1.0
    b1, b2 = 0.0, 0.0
    for m in range(table.shape[1] - 1, 0, -1):
        b1, b2 = 2.0 * u * b1 - b2 + table[j, m], b1
    return u * b1 - b2 + table[j, 0]


@njit(cache=True, error_model="numpy")
def _gaussian_part(r, sigma, alpha, gl_x, gl_w):
    """``∫₀^min(r, 10σ) exp(−ρ²/2σ²) tanh(αρ) dρ`` by the numpy code's panels (beyond 10σ
    the integrand is below 1e-21, so the integral no longer depends on r)."""
    upper = min(r, 10.0 * sigma)
    if 18.0 >= 10.0 * sigma * alpha:
        return _panel(0.0 * upper, upper, sigma, alpha, gl_x, gl_w)
    split = min(upper, 18.0 / alpha)
    gauss = _panel(0.0 * split, split, sigma, alpha, gl_x, gl_w)
    return gauss + _panel(split, upper - split, sigma, alpha, gl_x, gl_w)


@njit(cache=True, error_model="numpy")
def _panel(lo, width, sigma, alpha, gl_x, gl_w):
    """``width · Σ_k W_k exp(−ρ_k²/2σ²) tanh(αρ_k)`` on ``ρ = lo + width · X``."""
    acc = 0.0
    s2 = sigma * sigma
    for k in range(gl_x.shape[0]):
        rho = lo + width * gl_x[k]
        acc += math.exp(-0.5 * (rho * rho) / s2) * math.tanh(alpha * rho) * gl_w[k]
    return width * acc


@njit(cache=True, error_model="numpy", nogil=True)
def block_potential(x, xd, idx, goal, d, kind, p, table, far):
    """``V = Σ_k ½ ż_kᵀ G ż_k + Φ_k`` of a block edge (as ``block_edge``; the goal's
    ``table, far`` as ``_goal_potential``), shape ``(B,)``."""
    if d == 2:  # planar blocks: compiled with d known, as block_edge
        return _block_potential(x, xd, idx, goal, 2, kind, p, table, far)
    return _block_potential(x, xd, idx, goal, d, kind, p, table, far)


@njit(cache=True, error_model="numpy", inline="always")
def _block_potential(x, xd, idx, goal, d, kind, p, table, far):
    """``block_potential`` (inlined where d is a constant)."""
    B = x.shape[0]
    K = idx.shape[0] // d
    V = np.zeros(B)
    z = np.empty(d)
    zd = np.empty(d)
    gb_rows = goal.shape[0]
    for b in range(B):
        gb = b if gb_rows > 1 else 0
        for k in range(K):
            r2, kin = 0.0, 0.0
            for i in range(d):
                c = idx[k * d + i]
                z[i] = x[b, c] - goal[gb, k * d + i]
                zd[i] = xd[b, c]
                r2 += z[i] * z[i]
            if kind == DAMPER:
                w, phi = p[0], 0.0
            else:
                w = (p[0] - p[1]) * math.exp((-0.5 / (p[2] * p[2])) * r2) + p[1]
                phi = _goal_potential(z, p, table, far)
            for i in range(d):
                kin += zd[i] * (w * zd[i])
            V[b] += 0.5 * kin + phi
    return V


@njit(cache=True, error_model="numpy", inline="always")
def _scalar_potential(s, sd, kind, p):
    """The scalar leaf's ``½ g ṡ² + Φ`` at ``(s, ṡ)`` (see ``distance_edge``)."""
    if kind == PRESERVATION:
        gain, w = p[0], p[2]
        return 0.5 * (sd * (w * sd)) + 0.5 * gain * w * (s * s)
    approach = min(sd, 0.0)
    if kind == COLLISION_QUADRATIC:
        u = p[0] + approach * sd
    else:
        u = p[0] + 1.0 - math.exp(-0.5 * (approach * approach) / (p[3] * p[3]))
    s2 = s * s
    s4 = s2 * s2
    return 0.5 * (sd * ((u / (s2 * s2)) * sd)) + (0.5 * p[1]) / (s4 * s4)


@njit(cache=True, error_model="numpy", nogil=True)
def distance_potential(x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p):
    """``V = Σ_p ½ g ṡ² + Φ`` of a distance edge (as ``distance_edge``), shape ``(B,)``."""
    if dim == 2:  # planar points: compiled with dim known, as distance_edge
        return _distance_potential(x, xd, pi, pj, geo, centers, normals, offset, scales, 2, kind, p)
    return _distance_potential(x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p)


@njit(cache=True, error_model="numpy", inline="always")
def _distance_potential(x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p):
    """``distance_potential`` (inlined where dim is a constant)."""
    B = x.shape[0]
    P = pi.shape[0]
    V = np.zeros(B)
    cb_rows, sb_rows = centers.shape[0], scales.shape[0]
    pair = geo == POINT
    for b in range(B):
        cb = b if cb_rows > 1 else 0
        sb = b if sb_rows > 1 else 0
        for q in range(P):
            i, j = pi[q], pj[q]
            R = scales[sb, q]
            if geo == PLANE:
                s, vn = offset[q], 0.0
                for c in range(dim):
                    s += normals[q, c] * x[b, dim * i + c]
                    vn += normals[q, c] * xd[b, dim * i + c]
                V[b] += _scalar_potential(s / R, vn / R, kind, p)
                continue
            r2, vn = 0.0, 0.0
            for c in range(dim):
                other = x[b, dim * j + c] if pair else centers[cb, j, c]
                dc = x[b, dim * i + c] - other
                r2 += dc * dc
            r = math.sqrt(r2)
            for c in range(dim):
                other = x[b, dim * j + c] if pair else centers[cb, j, c]
                vo = xd[b, dim * j + c] if pair else 0.0
                vn += (xd[b, dim * i + c] - vo) * ((x[b, dim * i + c] - other) / r)
            s = (r - offset[q]) / R if pair else r / R - 1.0
            V[b] += _scalar_potential(s, vn / R, kind, p)
    return V


@njit(cache=True, error_model="numpy", nogil=True)
def resolve(F, MM, tol):
    """``a = M⁻¹ f`` per instance and whether it is defined: ``F (B, n)``, ``MM (B, n, n)``.

    n = 2: the closed-form LDLᵀ of ``tree._lenient_resolve``; otherwise a Cholesky
    factorisation of the lower triangle with its tests (finite entries, pivots above ``tol``
    of their diagonal entries), then substitution: ``LANES`` instances side by side
    (``_factor_lanes``, ``_substitute_lanes``) in a batch of at least ``LANES / 2``, else one
    by one (``_cholesky``, ``_substitute``), every instance's arithmetic the same both ways;
    then the test of a finite solution.  Returns ``a (B, n)``, ``ok (B,)`` and the number of
    instances that failed.
    """
    B, n = F.shape
    a = np.empty((B, n))
    ok = np.ones(B, dtype=np.bool_)
    if n == 2:
        for b in range(B):
            m00, m10, m11 = MM[b, 0, 0], MM[b, 1, 0], MM[b, 1, 1]
            ok[b] = (m00 > 0) and (m00 * m11 - m10 * m10 > (tol * m11) * m00)
            l10 = m10 / m00
            a1 = (F[b, 1] - l10 * F[b, 0]) / (m11 - l10 * m10)
            a[b, 1] = a1
            a[b, 0] = F[b, 0] / m00 - l10 * a1
    elif B >= LANES // 2:  # side by side (below, a lane loop's set-up costs more than it saves)
        L, y = np.empty((n, n, LANES)), np.empty((n, LANES))
        for lo in range(0, B, LANES):
            w = min(LANES, B - lo)
            _factor_lanes(MM, lo, w, tol, L, ok)
            _substitute_lanes(L, F, lo, w, y, a)
    else:  # one after the other, the same arithmetic
        L = np.empty((n, n))
        for b in range(B):
            ok[b] = _cholesky(MM[b], L, tol)
            if ok[b]:
                _substitute(L, F[b], a[b])
    failed = 0
    for b in range(B):
        good = ok[b]
        for i in range(n):
            good = good and math.isfinite(a[b, i])
        ok[b] = good
        failed += not good
    return a, ok, failed


@njit(cache=True, error_model="numpy")
def _factor_lanes(MM, lo, w, tol, L, ok):
    """The lower Cholesky factors of the ``w ≤ LANES`` metrics ``MM[lo : lo + w] (w, n, n)``
    into ``L (n, n, LANES)`` (entry ``L[i, j, l]`` of instance ``lo + l``); ``ok[lo + l]``
    False where the metric is not finite or a pivot is not above ``tol`` of its diagonal
    entry (or not positive).

    Each entry is the textbook column-by-column ``L[i, j] = (M[i, j] − Σ_k L[i, k] L[j, k])
    / L[j, j]``, the sum in the order k = 0, 1, …, and ``L[j, j] = √(M[j, j] − Σ_k L[j, k]²)``;
    an instance's arithmetic is the same whichever lanes it shares, and so is its factor.
    """
    n = MM.shape[1]
    inv = np.empty(LANES)
    for l in range(w):
        good = True
        for i in range(n):
            for j in range(n):
                good = good and math.isfinite(MM[lo + l, i, j])
            for j in range(i + 1):
                L[i, j, l] = MM[lo + l, i, j]
        ok[lo + l] = good
    for j in range(n):
        for k in range(j):
            for l in range(w):
                L[j, j, l] -= L[j, k, l] * L[j, k, l]
        for l in range(w):
            s = L[j, j, l]
            ok[lo + l] = ok[lo + l] and s > 0.0 and s > tol * MM[lo + l, j, j]
            ljj = math.sqrt(s) if s > 0.0 else 1.0  # a failed pivot: any finite number
            L[j, j, l] = ljj
            inv[l] = 1.0 / ljj  # one division per column (a product per entry)
        for i in range(j + 1, n):
            for k in range(j):
                for l in range(w):
                    L[i, j, l] -= L[i, k, l] * L[j, k, l]
            for l in range(w):
                L[i, j, l] *= inv[l]


@njit(cache=True, error_model="numpy")
def _substitute_lanes(L, F, lo, w, y, a):
    """``a[lo + l]`` with ``L Lᵀ a = F[lo + l]`` for the ``w`` factors of ``L (n, n,
    LANES)`` (see ``_factor_lanes``), by forward then back substitution in ``y (n, LANES)``.

    The forward pass goes by columns (once ``y[j]`` is known, ``L[i, j] y[j]`` leaves every
    later entry): each entry sees the subtractions in the order j = 0, 1, …, as by rows.
    """
    n = F.shape[1]
    for i in range(n):
        for l in range(w):
            y[i, l] = F[lo + l, i]
    for j in range(n):
        for l in range(w):
            y[j, l] = y[j, l] / L[j, j, l]
        for i in range(j + 1, n):
            for l in range(w):
                y[i, l] -= L[i, j, l] * y[j, l]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            for l in range(w):
                y[i, l] -= L[j, i, l] * y[j, l]
        for l in range(w):
            y[i, l] = y[i, l] / L[i, i, l]
    for l in range(w):
        for i in range(n):
            a[lo + l, i] = y[i, l]


@njit(cache=True, error_model="numpy")
def _cholesky(M, L, tol):
    """Lower Cholesky factor of ``M (n, n)`` into ``L``; False where M is not finite or a
    pivot is not above ``tol`` of its diagonal entry (or not positive).

    Column by column, each entry ``L[i, j] = (M[i, j] − Σ_k L[i, k] L[j, k]) / L[j, j]`` a
    sum in the order k = 0, 1, …; four rows of a column are summed side by side (four
    independent chains of dependent subtractions instead of one), which changes no entry's
    arithmetic.
    """
    n = M.shape[0]
    for j in range(n):
        for k in range(n):
            if not math.isfinite(M[j, k]):
                return False
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0 and s > tol * M[j, j]):
            return False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        inv = 1.0 / ljj  # one division per column (a product per entry)
        i = j + 1
        while i + 3 < n:
            t0, t1, t2, t3 = M[i, j], M[i + 1, j], M[i + 2, j], M[i + 3, j]
            for k in range(j):
                ljk = L[j, k]
                t0 -= L[i, k] * ljk
                t1 -= L[i + 1, k] * ljk
                t2 -= L[i + 2, k] * ljk
                t3 -= L[i + 3, k] * ljk
            L[i, j], L[i + 1, j], L[i + 2, j], L[i + 3, j] = t0 * inv, t1 * inv, t2 * inv, t3 * inv
            i += 4
        for r in range(i, n):
            t = M[r, j]
            for k in range(j):
                t -= L[r, k] * L[j, k]
            L[r, j] = t * inv
    return True


@njit(cache=True, error_model="numpy")
def _substitute(L, f, a):
    """``a`` with ``L Lᵀ a = f`` (forward, then back substitution).  The forward pass goes
    by columns (once ``a[j]`` is known, ``L[i, j] a[j]`` leaves every later entry, independent
    updates): each entry sees the same subtractions in the same order (j = 0, 1, …) as by
    rows."""
    n = f.shape[0]
    for i in range(n):
        a[i] = f[i]
    for j in range(n):
        aj = a[j] / L[j, j]
        a[j] = aj
        for i in range(j + 1, n):
            a[i] -= L[i, j] * aj
    for i in range(n - 1, -1, -1):
        t = a[i]
        for j in range(i + 1, n):
            t -= L[j, i] * a[j]
        a[i] = t / L[i, i]


@njit(cache=True, error_model="numpy", nogil=True)
def cholesky_solve(L, F):
    """``a`` with ``L Lᵀ a = f`` per instance: ``L (B, n, n)`` lower, ``F (B, n)``."""
    B, n = F.shape
    a = np.empty((B, n))
    for b in range(B):
        _substitute(L[b], F[b], a[b])
    return a


@njit(cache=True, error_model="numpy", nogil=True)
def pair_clearance(points, pairs, safety):
    """``min_p ‖x_i − x_j‖ − safety`` over the pairs ``(i, j)`` of ``pairs (P, 2)`` for each
    configuration of planar robots ``points (M, 2N)``, shape ``(M,)`` (NaN where a distance
    is).  The smallest squared distance, then one square root: ``√`` is monotone and
    correctly rounded, so this is ``min_p √d_p²`` bit for bit."""
    M = points.shape[0]
    out = np.empty(M)
    for r in range(M):
        best, nan = np.inf, False
        for p in range(pairs.shape[0]):
            i, j = 2 * pairs[p, 0], 2 * pairs[p, 1]
            dx = points[r, i] - points[r, j]
            dy = points[r, i + 1] - points[r, j + 1]
            d2 = dx * dx + dy * dy
            nan = nan or d2 != d2
            best = min(best, d2)
        out[r] = np.nan if nan else math.sqrt(best) - safety
    return out


@njit(cache=True, error_model="numpy")
def _rows(a, lo, hi):
    """Rows ``lo … hi − 1`` of a per-instance edge array ``(B, …)``, or the array itself as
    a slice where it has one row shared by the batch (or none: no action)."""
    return a[lo:hi] if a.shape[0] > 1 else a[0 : a.shape[0]]


@njit(cache=True, error_model="numpy")
def _stage(x, xd, t, blocks, distances, tol, lo):
    """The root acceleration ``a (m, n)`` and the certified rate ``bound (m,)`` of instances
    ``lo … lo + m − 1`` of the batch, at their ``x, xd (m, n)``, times ``t (1 or m,)`` s (the
    edges' per-instance arrays are read at those rows; see ``tree_stage``)."""
    m, n = x.shape
    hi = lo + m
    F = np.zeros((m, n))
    MM = np.zeros((m, n, n))
    bound = np.zeros(m)
    for edge in blocks:
        idx, goal, act, kind, p, flags, d, _, _ = edge
        K = idx.shape[0] // d
        vec, M = np.empty((5, m, K, d)), np.empty((m, K, d, d))
        blk, tot = np.empty((4, m, K)), np.empty((2, m))
        goal, act = _rows(goal, lo, hi), _rows(act, lo, hi)
        block_edge(x, xd, idx, goal, t, act, kind, p, flags, F, MM, vec, M, blk, tot)
        bound += tot[1]
    for edge in distances:
        pi, pj, geo, centers, normals, offset, scales, dim, kind, p = edge
        centers, scales = _rows(centers, lo, hi), _rows(scales, lo, hi)
        out, vdot = np.empty((6, 0, pi.shape[0])), np.empty(m)  # the leaves' outputs unwanted
        distance_edge(
            x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p, F, MM, out, vdot
        )
        bound += vdot
    a, ok, failed = resolve(F, MM, tol)
    if failed:
        for b in range(m):
            if not ok[b]:
                a[b, :] = np.nan
    return a, bound


@njit(cache=True, error_model="numpy")
def _span(B, s, spans):
    """The instances ``lo … hi − 1`` of span ``s`` of ``spans`` equal parts of a batch of B."""
    return s * B // spans, (s + 1) * B // spans


@njit(cache=True, error_model="numpy")
def _stage_span(x, xd, t, blocks, distances, tol, s, spans, a, bound):
    """``_stage`` of span ``s`` of ``spans`` of the batch, written into ``a, bound``."""
    lo, hi = _span(x.shape[0], s, spans)
    a[lo:hi], bound[lo:hi] = _stage(
        x[lo:hi], xd[lo:hi], _rows(t, lo, hi), blocks, distances, tol, lo
    )


@njit(cache=True, error_model="numpy", nogil=True)
def tree_stage(x, xd, t, blocks, distances, tol, spans):
    """The root acceleration ``a (B, n)`` and the certified rate ``bound (B,)`` of a whole
    compiled tree at ``x, xd (B, n)``, time ``t (1 or B,)`` s, as ``RMPTree.evaluate`` with
    ``strict=False`` (NaN where resolve is undefined), for ``n ≤ 128``
    (``tree._KERNEL_RESOLVE_MAX_DIM``).

    ``blocks``: per block edge ``(idx, goal, act, kind, p, flags, d, table, far)`` (see
    ``block_edge``; ``table, far``: the goal potential's, see ``block_potential``);
    ``distances``: per distance edge ``(pi, pj, geo, centers, normals, offset, scales, dim,
    kind, p)`` (see ``distance_edge``); ``tol``: resolve's pivot tolerance.  The batch is
    evaluated in ``spans`` consecutive equal parts, one after the other (parts whose root
    metrics stay in the cache while the edges add into them and resolve factorises them);
    each instance's arithmetic is the same whatever the parts, and so are the results.
    """
    B, n = x.shape
    a, bound = np.empty((B, n)), np.empty(B)
    for s in range(spans):
        _stage_span(x, xd, t, blocks, distances, tol, s, spans, a, bound)
    return a, bound


@njit(cache=True, error_model="numpy")
def tree_potential(x, xd, blocks, distances, lo):
    """``V (m,)`` of instances ``lo … lo + m − 1`` of a whole compiled tree at their ``x, xd
    (m, n)`` (edges as ``tree_stage``)."""
    m = x.shape[0]
    V = np.zeros(m)
    for edge in blocks:
        idx, goal, _, kind, p, _, d, table, far = edge
        V += block_potential(x, xd, idx, _rows(goal, lo, lo + m), d, kind, p, table, far)
    for edge in distances:
        pi, pj, geo, centers, normals, offset, scales, dim, kind, p = edge
        centers, scales = _rows(centers, lo, lo + m), _rows(scales, lo, lo + m)
        V += distance_potential(x, xd, pi, pj, geo, centers, normals, offset, scales, dim, kind, p)
    return V


@njit(cache=True, error_model="numpy")
def _substep_span(q, qd, t, h, k1a, b1, blocks, distances, tol, hermite, s, spans, out):
    """``rk4_substep`` of span ``s`` of ``spans`` of the batch, written into ``out``."""
    q1_out, qd1_out, bound_out, V1_out, lost_out, points = out
    B, n = q.shape
    lo, hi = _span(B, s, spans)
    q, qd, t, k1a, b1 = q[lo:hi], qd[lo:hi], t[lo:hi], k1a[lo:hi], b1[lo:hi]
    k2v = qd + 0.5 * h * k1a
    k2a, b2 = _stage(q + 0.5 * h * qd, k2v, t + 0.5 * h, blocks, distances, tol, lo)
    k3v = qd + 0.5 * h * k2a
    k3a, b3 = _stage(q + 0.5 * h * k2v, k3v, t + 0.5 * h, blocks, distances, tol, lo)
    k4v = qd + h * k3a
    k4a, b4 = _stage(q + h * k3v, k4v, t + h, blocks, distances, tol, lo)
    q1 = q + h / 6.0 * (qd + 2 * k2v + 2 * k3v + k4v)
    qd1 = qd + h / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
    bound = h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)
    m = hi - lo
    lost = np.zeros(m, dtype=np.bool_)
    for b in range(m):
        finite = True
        for i in range(n):
            finite = finite and math.isfinite(q1[b, i]) and math.isfinite(qd1[b, i])
        if not finite:
            lost[b] = True
            q1[b, :], qd1[b, :], bound[b] = q[b, :], qd[b, :], 0.0
    V1_out[lo:hi] = tree_potential(q1, qd1, blocks, distances, lo)
    q1_out[lo:hi], qd1_out[lo:hi], bound_out[lo:hi], lost_out[lo:hi] = q1, qd1, bound, lost
    for p in range(hermite.shape[0]):
        w0, w1, w2, w3 = hermite[p, 0], hermite[p, 1], hermite[p, 2], hermite[p, 3]
        for b in range(m):
            for i in range(n):
                points[p * B + lo + b, i] = (
                    w0 * q[b, i] + w1 * (h * qd[b, i]) + w2 * q1[b, i] + w3 * (h * qd1[b, i])
                )


# The simulator's kernel lives here, beside the kernels it calls: numba's on-disk cache of a
# function is invalidated by edits to its own file only, so a kernel in another file would
# keep running stale copies of these.
@njit(cache=True, error_model="numpy", nogil=True)
def rk4_substep(q, qd, t, h, k1a, b1, blocks, distances, tol, hermite, spans):
    """One RK4 substep of ``h`` s from ``q, qd (B, n)`` at times ``t (B,)``.

    ``k1a (B, n)``, ``b1 (B,)``: the acceleration and rate bound at the start (the first
    stage); ``blocks, distances, tol``: the tree as ``tree_stage`` takes it; ``hermite (S,
    4)``: the cubic Hermite weights of the clearance's sample points; ``spans``: the batch's
    parts, as ``tree_stage``.

    Returns ``q1, qd1 (B, n)``, ``bound (B,)`` (RK4's ``h/6·(b₁ + 2b₂ + 2b₃ + b₄)``), ``V1
    (B,)``, ``lost (B,)`` (a stage left the finite numbers: the instance stays put with
    bound 0) and the sample points ``(S·B, n)`` (row ``s·B + b``: point s of instance b).
    """
    B, n = q.shape
    out = (
        np.empty((B, n)),
        np.empty((B, n)),
        np.empty(B),
        np.empty(B),
        np.empty(B, dtype=np.bool_),
        np.empty((hermite.shape[0] * B, n)),
    )
    for s in range(spans):
        _substep_span(q, qd, t, h, k1a, b1, blocks, distances, tol, hermite, s, spans, out)
    return out
