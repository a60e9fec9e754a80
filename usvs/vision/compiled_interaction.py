"""The paper's coefficients of eq 21 (from eqs 18–20), one plain-Python kernel compiled by numba where it pays.

`usvs.vision.interaction.paper_moment_interaction` needs them every image: as Python float arithmetic (with
the conversions of the pose and the semi-axes) they cost ~3 µs, compiled well under 1 µs. The kernel follows
`usvs.sim.compiled`'s pattern (``math`` only, no fast-math: the same floats bit for bit interpreted or compiled by
`usvs.sim.compiled.jitted`); `usvs.vision.compiled_moments.frame_kernel` decides which one runs.
"""

from __future__ import annotations

import math

import numpy as np

from usvs.sim import compiled


@compiled.callable_from_kernels
def paper_coefficient_vector(sMo: np.ndarray, axes: np.ndarray, c: np.ndarray) -> None:
    """c (13,) ← (1, A1..A6, B1..B6): the coefficients of eq 21 at the estimated organ pose sMo (4, 4) in {s}
    and semi-axes (a1, a2, a3) (3,) m.

    ñ = sRo·C·sRoᵀ·(sP − sto) with C = r·diag(1/a1², 1/a2², 1/a3²), r = (a1 + a2 + a3)/3 and sP = (x, y, 0):
    ñx·ñz = −(A1x² + A2xy + A3y² + A4x + A5y + A6), ñy·ñz = −(B1x² + … + B6).
    """
    a1, a2, a3 = axes[0], axes[1], axes[2]
    r = (a1 + a2 + a3) / 3.0
    c1, c2, c3 = r / (a1 * a1), r / (a2 * a2), r / (a3 * a3)
    r00, r01, r02, t0 = sMo[0, 0], sMo[0, 1], sMo[0, 2], sMo[0, 3]
    r10, r11, r12, t1 = sMo[1, 0], sMo[1, 1], sMo[1, 2], sMo[1, 3]
    r20, r21, r22, t2 = sMo[2, 0], sMo[2, 1], sMo[2, 2], sMo[2, 3]
    # Q = R·C·Rᵀ (symmetric): Q_kl = Σ_m c_m·R_km·R_lm; only rows 0, 1, 2 against columns 0, 1, 2 are needed.
    q00 = c1 * r00 * r00 + c2 * r01 * r01 + c3 * r02 * r02
    q01 = c1 * r00 * r10 + c2 * r01 * r11 + c3 * r02 * r12
    q02 = c1 * r00 * r20 + c2 * r01 * r21 + c3 * r02 * r22
    q11 = c1 * r10 * r10 + c2 * r11 * r11 + c3 * r12 * r12
    q12 = c1 * r10 * r20 + c2 * r11 * r21 + c3 * r12 * r22
    q22 = c1 * r20 * r20 + c2 * r21 * r21 + c3 * r22 * r22
    # ñ = Q[:, 0]·x + Q[:, 1]·y + e with e = −Q·t
    e0 = -(q00 * t0 + q01 * t1 + q02 * t2)
    e1 = -(q01 * t0 + q11 * t1 + q12 * t2)
    e2 = -(q02 * t0 + q12 * t1 + q22 * t2)
    c[0] = 1.0
    # Coefficients of −ñ_k·ñz in the monomials (x², xy, y², x, y, 1), ñ_k = p0·x + p1·y + e_k: A for k = x, B for y.
    for base, p0, p1, ek in ((1, q00, q01, e0), (7, q01, q11, e1)):
        c[base] = -(p0 * q02)
        c[base + 1] = -(p0 * q12 + p1 * q02)
        c[base + 2] = -(p1 * q12)
        c[base + 3] = -(p0 * e2 + ek * q02)
        c[base + 4] = -(p1 * e2 + ek * q12)
        c[base + 5] = -(ek * e2)


def paper_moment_coefficients(M: np.ndarray, sMo: np.ndarray, axes: np.ndarray, c: np.ndarray,
                              mc: np.ndarray) -> None:
    """c (13,) ← eq 21's (1, A1..A6, B1..B6) (`paper_coefficient_vector`) and mc (325,) ← m ⊗ c, m = M[:5, :5]
    row-major (M: moments of order ≥ 4): mc[13·p + r] = m_p·c_r, numpy's ``(M[:5, :5].reshape(25, 1) * c).ravel()``
    bit for bit (the operand of `usvs.vision.interaction.paper_moment_interaction`'s product)."""
    paper_coefficient_vector(sMo, axes, c)
    for i in range(5):
        for j in range(5):
            for r in range(13):
                mc[13 * (5 * i + j) + r] = M[i, j] * c[r]


def boundary_node_rows(P: np.ndarray, n: np.ndarray, nodes: np.ndarray, weights: np.ndarray, min_inplane: float,
                       i: np.ndarray, j: np.ndarray, monomials: np.ndarray, speed: np.ndarray, xw: np.ndarray) -> None:
    """The element-wise rows of the boundary form (`usvs.vision.interaction.boundary_moment_rows`) for the polygon
    P (N, 2) m (closed implicitly) with unit outward surface normals n (N, 3) on its edges, at the q Gauss–Legendre
    nodes t (weights w) on [0, 1] of every edge k → k+1, column l·N + k (node-major), with x = (1 − t)·x_k +
    t·x_(k+1) (the same for y): monomials (K, q·N) ← x^i[r]·y^j[r] (powers by repeated products from 1); speed
    (6, q·N) ← the normal speed · ds · w per unit twist component (−w·dy, w·dx, −k·ds·w, −k·ds·w·y, k·ds·w·x,
    y·w·dy + x·w·dx; k = nz / max(√(nx² + ny²), min_inplane), ds = √(dx² + dy²)); xw (2, q·N) ← x, w·dy. The
    element-wise floats of the vectorised numpy rows before this kernel, bit for bit (the sums over the nodes stay
    numpy's products)."""
    N, q, K = P.shape[0], nodes.shape[0], i.shape[0]
    for node in range(q):
        t, w = nodes[node], weights[node]
        for k in range(N):
            x0, y0 = P[k, 0], P[k, 1]
            x1, y1 = P[(k + 1) % N, 0], P[(k + 1) % N, 1]
            c = node * N + k
            x, y = (1.0 - t) * x0 + t * x1, (1.0 - t) * y0 + t * y1
            dx, dy = -x0 + x1, -y0 + y1
            wdx, wdy = w * dx, w * dy
            nx, ny = n[k, 0], n[k, 1]
            inplane = math.sqrt(nx * nx + ny * ny)
            kds = w * (n[k, 2] / (inplane if not inplane < min_inplane else min_inplane) * math.sqrt(dx * dx + dy * dy))
            speed[0, c], speed[1, c], speed[2, c] = -wdy, wdx, -kds
            speed[3, c], speed[4, c], speed[5, c] = y * -kds, x * kds, y * wdy + x * wdx
            xw[0, c], xw[1, c] = x, wdy
            for r in range(K):
                xp = yp = 1.0
                for _ in range(i[r]):
                    xp = xp * x
                for _ in range(j[r]):
                    yp = yp * y
                monomials[r, c] = xp * yp


def relative_matrix_error(L_hat: np.ndarray, L: np.ndarray, scale: np.ndarray, squares: np.ndarray) -> float:
    """‖(L̂ − L)/scale‖_F / ‖L/scale‖_F of two (k, 6) matrices, rows scaled by scale (k,), k·6 ≤ 128; squares
    (2, k·6) scratch. numpy's floats for ``np.sqrt((D * D).sum() / (R * R).sum())`` bit for bit: the element-wise
    squares in row-major order, then its pairwise summation of fewer than 129 terms (eight partial sums of every
    eighth term, added pairwise, then the remainder in order; a plain sum below eight terms)."""
    rows, cols = L.shape[0], L.shape[1]
    for r in range(rows):
        for c in range(cols):
            d, e = (L_hat[r, c] - L[r, c]) / scale[r], L[r, c] / scale[r]
            squares[0, r * cols + c], squares[1, r * cols + c] = d * d, e * e
    n, num, den = rows * cols, 0.0, 0.0
    for which in range(2):
        a = squares[which]
        if n < 8:
            s = 0.0
            for i in range(n):
                s += a[i]
        else:
            r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
            m = n - n % 8
            for i in range(8, m, 8):
                r0, r1, r2, r3 = r0 + a[i], r1 + a[i + 1], r2 + a[i + 2], r3 + a[i + 3]
                r4, r5, r6, r7 = r4 + a[i + 4], r5 + a[i + 5], r6 + a[i + 6], r7 + a[i + 7]
            s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
            for i in range(m, n):
                s += a[i]
        if which == 0:
            num = s
        else:
            den = s
    if den == 0.0:  # (numpy's x/0: inf, or NaN for 0/0 and NaN/0)
        return math.inf if num > 0.0 else math.nan
    return math.sqrt(num / den)
