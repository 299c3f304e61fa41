"""The EKF step of the lesson's own case — 3 states, 2 measurements — written out on Python floats.

:func:`ekf_ref.filters.ekf_step` is numpy algebra (``_predict_cov`` then ``_update_core``), the
readable form and the one to learn from. On a 3×3 problem numpy's per-call overhead (about a
microsecond for each of the twenty-odd small products) costs several times the arithmetic, so when
every input is a clean float64 array of the lesson's shapes ``ekf_step`` hands the products to
:func:`step_3_2`, the same formulas with every entry written out (about 200 multiplications).
The tests check the two against each other on thousands of random problems.

Notation: matrices are flat row-major lists, so ``p[1]`` is P[0, 1]. Covariances are symmetrized
on the way in: ``sym(F P Fᵀ + Q) = F sym(P) Fᵀ + sym(Q)``, so that gives what the numpy path's
final ``(P + Pᵀ)/2`` gives, and only upper triangles of symmetric products need computing.
"""

from __future__ import annotations


def step_3_2(p, q, F, H, r, xp, y):
    """Predict covariance and Joseph-form update for n = 3, m = 2, on floats.

    p, q: P and Q (9 each); F: the motion Jacobian (9); H: the measurement Jacobian (6); r: R (4);
    xp: the predicted mean f(x, u) (3); y: the innovation (2).
    Returns 22 floats: x⁺ (3), P⁺ (9), S (4), K (6), each row-major.
    The gain divides by det S; a singular S gives inf/nan as numpy's path does (ZeroDivisionError
    is left to the caller, which falls back to that path).
    """
    # P and Q, symmetrized: only their upper triangles are read below.
    p00, p11, p22 = p[0], p[4], p[8]
    p01, p02, p12 = 0.5 * (p[1] + p[3]), 0.5 * (p[2] + p[6]), 0.5 * (p[5] + p[7])
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = F

    # A = F P
    a00 = f00 * p00 + f01 * p01 + f02 * p02
    a01 = f00 * p01 + f01 * p11 + f02 * p12
    a02 = f00 * p02 + f01 * p12 + f02 * p22
    a10 = f10 * p00 + f11 * p01 + f12 * p02
    a11 = f10 * p01 + f11 * p11 + f12 * p12
    a12 = f10 * p02 + f11 * p12 + f12 * p22
    a20 = f20 * p00 + f21 * p01 + f22 * p02
    a21 = f20 * p01 + f21 * p11 + f22 * p12
    a22 = f20 * p02 + f21 * p12 + f22 * p22

    # the prior C = P⁻ = A Fᵀ + Q (upper triangle)
    c00 = a00 * f00 + a01 * f01 + a02 * f02 + q[0]
    c01 = a00 * f10 + a01 * f11 + a02 * f12 + 0.5 * (q[1] + q[3])
    c02 = a00 * f20 + a01 * f21 + a02 * f22 + 0.5 * (q[2] + q[6])
    c11 = a10 * f10 + a11 * f11 + a12 * f12 + q[4]
    c12 = a10 * f20 + a11 * f21 + a12 * f22 + 0.5 * (q[5] + q[7])
    c22 = a20 * f20 + a21 * f21 + a22 * f22 + q[8]

    # B = P⁻ Hᵀ (3×2)
    h00, h01, h02, h10, h11, h12 = H
    b00 = c00 * h00 + c01 * h01 + c02 * h02
    b01 = c00 * h10 + c01 * h11 + c02 * h12
    b10 = c01 * h00 + c11 * h01 + c12 * h02
    b11 = c01 * h10 + c11 * h11 + c12 * h12
    b20 = c02 * h00 + c12 * h01 + c22 * h02
    b21 = c02 * h10 + c12 * h11 + c22 * h12

    # S = H B + R (symmetric 2×2) and its inverse by the adjugate
    r00, r11 = r[0], r[3]
    r01 = 0.5 * (r[1] + r[2])
    s00 = h00 * b00 + h01 * b10 + h02 * b20 + r00
    s01 = h00 * b01 + h01 * b11 + h02 * b21 + r01
    s11 = h10 * b01 + h11 * b11 + h12 * b21 + r11
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det

    # K = B S⁻¹ (3×2)
    k00, k01 = b00 * i00 + b01 * i01, b00 * i01 + b01 * i11
    k10, k11 = b10 * i00 + b11 * i01, b10 * i01 + b11 * i11
    k20, k21 = b20 * i00 + b21 * i01, b20 * i01 + b21 * i11

    # E = I - K H
    e00, e01, e02 = 1.0 - k00 * h00 - k01 * h10, -k00 * h01 - k01 * h11, -k00 * h02 - k01 * h12
    e10, e11, e12 = -k10 * h00 - k11 * h10, 1.0 - k10 * h01 - k11 * h11, -k10 * h02 - k11 * h12
    e20, e21, e22 = -k20 * h00 - k21 * h10, -k20 * h01 - k21 * h11, 1.0 - k20 * h02 - k21 * h12

    # G = E P⁻
    g00 = e00 * c00 + e01 * c01 + e02 * c02
    g01 = e00 * c01 + e01 * c11 + e02 * c12
    g02 = e00 * c02 + e01 * c12 + e02 * c22
    g10 = e10 * c00 + e11 * c01 + e12 * c02
    g11 = e10 * c01 + e11 * c11 + e12 * c12
    g12 = e10 * c02 + e11 * c12 + e12 * c22
    g20 = e20 * c00 + e21 * c01 + e22 * c02
    g21 = e20 * c01 + e21 * c11 + e22 * c12
    g22 = e20 * c02 + e21 * c12 + e22 * c22

    # M = K R
    m00, m01 = k00 * r00 + k01 * r01, k00 * r01 + k01 * r11
    m10, m11 = k10 * r00 + k11 * r01, k10 * r01 + k11 * r11
    m20, m21 = k20 * r00 + k21 * r01, k20 * r01 + k21 * r11

    # Joseph form P⁺ = G Eᵀ + M Kᵀ (upper triangle)
    n00 = g00 * e00 + g01 * e01 + g02 * e02 + m00 * k00 + m01 * k01
    n01 = g00 * e10 + g01 * e11 + g02 * e12 + m00 * k10 + m01 * k11
    n02 = g00 * e20 + g01 * e21 + g02 * e22 + m00 * k20 + m01 * k21
    n11 = g10 * e10 + g11 * e11 + g12 * e12 + m10 * k10 + m11 * k11
    n12 = g10 * e20 + g11 * e21 + g12 * e22 + m10 * k20 + m11 * k21
    n22 = g20 * e20 + g21 * e21 + g22 * e22 + m20 * k20 + m21 * k21

    y0, y1 = y
    return [
        xp[0] + k00 * y0 + k01 * y1,
        xp[1] + k10 * y0 + k11 * y1,
        xp[2] + k20 * y0 + k21 * y1,
        n00, n01, n02, n01, n11, n12, n02, n12, n22,
        s00, s01, s01, s11,
        k00, k01, k10, k11, k20, k21,
    ]  # fmt: skip
