"""The online bound against its dense form, its gradients, and the frozen old summary."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from missiond.gp import ExactGP, ExactGPOptions, Hyperparameters, StreamingSGP, StreamingSGPOptions
from missiond.gp.bound import (
    MIN_PREDICT_CHUNK,
    PREDICT_BLOCK_BYTES,
    Jitter,
    OldSummary,
    Posterior,
    online_bound,
    predict,
    predict_chunk,
)
from missiond.gp.exact_gp import log_marginal_likelihood
from missiond.gp.hyperparameters import HyperparameterBounds, RawHyperparameters, tensors
from missiond.gp.kernel import rbf

from .conftest import FloatArray, random_points, synthetic_field

NO_JITTER = Jitter(base=0.0, maximum=1e-2)


def _k(a: FloatArray, b: FloatArray, h: Hyperparameters) -> FloatArray:
    ls, os, _ = tensors(h)
    return np.asarray(rbf(torch.tensor(a), torch.tensor(b), ls, os).numpy())


def _logdet(A: FloatArray) -> float:
    sign, ld = np.linalg.slogdet(A)
    assert sign > 0
    return float(ld)


def dense_online_bound(
    x: FloatArray, y: FloatArray, z_b: FloatArray, h: Hyperparameters, z_a: FloatArray,
    m_a: FloatArray, S_a: FloatArray, Kp_aa: FloatArray,
) -> tuple[float, FloatArray, FloatArray]:  # fmt: skip
    """Bui et al. (2017) collapsed bound in its dense form, and the optimal q(u_b) = N(m_b, S_b).

    F = log N(yhat; 0, K_hb K_bb^-1 K_bh + Sigma) - tr(K_ff - Q_ff) / (2 s2) + Delta_a with
    yhat = [y; D_a S_a^-1 m_a], Sigma = blockdiag(s2 I, D_a), D_a = (S_a^-1 - K'_aa^-1)^-1 and
    Delta_a = -1/2 log|S_a| + 1/2 log|K'_aa| + 1/2 log|D_a| + 1/2 m_a^T (S_a^-1 D_a S_a^-1 - S_a^-1) m_a
              - 1/2 tr(D_a^-1 Q_a) + M_a/2 log 2 pi,  Q_a = K_aa - K_ab K_bb^-1 K_ba.
    """
    s2 = h.noise_sd**2
    n, p = x.shape[0], z_a.shape[0]
    Sa_inv, Kp_inv = np.linalg.inv(S_a), np.linalg.inv(Kp_aa)
    D_a = np.linalg.inv(Sa_inv - Kp_inv)
    yhat = np.concatenate([y, D_a @ Sa_inv @ m_a])
    K_hb = np.concatenate([_k(x, z_b, h), _k(z_a, z_b, h)])
    K_bb_inv = np.linalg.inv(_k(z_b, z_b, h))
    Sigma = np.zeros((n + p, n + p))
    Sigma[:n, :n] = s2 * np.eye(n)
    Sigma[n:, n:] = D_a
    C = K_hb @ K_bb_inv @ K_hb.T + Sigma
    lognorm = (
        -0.5 * yhat @ np.linalg.solve(C, yhat) - 0.5 * _logdet(C) - 0.5 * (n + p) * math.log(2 * math.pi)
    )
    Q_ff_diag = np.einsum("ij,jk,ik->i", K_hb[:n], K_bb_inv, K_hb[:n])
    trace_f = (h.outputscale * n - Q_ff_diag.sum()) / (2 * s2)
    Q_a = _k(z_a, z_a, h) - K_hb[n:] @ K_bb_inv @ K_hb[n:].T
    delta = (-0.5 * _logdet(S_a) + 0.5 * _logdet(Kp_aa) + 0.5 * _logdet(D_a)
             + 0.5 * m_a @ (Sa_inv @ D_a @ Sa_inv - Sa_inv) @ m_a
             - 0.5 * np.trace(np.linalg.solve(D_a, Q_a)) + 0.5 * p * math.log(2 * math.pi))  # fmt: skip
    Sigma_inv = np.linalg.inv(Sigma)
    prec = K_bb_inv + K_bb_inv @ K_hb.T @ Sigma_inv @ K_hb @ K_bb_inv
    S_b = np.linalg.inv(prec)
    m_b = S_b @ K_bb_inv @ K_hb.T @ Sigma_inv @ yhat
    return lognorm - trace_f + delta, m_b, S_b


def _moments(post: Posterior) -> tuple[FloatArray, FloatArray, FloatArray]:
    L_K, L_D, g = post.L_K.numpy(), post.L_D.numpy(), post.g.numpy()
    D_inv = np.linalg.inv(L_D @ L_D.T)
    return L_K @ np.linalg.solve(L_D.T, g), L_K @ D_inv @ L_K.T, L_K @ L_K.T


def test_online_bound_equals_dense_form() -> None:
    """The reference-style bound and posterior equal the dense form, with new hyperparameters and new Z."""
    rng = np.random.default_rng(0)
    h_old = Hyperparameters((20.0, 24.0), 0.9, 0.15, 0.0)
    h_new = Hyperparameters((23.0, 19.0), 1.2, 0.12, 0.0)
    z_a = random_points(8, seed=10, size_m=60.0)
    z_b = np.concatenate([z_a[:3], random_points(9, seed=11, size_m=60.0) + 20.0])  # shares 3 points with Z_a
    x1 = random_points(150, seed=12, size_m=60.0)
    x2 = random_points(60, seed=13, size_m=60.0) + 20.0
    y1 = synthetic_field(x1) + 8.0 + 0.1 * rng.standard_normal(150)
    y2 = synthetic_field(x2) + 8.0 + 0.1 * rng.standard_normal(60)
    with torch.no_grad():
        first = online_bound(
            torch.tensor(x1), torch.tensor(y1), torch.tensor(z_a), *tensors(h_old), None, NO_JITTER
        )
        old = OldSummary.of(first.post)
        got = online_bound(
            torch.tensor(x2), torch.tensor(y2), torch.tensor(z_b), *tensors(h_new), old, NO_JITTER
        )
    m_a, S_a, Kp_aa = _moments(first.post)
    F, m_b, S_b = dense_online_bound(x2, y2, z_b, h_new, z_a, m_a, S_a, Kp_aa)
    m_got, S_got, _ = _moments(got.post)
    # tolerance report: |F| ~ 1e1, agreement ~1e-9 (dense inverses of S_a - K'_aa lose a few digits)
    assert float(got.value) == pytest.approx(F, rel=1e-7, abs=1e-6)
    np.testing.assert_allclose(m_got, m_b, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(S_got, S_b, rtol=1e-6, atol=1e-7)


def test_online_bound_without_old_is_titsias_bound() -> None:
    """With no old summary the bound is log N(y; 0, Q_ff + s2 I) - tr(K_ff - Q_ff) / (2 s2)."""
    h = Hyperparameters((15.0, 15.0), 1.0, 0.2, 0.0)
    x, z = random_points(80, seed=1), random_points(15, seed=2)
    y = synthetic_field(x) + 8.0
    with torch.no_grad():
        got = float(
            online_bound(
                torch.tensor(x), torch.tensor(y), torch.tensor(z), *tensors(h), None, NO_JITTER
            ).value
        )
    K_fz, K_zz = _k(x, z, h), _k(z, z, h)
    Q = K_fz @ np.linalg.solve(K_zz, K_fz.T)
    C = Q + 0.04 * np.eye(80)
    want = -0.5 * y @ np.linalg.solve(C, y) - 0.5 * _logdet(C) - 40 * math.log(2 * math.pi)
    want -= (80 * 1.0 - np.trace(Q)) / (2 * 0.04)
    assert got == pytest.approx(want, rel=1e-9)


def test_prefix_bound_equals_general_bound() -> None:
    """The structured bound for Z_b = [Z_a; new] equals the general one at other hyperparameters."""
    h_old = Hyperparameters((20.0, 20.0), 1.0, 0.1, 0.0)
    x1, x2 = random_points(200, seed=3), random_points(50, seed=4)
    y1, y2 = synthetic_field(x1) + 8.0, synthetic_field(x2) + 8.0
    z_a = torch.tensor(random_points(25, seed=5))
    z_b = torch.cat([z_a, torch.tensor(random_points(6, seed=6))])
    jit = Jitter()
    with torch.no_grad():
        old = OldSummary.of(
            online_bound(torch.tensor(x1), torch.tensor(y1), z_a, *tensors(h_old), None, jit).post
        )
        for h in (h_old, Hyperparameters((26.0, 17.0), 1.3, 0.08, 0.0)):
            args = (torch.tensor(x2), torch.tensor(y2), z_b, *tensors(h), old, jit)
            general, prefix = online_bound(*args, prefix=False), online_bound(*args, prefix=True)
            assert float(prefix.value) == pytest.approx(float(general.value), rel=1e-9)
            assert torch.allclose(prefix.post.g, general.post.g, rtol=1e-7, atol=1e-8)
    grads = []
    for use_prefix in (False, True):
        raw = RawHyperparameters(Hyperparameters((26.0, 17.0), 1.3, 0.08, 0.0), HyperparameterBounds())
        ls, os, sd = raw.lengthscale(), raw.outputscale(), raw.noise_sd()
        F = online_bound(torch.tensor(x2), torch.tensor(y2), z_b, ls, os, sd, old, jit, prefix=use_prefix)
        F.value.backward()  # type: ignore[no-untyped-call]
        assert raw.raw.grad is not None
        grads.append(raw.raw.grad)
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-6, atol=1e-8)


def test_online_bound_gradients_finite_and_nonzero() -> None:
    """Every learned hyperparameter gets a finite, non-zero gradient from the online bound."""
    h = Hyperparameters((20.0, 20.0), 1.0, 0.1, 0.0)
    x1, x2 = random_points(120, seed=7), random_points(40, seed=8)
    z = torch.tensor(random_points(20, seed=9))
    with torch.no_grad():
        post = online_bound(
            torch.tensor(x1), torch.tensor(synthetic_field(x1) + 8), z, *tensors(h), None, Jitter()
        ).post
    raw = RawHyperparameters(h, HyperparameterBounds())
    for prefix in (False, True):
        raw.raw.grad = None
        ls, os, sd = raw.lengthscale(), raw.outputscale(), raw.noise_sd()
        y2 = torch.tensor(synthetic_field(x2) + 8)
        F = online_bound(torch.tensor(x2), y2, z, ls, os, sd, OldSummary.of(post), Jitter(), prefix)
        F.value.backward()  # type: ignore[no-untyped-call]
        assert raw.raw.grad is not None
        assert torch.isfinite(raw.raw.grad).all()
        assert (raw.raw.grad.abs() > 0).all()


def test_exact_lml_analytic_gradient_matches_autograd() -> None:
    """The hand-written ExactGP gradient equals autograd through the Cholesky factorisation."""
    x = torch.tensor(random_points(120, seed=3) - 50.0)
    y = torch.tensor(synthetic_field(random_points(120, seed=3)) + 8.0)
    vals = []
    for analytic in (True, False):
        ls = torch.tensor([14.0, 22.0], dtype=torch.float64, requires_grad=True)
        os = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
        sd = torch.tensor(0.2, dtype=torch.float64, requires_grad=True)
        if analytic:
            F = log_marginal_likelihood(x, y, ls, os, sd, 0.0, 1e-2)[0]
        else:
            L = torch.linalg.cholesky(rbf(x, x, ls, os) + sd**2 * torch.eye(120, dtype=torch.float64))
            a = torch.cholesky_solve(y[:, None], L)[:, 0]
            F = -0.5 * y @ a - torch.log(torch.diagonal(L)).sum() - 60 * math.log(2 * math.pi)
        F.backward()  # type: ignore[no-untyped-call]
        assert ls.grad is not None
        assert os.grad is not None
        assert sd.grad is not None
        vals.append(torch.cat([ls.grad, os.grad[None], sd.grad[None], F.detach()[None]]))
    torch.testing.assert_close(vals[0], vals[1], rtol=1e-9, atol=1e-9)
    assert (vals[0][:4].abs() > 0).all()


def test_summary_is_frozen_after_learning_the_batch() -> None:
    """After a learned update the posterior is the bound at the learned values with the previous summary."""
    x = random_points(300, seed=11)
    y = synthetic_field(x) + 0.05 * np.random.default_rng(0).standard_normal(300)
    # the mean fixed and the RBF kernel: the reference below is online_bound at those; no warm-up, so
    # that the second update streams
    gp = StreamingSGP(
        StreamingSGPOptions(steps_per_update=5, learn_mean=False, kernel="rbf", warmup_samples=0), seed=0
    )
    gp.update(x[:150], y[:150])
    before = StreamingSGP.from_state_bytes(gp.state_bytes())
    gp.update(x[150:], y[150:])
    assert before._post is not None
    assert gp._post is not None
    assert gp.hyperparameters is not None
    h = gp.hyperparameters
    assert h != before.hyperparameters  # the hyperparameters moved on batch 2 ...
    origin = gp._origin
    assert origin is not None
    old = OldSummary.of(before._post)  # ... and the summary used is the one taken after batch 1
    with torch.no_grad():
        want = online_bound(torch.tensor(x[150:] - origin), torch.tensor(y[150:] - h.mean), gp._post.z,
                            *tensors(h), old, gp.options.jitter_policy(), True)  # fmt: skip
    torch.testing.assert_close(gp._post.g, want.post.g, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(gp._post.L_D, want.post.L_D, rtol=1e-10, atol=1e-10)


def test_exact_gp_gradient_step_improves_marginal_likelihood() -> None:
    """A few learning steps raise ExactGP's log marginal likelihood over the initial values."""
    x = random_points(200, seed=12)
    y = synthetic_field(x)
    h0 = Hyperparameters((60.0, 60.0), 0.3, 0.3, float(np.mean(y)))
    rbf = ExactGPOptions(steps_per_update=20, kernel="rbf", learn_mean=False)
    frozen = ExactGP(rbf, hyperparameters=h0, learn_hyperparameters=False)
    frozen.update(x, y)
    learned = ExactGP(rbf, hyperparameters=h0)
    rep = learned.update(x, y)
    assert rep.bound is not None
    assert 0 < rep.steps <= 20
    assert frozen.predict(x[:1]) is not None
    lml0 = log_marginal_likelihood(
        torch.tensor(x - x.mean(0)), torch.tensor(y - h0.mean), *tensors(h0), 1e-8, 1e-2
    )[0]
    assert rep.bound > float(lml0)


def test_prefix_bound_value_and_gradient_match_autograd() -> None:
    """The hand-differentiated prefix bound equals online_bound(prefix=True) in value and gradient."""
    from missiond.gp.bound import prefix_bound_value

    h_old = Hyperparameters((20.0, 20.0), 1.0, 0.1, 0.0)
    x1, x2 = random_points(200, seed=21), random_points(50, seed=22)
    y2 = torch.tensor(synthetic_field(x2) + 8.0)
    z_a = torch.tensor(random_points(25, seed=23))
    with torch.no_grad():
        first = online_bound(torch.tensor(x1), torch.tensor(synthetic_field(x1) + 8.0), z_a,
                             *tensors(h_old), None, Jitter())  # fmt: skip
    old = OldSummary.of(first.post)
    for z_b in (z_a, torch.cat([z_a, torch.tensor(random_points(6, seed=24))])):
        out = []
        for fn in ("autograd", "analytic"):
            raw = RawHyperparameters(Hyperparameters((24.0, 17.0), 1.3, 0.08, 0.0), HyperparameterBounds())
            ls, os, sd = raw.lengthscale(), raw.outputscale(), raw.noise_sd()
            if fn == "autograd":
                F = online_bound(torch.tensor(x2), y2, z_b, ls, os, sd, old, Jitter(), prefix=True).value
            else:
                F = prefix_bound_value(torch.tensor(x2), y2, z_b, ls, os, sd, old, Jitter())
            F.backward()  # type: ignore[no-untyped-call]
            assert raw.raw.grad is not None
            out.append(torch.cat([F.detach()[None], raw.raw.grad]))
        # tolerance report: measured agreement ~1e-9 relative
        torch.testing.assert_close(out[1], out[0], rtol=1e-6, atol=1e-7)


def test_predict_chunk_bounds_each_block() -> None:
    """A prediction's m x chunk blocks stay within PREDICT_BLOCK_BYTES (down to the least chunk)."""
    for m in (1, 50, 280, 1500):
        chunk = predict_chunk(m)
        assert chunk * m * 8 <= PREDICT_BLOCK_BYTES
        assert (chunk + 1) * m * 8 > PREDICT_BLOCK_BYTES or chunk >= PREDICT_BLOCK_BYTES // 8
    assert predict_chunk(100_000) == MIN_PREDICT_CHUNK


def test_predict_in_chunks_equals_one_chunk() -> None:
    """The default chunks (fewer points than asked for) give the one-chunk prediction."""
    x = random_points(400, seed=13)
    gp = StreamingSGP(StreamingSGPOptions(steps_per_update=3, kernel="rbf", warmup_samples=0), seed=0)
    gp.update(x, synthetic_field(x))
    post, h, origin = gp._post, gp.hyperparameters, gp._origin
    assert post is not None
    assert h is not None
    assert origin is not None
    xs = torch.tensor(random_points(3 * predict_chunk(post.z.shape[0]) + 7, seed=14) - origin)
    ls, os, _ = tensors(h)
    with torch.no_grad():
        mean, var = predict(post, xs, ls, os, kernel="rbf")
        whole_mean, whole_var = predict(post, xs, ls, os, chunk=xs.shape[0], kernel="rbf")
    torch.testing.assert_close(mean, whole_mean, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(var, whole_var, rtol=1e-12, atol=1e-12)
