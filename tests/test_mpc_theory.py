"""The Model Predictive Observer theory (docs/theory.md) against independent scipy computations.

- the CARE solver against ``scipy.linalg.solve_continuous_are``;
- Kautz networks orthonormal by ``scipy.linalg.solve_continuous_lyapunov``;
- the Kautz-basis MPC gain against a brute-force computation of Omega and Psi (Gauss-Legendre
  quadrature over the horizon of ``scipy.linalg.expm`` responses, no Van Loan, no doubling);
- duality: the long-horizon observer gain equals the steady-state Kalman-Bucy gain.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from mpo_ahrs import _core


def _random_system(rng: np.random.Generator, n: int, m: int, kind: str) -> tuple[np.ndarray, ...]:
    """(A, B, Q, R, alpha): A = T D T^-1 with stable, marginal (zero eigenvalue) or unstable
    spectrum; unstable plants get the exponential weighting alpha = max Re(eig A) + 0.5 (1/s)."""
    re = rng.uniform(-2.0, -0.2, n)
    if kind == "marginal":
        re[0] = 0.0
    elif kind == "unstable":
        re[0] = rng.uniform(0.2, 1.5)
    d = np.diag(re)
    if n >= 3:  # one complex pair on states 1, 2
        w = rng.uniform(0.3, 2.5)
        d[1, 1] = d[2, 2] = re[1]
        d[1, 2], d[2, 1] = w, -w
    t = rng.uniform(-1, 1, (n, n)) + 2.0 * np.eye(n)
    a = t @ d @ np.linalg.inv(t)
    b = rng.uniform(-1, 1, (n, m))
    x = rng.uniform(-1, 1, (n, n))
    q = x @ x.T / n + 0.1 * np.eye(n)
    y = rng.uniform(-1, 1, (m, m))
    r = y @ y.T / m + 0.1 * np.eye(m)
    alpha = max(0.0, re.max() + 0.5) if kind == "unstable" else 0.0
    return a, b, q, r, alpha


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


CASES = [(n, m, kind) for kind in ("stable", "marginal", "unstable") for n, m in ((2, 1), (3, 2), (4, 2), (5, 3))]


@pytest.mark.parametrize("n,m,kind", CASES)
def test_care_matches_scipy(n: int, m: int, kind: str) -> None:
    rng = np.random.default_rng(100 + 7 * n + m)
    a, b, q, r, _ = _random_system(rng, n, m, kind)
    p, k, eig_re, eig_im = _core.care(a, b, q, r)
    p_ref = sla.solve_continuous_are(a, b, q, r)
    assert _rel(p, p_ref) < 1e-9
    assert _rel(k, np.linalg.solve(r, b.T @ p_ref)) < 1e-9
    ev = np.linalg.eigvals(a - b @ k)
    assert np.all(eig_re < 0)
    np.testing.assert_allclose(np.sort_complex(eig_re + 1j * eig_im), np.sort_complex(ev), atol=1e-9)
    # Sorted slowest first.
    assert np.all(np.diff(np.abs(eig_re)) >= -1e-12)


@pytest.mark.parametrize(
    "poles_real,pairs",
    [
        ([-1.3], [(-0.7, 2.1)]),
        ([-0.05, -20.0, -3.0], []),
        ([], [(-0.3, 0.1), (-5.0, 12.0), (-1.0, 1.0)]),
        ([-2.0] * 8, []),  # Laguerre
        ([-0.5, -4.0], [(-1.5, 0.4), (-0.2, 3.0)]),
    ],
)
def test_kautz_network_orthonormal_by_scipy_lyapunov(poles_real: list[float], pairs: list[tuple[float, float]]) -> None:
    ak, k0 = _core.kautz_network(poles_real, pairs)
    n = len(poles_real) + 2 * len(pairs)
    assert ak.shape == (n, n) and k0.shape == (n,)
    gram = sla.solve_continuous_lyapunov(ak, -np.outer(k0, k0))
    np.testing.assert_allclose(gram, np.eye(n), atol=1e-10)
    expected = np.array(poles_real + [complex(re, s * im) for re, im in pairs for s in (1, -1)])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(ak)), np.sort_complex(expected), atol=1e-6)


def test_kautz_network_rejects_unstable_poles() -> None:
    with pytest.raises(ValueError):
        _core.kautz_network([0.5], [])
    with pytest.raises(ValueError):
        _core.kautz_network([], [(0.1, 1.0)])


def _brute_force_gain(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, ak: np.ndarray, k0: np.ndarray, horizon: float
) -> np.ndarray:
    """K(0)^T Omega^-1 Psi with Omega, Psi by composite Gauss-Legendre quadrature; Phi(tau)^T
    from expm of the prediction block matrix at each node."""
    n, m = b.shape
    nt = len(k0)
    ab = np.kron(np.eye(m), ak)
    kk0 = np.kron(np.eye(m), k0.reshape(-1, 1))
    big = np.block([[a, b @ kk0.T], [np.zeros((m * nt, n)), ab.T]])
    x, w = np.polynomial.legendre.leggauss(12)
    edges = np.linspace(0.0, horizon, 41)
    omega = np.kron(r, np.eye(nt))
    psi = np.zeros((m * nt, n))
    for lo, hi in zip(edges[:-1], edges[1:]):
        for xi, wi in zip(x, w):
            tau = 0.5 * (lo + hi) + 0.5 * (hi - lo) * xi
            e = sla.expm(big * tau)
            phi_t = e[:n, n:]
            ea = e[:n, :n]
            omega += 0.5 * (hi - lo) * wi * phi_t.T @ q @ phi_t
            psi += 0.5 * (hi - lo) * wi * phi_t.T @ q @ ea
    return kk0.T @ np.linalg.solve(omega, psi)


@pytest.mark.parametrize("n,m,kind", [(2, 1, "stable"), (3, 2, "marginal"), (4, 2, "unstable"), (3, 1, "stable")])
def test_mpc_gain_matches_brute_force_quadrature(n: int, m: int, kind: str) -> None:
    rng = np.random.default_rng(200 + 3 * n + m)
    a, b, q, r, _ = _random_system(rng, n, m, kind)
    horizon = 1.2
    poles_real = [-0.9, -2.5]
    pairs = [(-1.2, 1.7)]
    ak, k0 = _core.kautz_network(poles_real, pairs)
    k_ref = _brute_force_gain(a, b, q, r, ak, k0, horizon)
    given = [(p, 0.0) for p in poles_real] + pairs
    k = _core.mpc_gain(a, b, q, r, horizon, len(k0), poles=given)
    assert k.shape == (m, n)
    assert _rel(k, k_ref) < 1e-9
    # Exponential weighting: the same computation on A - alpha I with Q + 2 alpha P_inf.
    alpha = 0.6
    p_inf = sla.solve_continuous_are(a, b, q, r)
    k_ref_w = _brute_force_gain(a - alpha * np.eye(n), b, q + 2 * alpha * p_inf, r, ak, k0, horizon)
    k_w = _core.mpc_gain(a, b, q, r, horizon, len(k0), alpha=alpha, poles=given)
    assert _rel(k_w, k_ref_w) < 1e-9


@pytest.mark.parametrize("n,p,kind", [(3, 1, "stable"), (4, 2, "marginal"), (5, 2, "unstable"), (6, 3, "marginal")])
def test_long_horizon_observer_gain_is_kalman_bucy(n: int, p: int, kind: str) -> None:
    rng = np.random.default_rng(300 + 5 * n + p)
    f, _, q, r, alpha = _random_system(rng, n, p, kind)
    h = rng.uniform(-1, 1, (p, n))
    # Filter Riccati F P + P F^T - P H^T R^-1 H P + Q = 0 via its dual CARE.
    p_kb = sla.solve_continuous_are(f.T, h.T, q, r)
    l_kb = p_kb @ h.T @ np.linalg.inv(r)
    tau = 1.0 / np.abs(np.linalg.eigvals(f - l_kb @ h).real).min()
    l = _core.observer_gain(f, h, q, r, 20.0 * tau, n, alpha=alpha)
    assert l.shape == (n, p)
    assert _rel(l, l_kb) < 1e-6
    # A short horizon gives a different (but still stabilising) gain.
    l_short = _core.observer_gain(f, h, q, r, 2.0 * tau, n, alpha=alpha)
    assert _rel(l_short, l_kb) > 1e-4


def test_long_horizons_stay_finite_and_errors_raise() -> None:
    rng = np.random.default_rng(400)
    a, b, q, r, alpha = _random_system(rng, 4, 2, "unstable")
    k_lqr = _core.care(a, b, q, r)[1]
    k = _core.mpc_gain(a, b, q, r, 100.0, 4, alpha=alpha)
    assert np.all(np.isfinite(k)) and _rel(k, k_lqr) < 1e-6
    bad = a.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        _core.mpc_gain(bad, b, q, r, 2.0, 4)
    with pytest.raises(ValueError):
        _core.mpc_gain(a, b, q, r, -1.0, 4)
    with pytest.raises(ValueError):
        _core.mpc_gain(a, b, q, r, 2.0, 4, poles=[(-1.0, 0.0)])  # 1 function for 4 terms
